"""The records of a training run and of its benchmarks, typed as :mod:`factory.core.formats` types a job output's
and a dataset's (frozen, unknown fields refused, read and written with its functions).

=====================  ==============================  =========================================================
file                   model                           written by
=====================  ==============================  =========================================================
train.json             :class:`TrainRecord`            :mod:`factory.training.record` (through its run_files)
metrics.jsonl          :class:`MetricsRow` (a line)    :mod:`factory.training.loop` (through its run_files)
evaluations/<…>.json   :class:`EvaluationRecord`       ``factory evaluate`` (:mod:`factory.training.evaluate`)
benchmark.json         :class:`BenchmarkRecord`        ``factory benchmark`` (:mod:`factory.planning.report`)
=====================  ==============================  =========================================================
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, get_args

from pydantic import Field, StrictBool, StrictInt, model_validator

from factory.core.formats import Record, dump

# -- a training run (factory.training.run_files) ------------------------------------------------------------------


Rate = Annotated[float, Field(ge=0.0, le=1.0)]  # a fraction


class Confusion(Record):
    """A confusion matrix at p(robust) ≥ 0.5: counts of true and false positives and negatives."""

    tp: StrictInt = Field(ge=0)
    fp: StrictInt = Field(ge=0)
    tn: StrictInt = Field(ge=0)
    fn: StrictInt = Field(ge=0)


class MetricsRow(Record):
    """One line of a run's metrics.jsonl: an evaluation of the model after ``step`` steps
    (:mod:`factory.training.loop`).
    Fields a row of an older run may lack (they came later) default to None; ``val_unseen_*`` are None where no
    validation datapoint shows an object training never saw (an image-wise split)."""

    epoch: float = Field(ge=0)
    step: StrictInt = Field(ge=0)
    lr: float = Field(ge=0)
    train_loss: float = Field(ge=0)  # the mean over every rank's batches since the previous row
    val_loss: float = Field(ge=0)
    val_accuracy: float = Field(ge=0, le=1)
    val_auc: float | None = Field(None, ge=0, le=1)
    val_precision: float | None = Field(None, ge=0, le=1)
    val_recall: float | None = Field(None, ge=0, le=1)
    val_baseline_accuracy: float | None = Field(None, ge=0, le=1)
    val_count: StrictInt | None = Field(None, ge=0)
    val_confusion: Confusion | None = None
    val_unseen_accuracy: float | None = Field(None, ge=0, le=1)
    val_unseen_auc: float | None = Field(None, ge=0, le=1)
    val_unseen_baseline_accuracy: float | None = Field(None, ge=0, le=1)
    val_unseen_count: StrictInt | None = Field(None, ge=0)
    images_seen: StrictInt | None = Field(None, ge=0)
    # A `--follow` run's round (rounds.jsonl); its epoch is then the rounds before and the share of this one.
    round: StrictInt | None = Field(None, ge=0)


class ClassificationFigures(Record):
    """:func:`workers.learning.metrics.classification_metrics` of a set of datapoints, checked for agreement with
    its own confusion matrix."""

    count: StrictInt = Field(ge=1)
    positives: StrictInt = Field(ge=0)
    accuracy: Rate
    baseline_accuracy: Rate
    precision: Rate | None
    recall: Rate | None
    auc: Rate | None
    average_precision: Rate | None
    confusion: Confusion

    @model_validator(mode="after")
    def _agrees(self) -> ClassificationFigures:
        c = self.confusion
        if c.tp + c.fp + c.tn + c.fn != self.count or c.tp + c.fn != self.positives:
            raise ValueError(f"confusion {dump(c)} does not hold {self.count} datapoints, {self.positives} positive")
        if abs(self.accuracy - (c.tp + c.tn) / self.count) > 1e-12:
            raise ValueError(f"accuracy {self.accuracy} is not (tp + tn) / count of its confusion matrix")
        return self


class UnseenFigures(Record):
    """An evaluation's datapoints of objects the run never trained on: how they were known, how many objects of
    how many, and their figures (None: none, or not known)."""

    basis: str
    objects: StrictInt | None = Field(ge=0)
    of_objects: StrictInt = Field(ge=0)
    metrics: ClassificationFigures | None


class EvaluationRecord(Record):
    """RUN/evaluations/<…>.json: ``factory evaluate``'s result (:func:`factory.training.evaluate.evaluate_run`); the
    fields later versions added are optional for older files."""

    run: str
    checkpoint: str
    checkpoint_step: StrictInt | None = Field(ge=0)
    trained_on: str
    dataset: str
    dataset_version: str
    same_dataset: StrictBool
    split: str
    part: Literal["train", "val", "all"]
    excluded_families: list[str] = []
    precision: Literal["fp32", "bf16"]
    metrics: ClassificationFigures
    unseen: UnseenFigures | None = None
    per_family: dict[str, ClassificationFigures] | None = None


class RunDataset(Record):
    """train.json's ``dataset``: which dataset version and split a run trained on, and how many datapoints of each
    part (``objects``: the objects record, absent from runs before it)."""

    path: str = Field(min_length=1)
    version_id: str = Field(min_length=1)
    split: str = Field(min_length=1)
    train: StrictInt = Field(ge=0)
    val: StrictInt = Field(ge=0)
    train_positive_fraction: float | None = Field(None, ge=0, le=1)
    val_positive_fraction: float | None = Field(None, ge=0, le=1)
    threshold: float
    objects: dict[str, Any] | None = None


class Normalization(Record):
    """The input statistics a run's network standardises with (of its training split): metres."""

    im_mean: float
    im_std: float = Field(gt=0)
    pose_mean: list[float] = Field(min_length=1)
    pose_std: list[Annotated[float, Field(gt=0)]] = Field(min_length=1)
    count: StrictInt | None = Field(None, ge=1)  # the training datapoints they were computed from


