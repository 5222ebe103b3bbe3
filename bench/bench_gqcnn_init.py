"""What building the paper's GQ-CNN costs where the factory builds one: a training run (its seeded initialisation)
and a checkpoint load (weights loaded next), each the way the code did it before ``GQCNN(generator=,
initialise=)`` (an unseeded initialisation first, then the seeded one or the weights) and the way it does now,
in one process. The weights are the same either way (checked). Usage::

    .venv/bin/python bench/bench_gqcnn_init.py
"""

from __future__ import annotations

import torch
from common import best_of, emit

from workers.learning.gqcnn import GQCNN


def seeded() -> torch.Generator:
    return torch.Generator().manual_seed(1)


def main() -> None:
    weights = GQCNN("2017", generator=seeded()).state_dict()
    cases = {
        "train_init": (lambda: GQCNN("2017").reset_parameters(seeded()), lambda: GQCNN("2017", generator=seeded())),
        "checkpoint_model": (
            lambda: GQCNN("2017").load_state_dict(weights),
            lambda: GQCNN("2017", initialise=False).load_state_dict(weights),
        ),
    }
    now, then = GQCNN("2017", generator=seeded()), GQCNN("2017", initialise=False)
    then.reset_parameters(seeded())
    same = all(torch.equal(a, b) for a, b in zip(now.parameters(), then.parameters(), strict=True))
    for name, (before, after) in cases.items():
        b, a = best_of(before), best_of(after)
        emit("gqcnn_init", name, a, "s", before_s=round(b, 4), ratio=round(a / b, 3), same_weights=same)


if __name__ == "__main__":
    main()
