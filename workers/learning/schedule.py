"""The learning-rate schedule of gqcnn: TF ``exponential_decay`` with ``staircase=True``."""

from __future__ import annotations

import math


def staircase_lr(
    step: int, base_lr: float, decay_rate: float, decay_epochs: float, batch_size: int, num_train: int
) -> float:
    """Learning rate after ``step`` optimiser steps.

    gqcnn calls ``exponential_decay(base_lr, global_step · batch_size, decay_steps, decay_rate, staircase=True)``
    with ``decay_steps = decay_step_multiplier · num_train``: the rate is multiplied by ``decay_rate`` each time
    another ``decay_epochs`` epochs' worth of training examples has been seen::

        lr = base_lr · decay_rate ** floor(step · batch_size / (decay_epochs · num_train))

    Parameters
    ----------
    step : int, >= 0
    base_lr : float
    decay_rate : float in (0, 1]
    decay_epochs : float > 0
        gqcnn's ``decay_step_multiplier``: epochs between decays.
    batch_size, num_train : int > 0
        Training batch size and number of training datapoints.
    """
    if step < 0 or batch_size < 1 or num_train < 1 or decay_epochs <= 0:
        raise ValueError(f"bad schedule arguments: step {step}, batch {batch_size}, {num_train} train, {decay_epochs}")
    return base_lr * decay_rate ** math.floor(step * batch_size / (decay_epochs * num_train))
