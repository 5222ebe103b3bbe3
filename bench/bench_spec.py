"""Job-spec validation and config hashing: the driver-side cost of reading a spec."""

from __future__ import annotations

from common import best_of, emit

from factory.core.presets import resolve_job
from factory.core.spec import load_spec

N = 200


def main() -> None:
    path = resolve_job("dexnet2")
    t = best_of(lambda: [load_spec(path) for _ in range(N)])
    emit("spec", "load_and_validate", N / t, "specs/s", job="dexnet2")
    spec = load_spec(path)
    t = best_of(lambda: [spec.config_hash() for _ in range(N)])
    emit("spec", "config_hash", N / t, "hashes/s", job="dexnet2")


if __name__ == "__main__":
    main()
