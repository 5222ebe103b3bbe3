"""Every JSON record the factory writes or reads, as a frozen pydantic model, parsed and written in one place.

=====================  ==============================  =========================================================
file                   model                           written by
=====================  ==============================  =========================================================
job.json               :class:`JobRecord`              the driver (:mod:`factory.generation.scheduler`)
plan.json              :class:`PlanRecord`             the driver
ledger.json            :class:`LedgerRecord`           the driver (:mod:`factory.generation.ledger`)
objects/<id>.json      :class:`ObjectManifest`         the object task (:mod:`factory.generation.tasks`)
manifests/<id>.json    :class:`ShardManifest`          the shard task; copied into a dataset's ``manifests/``
dataset.json           :class:`DatasetRecord`          :mod:`factory.datasets.dataset_builder` (merge and import)
checksums.json         :class:`ChecksumsRecord`        :mod:`factory.datasets.dataset_builder`
stats.json             :class:`StatsRecord`            :mod:`factory.datasets.report.writer`
metadata.json          :class:`ExportMetadata`         :mod:`factory.datasets.gqcnn.export` (the export's own record)
=====================  ==============================  =========================================================

A training run's records and its benchmarks' (train.json, metrics.jsonl, evaluations/*.json, benchmark.json) are
in :mod:`factory.core.run_records`, on the same base.

Each record has a ``format_version`` (plan and manifests name it ``version``, as they always have). A file written
before the field existed has none and is read as format 1. Reading validates: a file that is not JSON, lacks a
field, holds a wrong type or an unknown format version raises :class:`DamagedRecord` naming the file and the field
(``out/job/plan.json: damaged: objects.3.object_id: Field required``). Writing keeps each file's layout (sorted
keys, indent 2, no NaN) and writes only the fields the record was given, so a record read back and written again
is the same file.

Format versions: job.json 2 (format 1 hashed the recorded-but-unused settings, see :meth:`JobSpec.data_config`);
dataset.json and checksums.json 3 (format 1 digested blocks and splits with the legacy block digest; format 3
added the shard layout; see :mod:`factory.datasets.dataset`); shard manifests 2 where the shard's stored files are
recorded (:class:`StoredFiles`), else 1; the others 1.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictInt, ValidationError, model_validator

from factory.core.hashing import canonical_json, sha256_hex
from factory.core.spec import CONFIG_HASH_FORMAT
from factory.core.storage import DamagedFile, OutputStore, write_file_atomic

JOB_FORMAT = CONFIG_HASH_FORMAT  # what new jobs write: the format of their config hash
DATASET_FORMAT = 3


class DamagedRecord(DamagedFile):
    """A record that is not what the factory writes: not JSON, a missing field, a wrong type, an unknown format
    version. ``uri`` is the file, ``reason`` names the field and the fault."""

    def __str__(self) -> str:
        return f"{self.uri}: {self.reason}"


class Record(BaseModel):
    """A persisted record: frozen, and refusing fields it does not declare (a typo or a foreign file)."""

    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True)


class OpenRecord(BaseModel):
    """A record whose field set is open by design (statistics that grow with the factory)."""

    model_config = ConfigDict(frozen=True, extra="allow", populate_by_name=True)


R = TypeVar("R", bound=BaseModel)


def _problems(exc: ValidationError) -> str:
    """``loc: message`` of every error, ``;``-separated: ``objects.3.object_id: Field required``."""
    lines = []
    for error in exc.errors(include_url=False):
        loc = ".".join(str(part) for part in error["loc"]) or "(the document)"
        lines.append(f"{loc}: {error['msg']}")
    return "; ".join(lines)


def parse(model: type[R], raw: bytes | str | Any, where: str, error: type[DamagedRecord] = DamagedRecord) -> R:
    """``raw`` (JSON bytes or text, or an already-parsed document) as a ``model``; ``error`` naming ``where``."""
    if isinstance(raw, bytes | str):
        try:
            raw = json.loads(raw)
        except (ValueError, UnicodeDecodeError) as exc:
            raise error(where, f"damaged: not valid JSON ({exc})") from None
    if not isinstance(raw, dict):
        raise error(where, f"damaged: expected a JSON object, found {type(raw).__name__}")
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        raise error(where, f"damaged: {_problems(exc)}") from None


def dump(record: BaseModel) -> dict[str, Any]:
    """The JSON document of ``record``: the fields it was given (a file read back keeps its own fields), by their
    names in the file."""
    return record.model_dump(mode="json", by_alias=True, exclude_unset=True)


def read_record(model: type[R], store: OutputStore, rel: str) -> R:
    """The record at ``rel`` in ``store``; FileNotFoundError when there is none, :class:`DamagedRecord` otherwise."""
    return parse(model, store.read_bytes(rel), store.url(rel))


def write_record(store: OutputStore, rel: str, record: BaseModel) -> None:
    """Write ``record`` at ``rel`` atomically (:meth:`OutputStore.write_json_atomic`)."""
    store.write_json_atomic(rel, dump(record))


def read_file(model: type[R], path: Path, error: type[DamagedRecord] = DamagedRecord) -> R:
    """The record in the local file ``path``; FileNotFoundError when there is none."""
    return parse(model, Path(path).read_bytes(), str(path), error)


def encode_file(record: BaseModel) -> bytes:
    """The bytes :func:`write_file` writes: sorted keys, indent 2, ASCII, no NaN, a trailing newline."""
    return (json.dumps(dump(record), sort_keys=True, indent=2, allow_nan=False) + "\n").encode("utf-8")


def write_file(path: Path, record: BaseModel) -> None:
    """Write ``record`` to the local file ``path`` atomically (:func:`encode_file`)."""
    write_file_atomic(path, encode_file(record))


# -- a job output ------------------------------------------------------------------------------------------------


class JobRecord(Record):
    """job.json: the job's name, its config hash and its whole spec (``JobSpec.model_dump(mode="json")``).

    ``format_version`` 2 hashes the spec without the settings no array depends on; 1 (also a file without the
    field, written before it existed) with them: ``spec.config_hash(format_version)``.
    """

    format_version: Literal[1, 2] = 1
    job: str
    config_hash: str
    spec: dict[str, Any]


class ObjectSourceRecord(Record):
    """One planned object (:class:`factory.generation.objects.ObjectSource`)."""

    index: StrictInt
    object_id: str
    family: str | None
    source_path: str | None
    params: dict[str, Any] | None
    source_root: str | None = None


class PlanRecord(Record):
    """plan.json: the job's objects in catalog order and the rules that name its shards."""

    format_version: Literal[1] = Field(1, alias="version")
    job: str
    config_hash: str
    shard_id_rule: str
    shard_seed_rule: str
    objects: tuple[ObjectSourceRecord, ...]


