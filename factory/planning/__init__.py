"""Planning with a trained GQ-CNN: `factory plan` on one depth image and `factory benchmark` on held-out objects."""