class FollowRecord(Record):
    """train.json's ``follow``, for a run that trained on a generation job while it ran (``factory train
    --follow``): the job, the config its shards were made under, and the objects its plan held out for
    validation (``train_pct`` of the planned objects went to training), sorted."""

    job: str = Field(min_length=1)
    config_hash: str = Field(min_length=1)
    train_pct: float = Field(gt=0, lt=1)
    held_out: tuple[str, ...]


class RoundRow(Record):
    """One line of a followed run's rounds.jsonl: round ``round`` trained from step ``start_step`` on one pass over
    the snapshot ``version_id`` of the job's committed shards (its shard ids in rounds/<version_id>.shards.json),
    ``train`` and ``val`` datapoints of its ``datapoints``; ``complete`` when every planned part was committed.
    ``started_at`` (seconds since the epoch) is when the round began, for time-to-accuracy figures."""

    round: StrictInt = Field(ge=0)
    start_step: StrictInt = Field(ge=0)
    version_id: str = Field(min_length=1)
    shards: StrictInt = Field(ge=1)
    datapoints: StrictInt = Field(ge=1)
    train: StrictInt = Field(ge=1)
    val: StrictInt = Field(ge=1)
    complete: StrictBool
    missing: StrictInt = Field(ge=0)
    started_at: float


class TrainRecord(Record):
    """A run's train.json (:mod:`factory.training.record`). ``spec`` is the resolved training spec (validated by
    :func:`factory.training.spec.parse_train_spec` where it is used); the sections later runs added are optional
    for older ones."""

    format_version: Literal[1]
    spec: dict[str, Any]
    precision: Literal["fp32", "bf16"] | None = None
    dataset: RunDataset
    normalization: Normalization
    noise: dict[str, Any] | None = None
    images_noise: dict[str, Any] | None = None
    planning: dict[str, Any] | None = None
    device: str | None = None
    world_size: StrictInt = Field(1, ge=1)
    code: dict[str, Any] | None = None
    packages: dict[str, Any] | None = None
    follow: FollowRecord | None = None  # a run of `factory train --follow` (its dataset: the last round's snapshot)


# -- a benchmark (factory.planning.report) -----------------------------------------------------------------------

Interval = tuple[float, float]
PolicyName = Literal["gqcnn_greedy", "gqcnn_cem", "random", "oracle"]
POLICY_NAMES: tuple[PolicyName, ...] = get_args(PolicyName)  # the benchmark's policies, in its table's order


class PlanningTimes(Record):
    median: float | None  # seconds per image; None without trials
    p90: float | None


class FailureCauses(Record):
    """A policy's failed choices by cause (:func:`factory.planning.benchmark.failure_causes`)."""

    collision: StrictInt = Field(ge=0)
    low_quality: StrictInt = Field(ge=0)
    no_grasp: StrictInt = Field(ge=0)