LedgerState = Literal["planned", "running", "retrying", "done", "failed", "quarantined"]


class LedgerEntry(Record):
    """One object or shard of the ledger; ``reason`` says why it failed or was quarantined."""

    state: LedgerState = "planned"
    attempts: StrictInt = 0
    reason: str | None = None
    object_id: str | None = None
    pose_index: StrictInt | None = None
    datapoints: StrictInt | None = None
    positives: StrictInt | None = None
    reused: StrictBool = False


class LedgerTotals(Record):
    objects: dict[str, StrictInt]
    shards: dict[str, StrictInt]
    datapoints: StrictInt
    positives: StrictInt


class LedgerRecord(Record):
    """ledger.json: the driver's last snapshot of every object and shard (times are Unix seconds)."""

    format_version: Literal[1] = 1
    job: str
    config_hash: str
    started: float
    updated: float
    finished: float | None
    note: str
    totals: LedgerTotals
    objects: dict[str, LedgerEntry]
    shards: dict[str, LedgerEntry]


class ShardRef(Record):
    shard_id: str
    pose_index: StrictInt


class NumericsRecord(Record):
    """What a task computed with (:func:`factory.core.numerics.state`): ``portable`` when numpy, the BLAS and llvmpipe
    ran at the pinned level, so that any x86-64 CPU makes the same arrays; the CPU's model and result-relevant
    flags either way. Manifests written before it have none."""

    portable: bool
    cpu: dict[str, Any]
    numpy_dispatch: tuple[str, ...]
    blas_cores: tuple[str, ...]
    blas_threads: tuple[StrictInt, ...]
    llvmpipe: dict[str, str | None]


class ObjectManifest(Record):
    """objects/<id>.json: an object record's manifest, written after its npz (``sha256`` of the npz bytes)."""

    format_version: Literal[1] = Field(1, alias="version")
    object_id: str
    family: str | None
    source_path: str | None
    content_hash: str
    repairs: tuple[str, ...]
    repair_hausdorff_m: float | None
    config_hash: str
    sha256: str
    shards: tuple[ShardRef, ...]
    summary: dict[str, Any]
    timings_s: dict[str, float]
    code_version: dict[str, Any]
    node: dict[str, Any]
    numerics: NumericsRecord | None = None


class ArrayRecord(Record):
    """One array of a shard (:class:`factory.generation.shards.ArrayInfo`): little-endian dtype, shape, digest,
    bytes."""

    shape: tuple[StrictInt, ...]
    dtype: str
    sha256: str
    nbytes: StrictInt


