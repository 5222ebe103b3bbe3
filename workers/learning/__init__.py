"""Learning from grasp datasets: the GQ-CNN model, training-time augmentation and classification metrics.

Plain torch and numpy: no I/O, no Ray. The training loop, checkpoints and Ray Train live in ``factory.training``.
"""