class PolicyFigures(Record):
    """One policy over the benchmark's trials: successes with the 95 % Wilson interval, precision among the grasps
    it predicted ≥ 0.5, planning time per image, and its failures by cause (None in records written before they
    were counted)."""

    trials: StrictInt = Field(ge=0)
    successes: StrictInt = Field(ge=0)
    success_rate: Rate | None
    ci95: Interval
    precision: Rate | None
    predicted_positive: StrictInt = Field(ge=0)
    failures: FailureCauses | None = None
    planning_time_s: PlanningTimes

    @model_validator(mode="after")
    def _counts(self) -> PolicyFigures:
        if self.successes > self.trials or self.predicted_positive > self.trials:
            raise ValueError(
                f"{self.successes} successes and {self.predicted_positive} predicted positive of {self.trials} trials"
            )
        expected = self.successes / self.trials if self.trials else None
        if self.success_rate != expected:
            raise ValueError(f"success_rate {self.success_rate} is not {self.successes}/{self.trials}")
        f = self.failures
        if f is not None and f.collision + f.low_quality + f.no_grasp != self.trials - self.successes:
            raise ValueError(
                f"failures {f.collision} + {f.low_quality} + {f.no_grasp} are not the "
                f"{self.trials - self.successes} trials without a success"
            )
        return self


class RateDifference(Record):
    difference: float = Field(ge=-1.0, le=1.0)
    ci95: Interval


class CandidateFigures(Record):
    """How the GQ-CNN ranks every candidate against its label; only ``count`` when there were none."""

    count: StrictInt = Field(ge=0)
    positives: StrictInt | None = None
    auc: float | None = None
    accuracy: Rate | None = None
    precision: Rate | None = None
    recall: Rate | None = None
    collision_free: StrictInt | None = Field(default=None, ge=0)  # candidates the gripper fits (None: not counted)
    collision_free_auc: float | None = None  # the ROC AUC among those alone

    @model_validator(mode="after")
    def _subset(self) -> CandidateFigures:
        if self.collision_free is not None and self.collision_free > self.count:
            raise ValueError(f"{self.collision_free} collision-free of {self.count} candidates")
        return self


class BenchmarkNoise(Record):
    source: Literal["run", "job", "none"]
    model: dict[str, Any] | None  # the scenes' noise model
    training_images: dict[str, Any] | None  # train.json images_noise; None: unknown
    as_trained: StrictBool | None


class BenchmarkJob(Record):
    name: str
    seed: StrictInt
    config_hash: str
    spec: str


class BenchmarkSettingsRecord(Record):
    trials_per_pose: StrictInt = Field(ge=1)
    num_candidates: StrictInt = Field(ge=1)
    max_poses: StrictInt | None
    bf16: StrictBool
    cem: dict[str, Any]
    patch: dict[str, Any]


class BenchmarkRecord(Record):
    """A benchmark folder's benchmark.json: the held-out job and the model, the settings, and the summary of
    :func:`factory.planning.benchmark.run_benchmark` (per policy; greedy and CEM as fractions of the oracle; the
    differences to random; the candidates' ranking; per family; the scenes' noise) with the objects skipped."""

    format_version: Literal[1] = 1
    job: BenchmarkJob
    objects_from: str
    model: dict[str, Any]
    settings: BenchmarkSettingsRecord
    trials: StrictInt = Field(ge=0)
    objects: StrictInt = Field(ge=0)
    policies: dict[PolicyName, PolicyFigures]
    gap_greedy_vs_random: RateDifference
    gap_cem_vs_random: RateDifference
    of_oracle: dict[Literal["gqcnn_greedy", "gqcnn_cem"], float | None]
    pool_success_rate: Rate | None
    candidates: CandidateFigures
    per_family: dict[str, dict[PolicyName, Rate | None]]
    noise: BenchmarkNoise | None = None
    skipped: dict[str, str]  # object id → why it was left out

    @model_validator(mode="after")
    def _consistent(self) -> BenchmarkRecord:
        if set(self.policies) != set(POLICY_NAMES):
            raise ValueError(f"policies {sorted(self.policies)}: expected {', '.join(POLICY_NAMES)}")
        wrong = {name: p.trials for name, p in self.policies.items() if p.trials != self.trials}
        if wrong:
            raise ValueError(f"{self.trials} trials, but the policies count {wrong}")
        return self