class StablePoseRecord(Record):
    index: StrictInt
    probability: float
    transform: tuple[tuple[float, ...], ...]  # 4 × 4, table frame from object frame


class RendererRecord(Record):
    backend: str
    vendor: str | None


class ShardLabels(Record):
    positive: StrictInt
    collision_free: StrictInt
    threshold: float


class StoredFiles(Record):
    """What a format-2 shard manifest records of the shard's bytes as stored, so that merge and audit can verify a
    shard by hashing its files instead of decoding it (``factory audit --deep`` still decodes).

    The chain of trust: the writer encoded the chunks from the arrays whose digests ``arrays`` records, compared
    the files on disk with those encoded bytes and hashed the same bytes here, so files matching these digests
    decode to those arrays."""

    files: dict[str, str]  # path in the shard ('/'-separated, e.g. "depth_ims/c/0/0/0/0") → sha256 of its bytes
    nonfinite: dict[str, StrictInt]  # each floating-point array → its NaN and infinite values, counted when written

    def digest(self) -> str:
        """One sha256 of this record (its canonical JSON): what a dataset's shard row keeps of it."""
        return sha256_hex(canonical_json(self.model_dump()))


class ShardManifest(Record):
    """manifests/<id>.json: a committed shard, written after the shard (the commit). Format 2 adds ``stored``
    (:class:`StoredFiles`), written for the local Zarr shards a merge can keep as they are; other shards
    (HDF5, or on a remote store) are format 1, verified by decoding."""

    format_version: Literal[1, 2] = Field(1, alias="version")
    shard_id: str
    path: str
    format: Literal["zarr", "hdf5"]
    job: str
    config_hash: str
    config: dict[str, Any]
    code_version: dict[str, Any]
    packages: dict[str, Any]
    renderer: RendererRecord
    seed: StrictInt
    object_id: str
    object_label: StrictInt
    family: str | None
    content_hash: str
    stable_pose: StablePoseRecord
    datapoints: StrictInt
    arrays: dict[str, ArrayRecord]
    labels: ShardLabels
    timings_s: dict[str, float]
    attempt: StrictInt
    node: dict[str, Any]
    ray_job_id: str | None
    numerics: NumericsRecord | None = None
    stored: StoredFiles | None = None

    @model_validator(mode="after")
    def _stored_in_format_2(self) -> ShardManifest:
        if (self.format_version == 2) != (self.stored is not None):
            raise ValueError(
                f"stored: format 2 records it and format 1 does not (this one: format {self.format_version})"
            )
        return self

    def checked_datapoints(self) -> int:
        """``datapoints``, checked against the length of every array it records (whose shapes and digests the
        shard's data are verified against); ValueError with both numbers otherwise."""
        wrong = {name: a.shape[0] if a.shape else None for name, a in self.arrays.items()}
        wrong = {name: n for name, n in wrong.items() if n != self.datapoints}
        if wrong or not self.arrays:
            shown = ", ".join(f"{k} {v}" for k, v in sorted(wrong.items())) or "no arrays"
            raise ValueError(f"says {self.datapoints!r} datapoints, but its arrays hold {shown}")
        return self.datapoints


# -- a dataset folder --------------------------------------------------------------------------------------------


class FieldInfo(Record):
    dtype: str  # numpy dtype name, e.g. "float32"
    shape: tuple[StrictInt, ...]  # per datapoint


class StorageInfo(Record):
    format: Literal["zarr", "hdf5"]
    path: str
    chunk: StrictInt = Field(gt=0)  # rows per chunk, and per checksum block
    virtual: StrictBool = False  # HDF5 virtual datasets over the job's shards
    # Format 3: "shards" keeps every shard's Zarr arrays as the job wrote them (factory.datasets.shard_layout);
    # "concatenated" is one array per field over all datapoints, the only layout of formats 1 and 2.
    layout: Literal["concatenated", "shards"] = "concatenated"


class MergeSource(Record):
    """Where a merged dataset came from."""

    job: str
    output_uri: str
    config_hash: str
    plan_verified: StrictBool


class ImportSource(Record):
    """Where an imported dataset came from."""

    format: Literal["gqcnn"]
    path: str
    layout: Literal["tensor", "legacy"]
    renamed: dict[str, str]
    split_seed: StrictInt | None
    exported_from: dict[str, Any] | None


