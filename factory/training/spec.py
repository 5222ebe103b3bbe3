"""Training specs: the validated description of one GQ-CNN training run (YAML, like job specs).

Every default is Dex-Net 2.0's (``dexnet2-facts.md`` §6): the seed overview and RSS paper where they give a number
(batch 128, 5 epochs, the 90° symmetries), otherwise gqcnn's release. Each field's description names its source and
says where we chose between conflicting sources. A training spec has ``kind: train`` at its top level, which tells
it apart from a job spec in ``jobs/``. Numbers and switches are strict: ``epochs: "5"``, ``epochs: 5.0`` or
``augment: {noise: 1}`` are refused, not coerced (a float field takes an integer).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal, get_args

from pydantic import Field, StrictBool, StrictFloat, StrictInt, ValidationError, model_validator

from factory.core.spec import NoiseSpec
from factory.core.spec_files import SpecError, apply_overrides, describe_errors, read_yaml
from factory.core.spec_types import SpecSection
from factory.datasets.dataset import MIX_CHUNKS, SPLIT_NAMES

KIND = "train"
SplitName = Literal["image_wise", "stable_pose_wise", "object_wise"]
assert set(get_args(SplitName)) == set(SPLIT_NAMES)  # noqa: S101 - a definition check, not input validation


class ModelSpec(SpecSection):
    """The network."""

    variant: Literal["2017", "head"] = Field(
        "2017",
        description="2017: the paper's GQ-CNN (one max-pool, 18,025,826 parameters, RSS Fig. 4, GQ-2017 configs); "
        "head: gqcnn HEAD's replication net (a second max-pool, 5,442,914 parameters).",
    )


class OptimizerSpec(SpecSection):
    """SGD with momentum and gqcnn's staircase exponential decay."""

    base_lr: StrictFloat = Field(
        0.01, gt=0.0, le=10.0, allow_inf_nan=False, description="Initial learning rate (0.01)."
    )
    momentum: StrictFloat = Field(0.9, ge=0.0, lt=1.0, description="SGD momentum (0.9, RSS).")
    decay_rate: StrictFloat = Field(
        0.95, gt=0.0, le=1.0, description="Learning-rate factor per decay (0.95, staircase)."
    )
    decay_epochs: StrictFloat = Field(
        0.2,
        gt=0.0,
        le=1000.0,
        allow_inf_nan=False,
        description="Epochs between decays (gqcnn decay_step_multiplier). 0.2 is GQ-2017's, the code of the paper's "
        "network, and over the paper's 5 epochs decays the rate to 0.95^25 ≈ 0.28 of base_lr; gqcnn HEAD uses 0.66 "
        "(the rate would end at 0.68 of base_lr after 5 epochs) and cfeab30 0.5.",
    )
    l2_regularizer: StrictFloat = Field(
        0.0005,
        ge=0.0,
        le=1.0,
        allow_inf_nan=False,
        description="gqcnn train_l2_regularizer: adds l2 · Σ ½‖w‖² over every weight and bias to the loss "
        "(applied as SGD weight decay l2, the same gradient); reported losses are the cross-entropy alone.",
    )


class AugmentSpec(SpecSection):
    """What the trainer does to each training image before normalisation (gqcnn _distort)."""

    noise: StrictBool = Field(
        True,
        description="Add the observation noise (Gamma multiplicative, then correlated noise) of `noise_model`, "
        "fresh for every batch, as Dex-Net did. Off when the dataset's images were made noisy at generation.",
    )
    noise_model: NoiseSpec | None = Field(
        None,
        description="null: the noise section of the job that made the dataset (the Dex-Net defaults when the dataset "
        "has no job config, e.g. an import); or a noise section to use instead.",
    )
    symmetry: Literal["d4", "gqcnn", "none"] = Field(
        "gqcnn",
        description="gqcnn (the default: gqcnn's symmetrize, 2017 deep_optimizer and HEAD trainer_tf: 180° rotation, "
        "fliplr, flipud, each a fair coin; the jaw axis stays on the centre row, so every image keeps its label); "
        "d4 (the seed overview's 'multiples of 90°' and flips, the 8 symmetries of the square: NOT label-preserving, "
        "since a 90° turn shows the perpendicular grasp, e.g. across a box's long side, with the original label); "
        "none.",
    )


