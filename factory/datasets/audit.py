"""`factory audit`: check a dataset folder against everything it records about itself.

Checks, each reported by name: the schema (fields, dtypes, shapes), the counts, the continuity of shard row
ranges and label counters, duplicate shards and datapoints, the sha256 of every block of every array, the
shard manifests (present, unedited, one config hash, one code version, portable numerics: made with the arithmetic
every x86-64 CPU shares, :mod:`factory.core.numerics`), the version id, the statistics (recomputed and compared), and
optionally that K randomly chosen shards regenerate byte-identically from the
job that made them.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import partial

import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeRemainingColumn

from factory.core import numerics
from factory.core.formats import ArrayRecord, MergeSource, NumericsRecord, ShardManifest, ShardRow, StoredFiles
from factory.core.hashing import canonical_json
from factory.core.layout import CHECKSUMS_FILE, DATASET_FILE, STATS_FILE, ZARR_DATA
from factory.core.progress import progress as progress_on_stderr
from factory.core.spec import parse_recorded_spec
from factory.core.spec_files import SpecError
from factory.datasets.dataset import (
    DamagedData,
    Dataset,
    DatasetError,
    DatasetLocation,
    partitions,
    split_checksum,
)
from factory.datasets.dataset import job_format as job_format_of
from factory.datasets.shard_layout import RELABELLED, shard_folder
from factory.generation.shards import stored_shard_problems


@dataclass
class AuditReport:
    """Problems found, by check; a check with no problem passed."""

    dataset: str
    checks: dict[str, list[str]] = field(default_factory=dict)

    def add(self, check: str, problem: str | None = None) -> None:
        self.checks.setdefault(check, [])
        if problem is not None:
            self.checks[check].append(problem)

    @property
    def ok(self) -> bool:
        return not any(self.checks.values())

    def render(self) -> str:
        lines = [f"audit of {self.dataset}: {'OK' if self.ok else 'FAILED'}"]
        for check, problems in self.checks.items():
            lines.append(f"  {'ok  ' if not problems else 'FAIL'} {check}")
            lines += [f"         - {p}" for p in problems[:25]]
            if len(problems) > 25:
                lines.append(f"         … and {len(problems) - 25} more")
        return "\n".join(lines)


def _schema(ds: Dataset, report: AuditReport) -> bool:
    report.add("schema")
    if ds.format == "hdf5":
        try:
            ds.check_sources()
        except DamagedData as exc:  # the missing files named; their rows read as zeros and fail the checksums
            report.add("schema", str(exc))
    try:
        handles = ds._open()
    except Exception as exc:  # noqa: BLE001 - any failure to open is the finding
        report.add("schema", f"data unreadable: {type(exc).__name__}: {exc}")
        return False
    for name in sorted(set(handles) - set(ds.fields)):
        report.add("schema", f"unexpected array {name!r}")
    ok = True
    for name, info in ds.record.fields.items():
        if name not in handles:
            report.add("schema", f"array {name!r} missing")
            ok = False
            continue
        h = handles[name]
        want_shape = (ds.num_datapoints, *info.shape)
        if np.dtype(h.dtype) != np.dtype(info.dtype) or tuple(h.shape) != want_shape:
            report.add(
                "schema",
                f"array {name!r} is {np.dtype(h.dtype)} {tuple(h.shape)}, expected {info.dtype} {want_shape}",
            )
            ok = False
    return ok


def _rows(ds: Dataset, report: AuditReport) -> None:
    shards = ds.record.shards
    report.add("counts")
    total = sum(s.count for s in shards)
    if shards and total != ds.num_datapoints:
        report.add("counts", f"shards hold {total} datapoints, dataset.json says {ds.num_datapoints}")
    report.add("index continuity")
    expected_start, previous_pose = 0, -1
    for s in shards:
        if s.start != expected_start:
            report.add("index continuity", f"shard {s.shard_id} starts at row {s.start}, expected {expected_start}")
        pose = previous_pose + 1 if s.pose_label is None else s.pose_label
        # A merge numbers every stable pose, empty ones too; an import only sees poses that have rows.
        if pose != previous_pose + 1 and not (s.pseudo and pose > previous_pose):
            report.add("index continuity", f"shard {s.shard_id} has pose label {pose}, expected {previous_pose + 1}")
        expected_start, previous_pose = s.start + s.count, pose
    report.add("duplicates")
    ids = [s.shard_id for s in shards]
    for sid in sorted({x for x in ids if ids.count(x) > 1}):
        report.add("duplicates", f"shard {sid} is listed {ids.count(sid)} times")
    contents: dict[str, str] = {}
    for s in shards:
        key = canonical_json(s.arrays)
        if s.count and key in contents:
            report.add("duplicates", f"shard {s.shard_id} has the same arrays as shard {contents[key]}")
        contents.setdefault(key, s.shard_id)


Piece = Callable[[], list[tuple[str, str]]]  # one unit of the checksum pass: its (check, problem) pairs


def _checked(what: str, read: Callable[[], np.ndarray], want: str, digest: Callable) -> list[tuple[str, str]]:
    """(check, problem) pairs of one decoded piece: unreadable, stored with another dtype or shape, not finite, or
    not matching digest ``want``."""
    try:
        block = read()
        actual = digest(block)
    except DamagedData as exc:  # a shard's array of another dtype or shape than dataset.json's
        return [(exc.check, str(exc))]
    except Exception as exc:  # noqa: BLE001 - a truncated or corrupt chunk raises in the codec
        return [("checksums", f"{what}: unreadable ({type(exc).__name__}: {exc})")]
    problems = []
    if block.dtype.kind == "f" and not np.isfinite(block).all():
        bad = int(np.count_nonzero(~np.isfinite(block)))
        problems.append(("finite values", f"{what}: {bad} NaN or infinite value(s)"))
    if actual != want:
        problems.append(("checksums", f"{what}: sha256 mismatch"))
    return problems


@dataclass(frozen=True)
class _Manifest:
    """What the audit keeps of one shard manifest, read once (a parsed manifest holds the job's whole config, some
    100 KB: thousands of them would not fit beside the data)."""

    arrays: dict[str, ArrayRecord]
    datapoints: int
    shard_id: str
    config_hash: str
    code: str  # canonical JSON of its code version
    numerics: NumericsRecord | None
    stored: StoredFiles | None

    @classmethod
    def of(cls, m: ShardManifest) -> _Manifest:
        code = canonical_json(m.code_version)
        return cls(m.arrays, m.datapoints, m.shard_id, m.config_hash, code, m.numerics, m.stored)


def _read_manifests(ds: Dataset, tick: Callable[[], None]) -> dict[str, _Manifest | str]:
    """Each shard row's manifest (an import's pseudo-shards have none), or the problem that stands for it
    (missing, damaged); ``tick`` after each."""
    out: dict[str, _Manifest | str] = {}
    for row in ds.record.shards:
        if row.pseudo:
            continue
        try:
            m = ds.manifest(row.shard_id)
            out[row.shard_id] = f"manifest of shard {row.shard_id} missing" if m is None else _Manifest.of(m)
        except DatasetError as exc:
            out[row.shard_id] = str(exc)
        tick()
    return out


def _bound_manifest(row: ShardRow, manifests: dict[str, _Manifest | str]) -> _Manifest | None:
    """The format-2 manifest of a shard-layout row when dataset.json binds it (the row's ``stored`` digest and
    array digests are the manifest's), so that hashing the shard's files verifies its data; else None (then the
    shard is decoded, and :func:`_manifests` reports a manifest that does not match)."""
    m = manifests.get(row.shard_id)
    if row.stored is None or not isinstance(m, _Manifest) or m.stored is None or m.stored.digest() != row.stored:
        return None
    return m if {k: v.sha256 for k, v in m.arrays.items()} == row.arrays else None


def _decoded_checked(ds: Dataset, row: ShardRow, names: list[str]) -> list[tuple[str, str]]:
    """(check, problem) pairs of a shard of the shard layout decoded: each of its fields ``names`` against the
    row's digest."""
    problems = []
    for name in names:
        what = f"{ds.uri}: shard {row.shard_id} field {name!r}"
        read = partial(ds.shard_rows, name, row)
        problems += _checked(what, read, row.arrays.get(name, "(no digest recorded)"), ds.digest)
    return problems


def _stored_checked(ds: Dataset, row: ShardRow, m: _Manifest, names: list[str]) -> list[tuple[str, str]]:
    """(check, problem) pairs of a shard of the shard layout verified by its stored bytes: every file hashed
    against manifest ``m``, which must declare fields ``names`` as dataset.json does; the non-finite values the
    writer counted. A shard whose files differ is decoded too, to say what the change did."""
    what = f"{ds.uri}: shard {row.shard_id}"
    assert m.stored is not None  # _bound_manifest's
    problems = []
    for name in names:
        info, declared = m.arrays.get(name), ds.fields[name]
        want = (row.count, *declared["shape"])
        if info is None or np.dtype(info.dtype) != np.dtype(declared["dtype"]) or tuple(info.shape) != want:
            got = "missing" if info is None else f"{info.dtype} {tuple(info.shape)}"
            problems.append(("schema", f"{what} field {name!r}: stored as {got}, dataset.json says {want}"))
    changed = stored_shard_problems(ds.store, f"{ZARR_DATA}/{shard_folder(row.shard_id)}", m.stored)
    problems += [("checksums", p) for p in changed]
    if changed:
        problems += _decoded_checked(ds, row, names)
    problems += [
        ("finite values", f"{what} field {name!r}: {n} NaN or infinite value(s), counted when it was written")
        for name, n in sorted(m.stored.nonfinite.items())
        if n and name in names
    ]
    return problems


def _pieces(ds: Dataset, manifests: dict[str, _Manifest | str], deep: bool) -> tuple[list[Piece], list[str]]:
    """What the checksum pass reads: every block of ``block_rows`` rows of each field checksums.json lists and,
    in the shard layout, every shard's other fields, checked against its shard row (in dataset.json: checked even
    when checksums.json is missing or damaged, which is reported). A shard whose format-2 manifest the row binds
    is verified by hashing its stored files; without ``deep`` that is all, with it (and for any other shard) its
    arrays are decoded and checked against the row's digests. Returns the pieces and the problems of
    checksums.json found on the way."""
    sharded = [] if ds.layout == "concatenated" else [n for n in ds.fields if n not in RELABELLED]
    pieces: list[Piece] = []
    problems: list[str] = []
    for row in ds.record.shards if sharded else ():
        if not row.count:
            continue
        bound = None if deep else _bound_manifest(row, manifests)
        if bound is not None:
            pieces.append(partial(_stored_checked, ds, row, bound, sharded))
        else:
            pieces.append(partial(_decoded_checked, ds, row, sharded))
    try:
        recorded = ds.checksums()
    except DatasetError as exc:
        return pieces, [str(exc)]
    if recorded is None:
        return pieces, [f"{CHECKSUMS_FILE} missing"]
    if recorded.format_version != ds.record.format_version:
        formats = f"{CHECKSUMS_FILE} is format {recorded.format_version}, {DATASET_FILE} {ds.record.format_version}"
        return pieces, [formats]
    rows = recorded.block_rows
    expected_blocks = -(-ds.num_datapoints // rows)
    for name in ds.fields:
        if name in sharded:
            continue
        want_blocks = recorded.blocks.get(name)
        if want_blocks is None:
            if expected_blocks:  # an empty dataset has no blocks to sum
                problems.append(f"no checksums for {name!r}")
            continue
        if len(want_blocks) != expected_blocks:
            problems.append(f"{name!r}: {len(want_blocks)} block checksums for {expected_blocks} blocks")
        for b in range(min(expected_blocks, len(want_blocks))):
            start, stop = b * rows, min((b + 1) * rows, ds.num_datapoints)
            what = f"{name!r} rows {start}–{stop}"
            pieces.append(partial(_checked, what, partial(ds.read, name, start, stop), want_blocks[b], ds.digest))
    return pieces, problems


def _blocks(report: AuditReport, pieces: tuple[list[Piece], list[str]], tick: Callable[[], None]) -> None:
    """Every stored block of every array against its recorded sha256, and floats finite (:func:`_pieces`'s
    pieces and problems), read on a few threads (decompression and hashing release the GIL); ``tick`` after
    each piece."""
    report.add("checksums")
    report.add("finite values")
    for problem in pieces[1]:
        report.add("checksums", problem)
    if not pieces[0]:
        return
    threads = max(2, os.cpu_count() or 1)
    with ThreadPoolExecutor(threads) as pool:
        for problems in pool.map(lambda piece: piece(), pieces[0]):
            for check, problem in problems:
                report.add(check, problem)
            tick()


def _keys(ds: Dataset, report: AuditReport) -> None:
    """Every datapoint's key (object, stable pose, image, grasp) is unique and agrees with its shard row."""
    names = ("obj_labels", "pose_labels", "image_labels", "grasp_ids")
    if not all(n in ds.fields for n in names):
        return
    try:
        cols = [ds.read(n).astype(np.int64) for n in names]
    except Exception:  # noqa: BLE001 - unreadable data is reported by the checksum check
        return
    repeats = len(cols[0]) - _distinct_rows(cols)
    if repeats:
        report.add("duplicates", f"{repeats} datapoints repeat another's (object, pose, image, grasp)")
    for s in ds.record.shards:
        block = slice(s.start, s.start + s.count)
        pose = -1 if s.pose_label is None else s.pose_label
        if s.count and (np.any(cols[0][block] != s.object_label) or np.any(cols[1][block] != pose)):
            report.add("index continuity", f"rows of shard {s.shard_id} carry other object or pose labels")


def _distinct_rows(cols: list[np.ndarray]) -> int:
    """How many distinct rows the equal-length non-negative int64 columns make together. Packed into one int64 key
    where their ranges fit in 63 bits (one 1-D sort of millions of keys instead of a row-wise one, several times
    faster), else row-wise."""
    if not len(cols[0]):
        return 0
    if min(int(c.min()) for c in cols) >= 0:
        bits = [max(1, int(c.max()).bit_length()) for c in cols]
        if sum(bits) <= 63:
            key = np.zeros(len(cols[0]), dtype=np.int64)
            for c, b in zip(cols, bits, strict=True):
                key = (key << b) | c
            return len(np.unique(key))
    return len(np.unique(np.stack(cols, axis=1), axis=0))


def _manifests(ds: Dataset, manifests: dict[str, _Manifest | str], report: AuditReport) -> None:
    report.add("manifests")
    configs: dict[str, list[str]] = {}
    codes: dict[str, list[str]] = {}
    cpu_specific: dict[str, list[str]] = {}
    for s in ds.record.shards:
        if s.pseudo:  # row ranges of an imported dataset: no job made them, so no manifest
            continue
        m = manifests[s.shard_id]
        if isinstance(m, str):
            report.add("manifests", m)
            continue
        recorded = {k: v.sha256 for k, v in m.arrays.items()}
        stored = None if m.stored is None else m.stored.digest()
        if (
            recorded != s.arrays
            or m.datapoints != s.count
            or m.shard_id != s.shard_id
            or (s.stored is not None and stored != s.stored)
        ):
            report.add("manifests", f"manifest of shard {s.shard_id} does not match the dataset's record of it")
        configs.setdefault(m.config_hash, []).append(s.shard_id)
        codes.setdefault(m.code, []).append(s.shard_id)
        if m.numerics is not None and not m.numerics.portable:
            cpu_specific.setdefault(describe_numerics(m.numerics), []).append(s.shard_id)
    report.add("one config")
    source = ds.record.config_hash
    if len(configs) > 1 or (source and configs and set(configs) != {source}):
        for h, shards in sorted(configs.items()):
            report.add("one config", f"config {h[:16]}… in {len(shards)} shard(s), e.g. {shards[0]}")
    report.add("one code version")
    if len(codes) > 1:
        for code, shards in sorted(codes.items()):
            report.add("one code version", f"{code} in {len(shards)} shard(s)")
    report.add("portable numerics")
    for where, shards in sorted(cpu_specific.items()):
        report.add(
            "portable numerics",
            f"{len(shards)} shard(s), e.g. {shards[0]}, computed with {where}: "
            "their bytes hold only on that kind of CPU",
        )


def describe_numerics(record: NumericsRecord | None) -> str:
    """One line on what a task computed with: the CPU, its result-relevant flags and, unless portable, the
    libraries' levels."""
    if record is None:
        return "numerics not recorded (made before factory.core.numerics)"
    cpu = record.cpu
    where = f"{cpu.get('model', '?')} [{' '.join(cpu.get('flags', [])) or 'no flags read'}]"
    if record.portable:
        return f"{where}, portable numerics"
    return (
        f"{where}, CPU-specific numerics (numpy {'/'.join(record.numpy_dispatch)}, "
        f"BLAS {'/'.join(record.blas_cores)} x{'/'.join(map(str, record.blas_threads))}, "
        f"llvmpipe caps {record.llvmpipe.get('GALLIUM_OVERRIDE_CPU_CAPS') or 'native'})"
    )


def _config(ds: Dataset, report: AuditReport) -> None:
    """The dataset's job spec must hash to the config its shards were made under, and (where the objects can be
    listed again) make the plan the shards cover: an edited seed or a plan with an object removed is found here."""
    config, source = ds.record.config, ds.record.source
    if config is None or not isinstance(source, MergeSource):
        return  # an import: no job config to check
    from factory.generation.job_plan import make_plan
    from factory.generation.objects import SourceError

    # A merged dataset hashes its config the way its job's format does.
    job_format = job_format_of(ds.record.format_version)
    report.add("config hash")
    try:
        spec = parse_recorded_spec(config, f"{ds.uri}/{DATASET_FILE} config")
    except SpecError as exc:
        report.add("config hash", f"the dataset's config is not a valid job spec: {exc.problems[0]}")
        return
    actual = spec.config_hash(job_format)
    if actual != source.config_hash:
        report.add(
            "config hash",
            f"the config in {DATASET_FILE} hashes to {actual[:16]}…, but the dataset records "
            f"{source.config_hash[:16]}… (its shards' config): the config was edited after the merge",
        )
        return
    report.add("plan")
    try:
        planned = [o.object_id for o in make_plan(spec, job_format).objects]
    except SourceError:
        return  # the objects cannot be listed here (a mesh folder elsewhere): nothing to compare
    present = {s.object_id for s in ds.record.shards}
    accounted = present | set(ds.record.quarantined)
    missing_objects = {_object_of(entry) for entry in ds.record.missing}
    absent = [o for o in planned if o not in accounted and o not in missing_objects]
    foreign = sorted(present - set(planned))
    if absent:
        report.add(
            "plan",
            f"{len(absent)} planned object(s) neither in the dataset nor recorded as missing or "
            f"quarantined: {', '.join(absent[:10])}",
        )
    if foreign:
        report.add("plan", f"{len(foreign)} object(s) not in the plan of its config: {', '.join(foreign[:10])}")


def _object_of(missing: str) -> str:
    """The object a merge's 'missing' entry names: 'object X (…)' or 'shard S (object X, pose P)'."""
    if missing.startswith("object "):
        return missing.split()[1]
    return missing.rsplit("(object ", 1)[-1].split(",")[0]


def _version(ds: Dataset, report: AuditReport) -> None:
    report.add("version id")
    try:
        expected = ds.expected_version()
    except DatasetError as exc:  # a damaged checksums.json, reported by the checksum pass too
        report.add("version id", f"cannot recompute: {exc}")
        expected = None
    if expected is not None and expected != ds.version:
        report.add("version id", f"version id {ds.version} does not match the content it lists ({expected})")
    # Imports too: their splits are recorded and used like a merge's.
    report.add("splits")
    for name, info in ds.record.splits.items():
        try:
            train, val = ds.split(name)
        except Exception as exc:  # noqa: BLE001 - a missing or unreadable split file is the finding
            report.add("splits", f"split {name!r} unreadable: {exc}")
            continue
        if split_checksum(train, val, ds.record.format_version) != info.sha256:
            report.add("splits", f"split {name!r} does not match its checksum")
        if not partitions(train, val, ds.num_datapoints):
            report.add("splits", f"split {name!r} does not partition the {ds.num_datapoints} datapoints")


def _stats(ds: Dataset, report: AuditReport) -> None:
    from factory.datasets.statistics import COLLISION_FIELD, EPSILON_FIELD, compute_stats

    report.add("statistics")
    if not {EPSILON_FIELD, COLLISION_FIELD} <= set(ds.fields):
        return  # no labels (an import of images alone): no statistics are written, so none can be wrong
    try:
        stored = ds.stats()
    except DatasetError as exc:
        report.add("statistics", str(exc))
        return
    if stored is None:
        report.add("statistics", f"{STATS_FILE} missing")
        return
    try:
        fresh = compute_stats(ds)
    except Exception as exc:  # noqa: BLE001 - unreadable data is reported elsewhere
        report.add("statistics", f"cannot recompute: {type(exc).__name__}: {exc}")
        return
    for key in ("num_datapoints", "positive_fraction", "collision_free_rate", "repairs"):
        if getattr(stored, key) != fresh.get(key):
            report.add("statistics", f"{key}: stored {getattr(stored, key)!r}, recomputed {fresh.get(key)!r}")
    strangers = sorted(set(ds.record.repaired) - set(fresh["objects"]))
    if strangers:
        report.add(
            "statistics", f"dataset.json records repairs of objects it does not hold: {', '.join(strangers[:10])}"
        )


def _reproduce(ds: Dataset, k: int, seed: int, report: AuditReport) -> None:
    """Regenerate k random shards from scratch, object stage included, and compare them byte for byte."""
    from factory.core.formats import ObjectManifest, read_record
    from factory.core.layout import PLAN_FILE, record_paths
    from factory.core.storage import OutputStore
    from factory.generation.job_output import read_plan
    from factory.generation.job_plan import object_sources_of
    from factory.generation.shards import read_shard
    from factory.generation.tasks import TaskContext, object_task, shard_task  # regenerating is running the tasks again

    check = f"reproduce {k} shard(s)"
    report.add(check)
    source = ds.record.source
    if not isinstance(source, MergeSource) or ds.record.config is None:
        report.add(check, "the dataset records no source job to regenerate from")
        return
    job = OutputStore(source.output_uri)
    if not job.exists(PLAN_FILE):
        report.add(check, f"{source.output_uri}: no {PLAN_FILE} to regenerate from")
        return
    sources = {o.object_id: o for o in object_sources_of(read_plan(job))}
    spec_json = dict(ds.record.config)
    shards = ds.record.shards
    rng = np.random.default_rng(seed)
    picks = rng.choice(len(shards), size=min(k, len(shards)), replace=False)
    here = describe_numerics(NumericsRecord(**numerics.state()))
    with tempfile.TemporaryDirectory(prefix="audit-reproduce-") as tmp:
        scratch = OutputStore(tmp)
        for i in sorted(picks):
            s = shards[i]
            manifest: ShardManifest | None = ds.manifest(s.shard_id)
            if manifest is None:
                report.add(check, f"shard {s.shard_id}: no manifest to regenerate it from")
                continue
            # Render with the backend that made the shard: backends differ in the last bits of depth.
            spec_json["render"] = {**spec_json["render"], "backend": manifest.renderer.backend}
            spec = parse_recorded_spec(spec_json, f"{ds.uri}/{DATASET_FILE} config")
            ctx = TaskContext(spec.model_dump(mode="json"), tmp, config_hash=source.config_hash)
            try:
                object_task(ctx, sources[s.object_id])
                _, record_manifest = record_paths(s.object_id)
                fresh_record = read_record(ObjectManifest, scratch, record_manifest)
                made_record = read_record(ObjectManifest, job, record_manifest)
                if fresh_record.sha256 != made_record.sha256:
                    report.add(
                        check,
                        f"object {s.object_id}: the regenerated grasp record differs (made on "
                        f"{describe_numerics(made_record.numerics)}; regenerated on {here})",
                    )
                assert s.pose_index is not None and s.object_label is not None  # a merged row has both
                shard_task(ctx, s.object_id, s.shard_id, s.pose_index, s.object_label)
            except Exception as exc:  # noqa: BLE001 - a failure to regenerate is the finding
                report.add(check, f"shard {s.shard_id}: cannot regenerate ({type(exc).__name__}: {exc})")
                continue
            fresh = read_shard(scratch, s.shard_id, manifest.format)
            # Where a difference may come from: the CPU and numerics of the maker and of this regeneration.
            made = f" (made on {describe_numerics(manifest.numerics)}; regenerated on {here})"
            for name in ds.fields:
                if name in RELABELLED:  # renumbered by the merge
                    continue
                if fresh[name].tobytes() != ds.read(name, s.start, s.start + s.count).tobytes():
                    report.add(check, f"shard {s.shard_id}: {name!r} differs when regenerated{made}")


def audit_dataset(
    root: DatasetLocation, reproduce: int = 0, seed: int = 0, progress: bool = False, deep: bool = False
) -> AuditReport:
    """Run every check on a dataset folder (see the module docstring); ``deep`` decodes every shard of the shard
    layout too, where its stored bytes would do (:func:`_pieces`); ``progress`` shows a bar on stderr."""
    ds = Dataset(root, verify=False)  # every finding is reported, none refused
    report = AuditReport(ds.uri)
    columns = (TextColumn("audit {task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    try:
        with progress_on_stderr(*columns, enabled=progress) as bar:
            task = bar.add_task("manifests", total=len(ds.record.shards))
            manifests = _read_manifests(ds, lambda: bar.advance(task))
            pieces = _pieces(ds, manifests, deep)
            blocks = len(pieces[0])
            bar.update(task, description="schema", completed=0, total=blocks + 7 + reproduce)

            def step(name: str) -> None:
                bar.update(task, description=name, advance=1)

            schema_ok = _schema(ds, report)
            step("rows")
            _rows(ds, report)
            step("checksums")
            if schema_ok:
                _blocks(report, pieces, lambda: bar.advance(task))
                step("keys")
                _keys(ds, report)
            step("manifests")
            _manifests(ds, manifests, report)
            step("config")
            _config(ds, report)
            step("version")
            _version(ds, report)
            step("statistics")
            if schema_ok:
                _stats(ds, report)
            if reproduce:
                bar.update(task, description=f"reproduce {reproduce} shard(s)")
                _reproduce(ds, reproduce, seed, report)
            bar.update(task, completed=blocks + 7 + reproduce, description="done")
    finally:
        ds.close()
    return report