class ShardRow(Record):
    """A dataset's record of one shard: its rows ``[start, start + count)`` and its arrays' digests. An import's
    rows are ``pseudo`` (runs of equal labels, with no manifest)."""

    shard_id: str
    pseudo: StrictBool = False
    object_id: str
    object_label: StrictInt | None = None
    family: str | None = None
    pose_index: StrictInt | None = None
    pose_label: StrictInt | None = None
    start: StrictInt = Field(ge=0)
    count: StrictInt = Field(ge=0)
    arrays: dict[str, str] = {}  # field → digest of the shard's rows; merge and import always write it
    # StoredFiles.digest() of the shard's format-2 manifest, in the shard layout: binds the stored files to this
    # record, so that an audit that hashes them (not decodes) trusts no file the merge did not verify.
    stored: str | None = None


class SplitInfo(Record):
    """One stored split: sizes, the fraction asked for, its unit, and the digest of its sorted indices."""

    train: StrictInt
    val: StrictInt
    train_pct: StrictInt | float
    unit: str
    sha256: str
    field_name: str | None = None
    # "plan": the validation objects were drawn from the job's plan before any was generated (the snapshots a
    # `factory train --follow` run trains on), not from the objects present.
    held_out: Literal["plan"] | None = None


class RepairRecord(Record):
    family: str | None
    repairs: tuple[str, ...]
    repair_hausdorff_m: float | None


class DatasetRecord(Record):
    """dataset.json: what a dataset folder is (see :mod:`factory.datasets.dataset`). Written last, so a folder with it
    is complete. Only the fields a reader of the arrays needs are required (a hand-made folder may hold no more)."""

    format_version: Literal[1, 2, 3] = 1
    version_id: str
    name: str | None = None
    source: MergeSource | ImportSource | None = None
    parent_version: str | None = None
    config: dict[str, Any] | None = None
    num_datapoints: StrictInt = Field(ge=0)
    fields: dict[str, FieldInfo]
    storage: StorageInfo
    shards: tuple[ShardRow, ...] = ()
    splits: dict[str, SplitInfo] = {}
    missing: tuple[str, ...] = ()
    quarantined: tuple[str, ...] = ()
    repaired: dict[str, RepairRecord] = {}
    merged_with: dict[str, Any] | None = None
    imported_with: dict[str, Any] | None = None

    @model_validator(mode="after")
    def _layout(self) -> DatasetRecord:
        if self.storage.layout == "shards" and (self.format_version < 3 or self.storage.format != "zarr"):
            raise ValueError(
                f"storage.layout 'shards' needs format_version 3 or later and zarr storage (this one: format "
                f"{self.format_version}, {self.storage.format})"
            )
        return self

    @property
    def config_hash(self) -> str | None:
        """The config hash of the job a merged dataset came from; None for an import."""
        return self.source.config_hash if isinstance(self.source, MergeSource) else None


class ChecksumsRecord(Record):
    """checksums.json: the digest of every block of ``block_rows`` rows of every field, in row order. Formats 2
    and 3 digest with :func:`factory.core.hashing.array_digest`, format 1 with the legacy block digest. In the shard
    layout only the fields merge rewrites (the relabelled counters) have blocks: every other field is checked
    shard by shard against the digests of ``dataset.json``'s shard rows."""

    format_version: Literal[1, 2, 3] = 1
    block_rows: StrictInt = Field(gt=0)
    blocks: dict[str, tuple[str, ...]]


class StatsRecord(OpenRecord):
    """stats.json: :func:`factory.datasets.statistics.compute_stats` and the band check; open, as the statistics
    grow."""

    format_version: Literal[1] = 1
    version_id: str | None
    threshold: float
    num_datapoints: StrictInt
    positive_fraction: float | None
    collision_free_rate: float | None
    repairs: dict[str, Any]
    families: dict[str, dict[str, Any]]
    objects: dict[str, dict[str, Any]]


class ExportedFrom(Record):
    """The dataset an export was made from (older exports recorded fewer of these)."""

    format: Literal["grasp-factory"]
    format_version: StrictInt | None = None
    version_id: str
    name: str | None = None
    source: dict[str, Any] | None = None
    parent_version: str | None = None
    num_datapoints: StrictInt | None = None
    path: str | None = None


class ExportedObject(Record):
    object_id: str | None
    family: str | None


class ExportMetadata(Record):
    """A gqcnn export's metadata.json (the layout leaves it free-form): what the tensors cannot say, so that an
    import names objects and poses again. Exports older than ``objects`` and ``poses`` lack them."""

    format_version: Literal[1] = 1
    renamed: dict[str, str] = {}
    exported_from: ExportedFrom
    exported_with: dict[str, Any] = {}
    objects: dict[str, ExportedObject] = {}
    poses: dict[str, StrictInt | None] = {}
