"""GQ-CNN training and evaluation on merged datasets: specs, the training loop, checkpoints, reports, Ray Train.

The science (model, augmentation, schedule, metrics) lives in ``workers.learning``; this package does the I/O.
"""