class TrainSpec(SpecSection):
    """One GQ-CNN training run on a merged dataset."""

    kind: Literal["train"] = Field(..., description="Always 'train': marks a training spec.")
    name: str = Field(
        "gqcnn",
        pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$",
        description="Run name: letters, digits, '.', '_' and '-', at most 64 characters.",
    )
    seed: StrictInt = Field(
        24098, ge=0, le=2**63 - 1, description="Training seed (gqcnn HEAD 24098): init, order, noise."
    )
    split: SplitName = Field("image_wise", description="Dataset split to train and validate on (RSS: image-wise).")
    exclude_families: tuple[str, ...] = Field(
        (),
        description="Object families left out of both parts of the split (their datapoints are never seen), so "
        "that `factory benchmark` can test on families the network has never seen; each must be in the dataset. "
        "Not in Dex-Net: our addition for held-out-family benchmarks.",
    )
    epochs: StrictInt = Field(5, ge=1, le=10_000, description="Epochs (RSS: 5 on Dex-Net-Large; gqcnn HEAD 50).")
    max_steps: StrictInt | None = Field(
        None, ge=1, description="Stop after this many optimiser steps in all (null: after `epochs`)."
    )
    batch_size: StrictInt = Field(128, ge=1, le=65_536, description="Training batch (RSS and the seed: 128; gqcnn 64).")
    mix_chunks: StrictInt = Field(
        MIX_CHUNKS,
        ge=1,
        le=4096,
        description="Training rows of this many chunks (of storage.chunk rows) are shuffled together before they are "
        "cut into batches, a shuffle buffer. Rows are stored in generation order (object, stable pose, image), as "
        "Dex-Net wrote its files, and gqcnn fills a batch from one random file (dexnet2-facts.md §6.3), so with 1 "
        "every batch is a few images of one object, which the network does not learn from (ARCHITECTURE.md, "
        "'Shuffling', has the runs that chose 512). Whether Dex-Net's released dataset was shuffled is unknown. Our "
        "choice; each loader process keeps about 2 × mix_chunks decoded chunks in memory (a chunk of 1,000 rows of "
        "32×32 float32 images is 4 MB: lower it on a small machine), and a run shorter than a window decodes chunks "
        "it does not use.",
    )
    eval_batch_size: StrictInt = Field(
        256,
        ge=1,
        le=1_000_000,
        description="Batch for evaluation (no effect on results; memory for activations grows with it).",
    )
    eval_every_epochs: StrictFloat = Field(
        1.0,
        gt=0.0,
        le=10_000.0,
        allow_inf_nan=False,
        description="Evaluate on the validation part this often (and always at the end). gqcnn: every 5 epochs.",
    )
    eval_every_steps: StrictInt | None = Field(
        None,
        ge=1,
        description="Evaluate every this many optimiser steps instead (null: eval_every_epochs). A `factory train "
        "--follow` run's epoch grows with its job, so it evaluates by steps: this, or eval_every_epochs of the "
        "round it is in. Not in gqcnn: our addition.",
    )
    eval_max_datapoints: StrictInt | None = Field(
        None,
        ge=1,
        description="Evaluate during training on at most this many validation datapoints (whole chunks, seeded); "
        "null: all (gqcnn max_files_eval 1000 files of 1000). The final evaluation always uses all.",
    )
    keep_evaluation_checkpoints: StrictBool = Field(
        False,
        description="Also keep the weights of every evaluation as checkpoints/step-<step>.safetensors (without the "
        "optimiser state), for `factory evaluate` and `factory benchmark --checkpoint step-<step>` along training. "
        "Not in gqcnn: our addition.",
    )
    checkpoint_every_steps: StrictInt = Field(
        500, ge=1, description="Write checkpoints/last.safetensors this often (and at every evaluation)."
    )
    normalization_max_datapoints: StrictInt | None = Field(
        None,
        ge=1,
        description="Image/pose mean and std from at most this many training datapoints (whole chunks, seeded); "
        "null: all (gqcnn HEAD num_random_files = all; GQ-2017 used 100 files).",
    )
    model: ModelSpec = ModelSpec()
    optimizer: OptimizerSpec = OptimizerSpec()
    augment: AugmentSpec = AugmentSpec()
    num_workers: StrictInt = Field(2, ge=0, le=256, description="Loader processes (results do not depend on it).")
    precision: Literal["auto", "fp32", "bf16"] = Field(
        "fp32",
        description="CPU training arithmetic. fp32: float32 as Dex-Net, deterministic on one kind of CPU (the "
        "default: Dex-Net's arithmetic, and results that do not depend on the CPU's bf16 support). bf16: bf16 "
        "autocast, channels-last (weights, momentum and checkpoints stay float32), fast only on a CPU with native "
        "bf16 (AMX or AVX512_BF16): on an Intel CPU with AMX the loop ran about 415 images/s against about 120 in "
        "fp32; on a 2-core AMD EPYC with AVX2 only torch emulates it, and the network's step ran 5.4 images/s "
        "against 113 (bench/bench_train.py --model-only; a warning says so); the same weights bit for bit for a "
        "fixed thread count and CPU, not across them. auto: bf16 where the CPU has native bf16, fp32 elsewhere; "
        "the run records what it resolved to and keeps it on resume. A GPU always trains under bf16 autocast.",
    )

    @model_validator(mode="after")
    def _cross_section(self) -> TrainSpec:
        if self.augment.noise_model is not None and not self.augment.noise:
            raise ValueError("augment.noise_model is set but augment.noise is false")
        twice = sorted({f for f in self.exclude_families if self.exclude_families.count(f) > 1})
        if twice:
            # A repeat changes the recorded spec (and its hash) without changing what is left out.
            raise ValueError(f"exclude_families names {', '.join(twice)} more than once")
        return self


def parse_train_spec(data: Any, source: str = "<train spec>") -> TrainSpec:
    """Validate an already-parsed mapping into a :class:`TrainSpec`; raise :class:`SpecError` naming each field."""
    if not isinstance(data, dict):
        raise SpecError(source, [f"(top level): expected a mapping, got {type(data).__name__}"], "training spec")
    if data.get("kind") != KIND:
        problem = f"kind: must be {KIND!r} for a training spec (got {data.get('kind')!r})"
        raise SpecError(source, [problem], "training spec")
    try:
        return TrainSpec.model_validate(data)
    except ValidationError as exc:
        raise SpecError(source, describe_errors(exc, TrainSpec), "training spec") from None


def load_train_spec(path: str | Path, overrides: Sequence[str] = ()) -> TrainSpec:
    """Read and validate a YAML training spec, with ``overrides`` (``key.path=value``,
    :func:`factory.core.spec_files.apply_overrides`) set first; raise :class:`SpecError` on any fault."""
    source = f"{path} with --set {' '.join(overrides)}" if overrides else str(path)
    data = apply_overrides(read_yaml(path, "training spec"), overrides, source, "training spec")
    return parse_train_spec(data, source)


def default_train_spec(**overrides: Any) -> TrainSpec:
    """The Dex-Net 2.0 training spec, with top-level ``overrides`` validated like a file."""
    return parse_train_spec({"kind": KIND, **overrides}, "defaults with overrides")
