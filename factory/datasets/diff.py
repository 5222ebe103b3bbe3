"""`factory diff A B`: how two datasets differ in content, config, code and packages, objects, counts and labels.

Content is compared by digest, never by summary: each field shard by shard (the digests of dataset.json's shard
rows, which every read is checked against) and each split by its recorded digest. Label statistics come from
stats.json and only describe; two datasets with the same statistics may hold different data.
"""

from __future__ import annotations

import json
from typing import Any

from factory.core.hashing import canonical_json
from factory.core.spec import parse_recorded_spec
from factory.core.spec_files import SpecError, spec_differences
from factory.datasets.dataset import Dataset
from factory.datasets.statistics import object_keys


def resolved_config(config: dict[str, Any], where: str) -> dict[str, Any]:
    """A recorded job config with every field its record leaves out filled in as the record means it (a field added
    later, at the behaviour the data was made with: :func:`parse_recorded_spec`), so two configs are compared by
    what they did rather than by which fields their files hold; one that is not a valid spec, as recorded."""
    try:
        return parse_recorded_spec(config, where).model_dump(mode="json")
    except SpecError:
        return config


def summarize(ds: Dataset) -> dict[str, Any]:
    """What `factory diff` compares of one dataset."""
    stats = ds.stats()
    codes, packages = set(), set()
    for _, m in ds.manifests():
        if m is not None:
            codes.add(canonical_json(m.code_version))
            packages.add(canonical_json(m.packages))
    families = stats.families if stats is not None else {}
    objects = object_keys(ds)
    return {
        "version": ds.version,
        "config": resolved_config(ds.record.config, f"{ds.uri}/dataset.json config") if ds.record.config else {},
        "code_versions": sorted(codes),
        "packages": [json.loads(p) for p in sorted(packages)],
        "objects": dict(sorted(objects.items())),  # object id -> content key
        "counts": {"datapoints": ds.num_datapoints, "shards": len(ds.record.shards), "objects": len(objects)},
        "stats": {
            "positive_fraction": stats.positive_fraction if stats is not None else None,
            "collision_free_rate": stats.collision_free_rate if stats is not None else None,
        },
        "families": {k: v.get("positive_fraction") for k, v in families.items()},
    }


def content_differences(a: Dataset, b: Dataset) -> list[str]:
    """How the stored data of ``a`` and ``b`` differ, by digest: fields only one has, fields whose arrays differ in
    the shards both hold (same shard id), shards only one holds, and splits whose recorded digests differ."""
    out = [f"field {f} only in {'A' if f in a.fields else 'B'}" for f in sorted(set(a.fields) ^ set(b.fields))]
    rows_a = {s.shard_id: s.arrays for s in a.record.shards}
    rows_b = {s.shard_id: s.arrays for s in b.record.shards}
    common = [sid for sid in rows_a if sid in rows_b]
    for field in sorted(set(a.fields) & set(b.fields)):
        differ = [sid for sid in common if rows_a[sid].get(field) != rows_b[sid].get(field)]
        if differ:
            out.append(f"{field}: differs in {len(differ)} of the {len(common)} shards both hold, e.g. {differ[0]}")
    for side, mine, other in (("A", rows_a, rows_b), ("B", rows_b, rows_a)):
        only = [sid for sid in mine if sid not in other]
        if only:
            out.append(f"{len(only)} shard(s) only in {side}, e.g. {only[0]}")
    for name in sorted(set(a.record.splits) | set(b.record.splits)):
        sa, sb = a.record.splits.get(name), b.record.splits.get(name)
        if sa is None or sb is None:
            out.append(f"split {name} only in {'A' if sb is None else 'B'}")
        elif sa.sha256 != sb.sha256:
            out.append(f"split {name}: other rows ({sa.train}/{sa.val} → {sb.train}/{sb.val} train/val)")
    return out


def object_differences(a: dict[str, str], b: dict[str, str]) -> list[str]:
    """How two datasets' objects differ (object id -> content key, :func:`object_keys`): ids only one has, and ids
    both have whose meshes differ (two jobs name their objects alike, p00000…, whatever the meshes). An object
    whose mesh one side does not record (``id:`` keys: an import) is not called different."""
    out = []
    for side, mine, other in (("A", a, b), ("B", b, a)):
        only = sorted(set(mine) - set(other))
        if only:
            out.append(f"only in {side} ({len(only)}): {', '.join(only[:20])}")
    known = [i for i in set(a) & set(b) if a[i].startswith("sha256:") and b[i].startswith("sha256:")]
    changed = sorted(i for i in known if a[i] != b[i])
    if changed:
        out.append(
            f"another object under the same id ({len(changed)} of {len(set(a) & set(b))}): {', '.join(changed[:20])}"
        )
    return out


def diff_datasets(a: Dataset, b: Dataset) -> dict[str, list[str]]:
    """Differences by section; an empty list means the section is the same."""
    sa, sb = summarize(a), summarize(b)
    out: dict[str, list[str]] = {"content": content_differences(a, b)}
    if bool(sa["config"]) != bool(sb["config"]):
        out["config"] = [f"only {'A' if sa['config'] else 'B'} records a job config (the other was imported)"]
    else:
        out["config"] = spec_differences(sa["config"], sb["config"])
    out["code versions"] = (
        [] if sa["code_versions"] == sb["code_versions"] else [f"A: {sa['code_versions']}", f"B: {sb['code_versions']}"]
    )
    pa = {k: v for p in sa["packages"] for k, v in p.items()}
    pb = {k: v for p in sb["packages"] for k, v in p.items()}
    out["packages"] = [f"{k}: {pa.get(k)} → {pb.get(k)}" for k in sorted(set(pa) | set(pb)) if pa.get(k) != pb.get(k)]
    out["objects"] = object_differences(sa["objects"], sb["objects"])
    out["counts"] = [f"{k}: {v} → {sb['counts'][k]}" for k, v in sa["counts"].items() if v != sb["counts"][k]]
    labels = [f"{k}: {v} → {sb['stats'][k]}" for k, v in sa["stats"].items() if v != sb["stats"][k]]
    fams = sorted(set(sa["families"]) | set(sb["families"]))
    labels += [
        f"family {f} positive fraction: {sa['families'].get(f)} → {sb['families'].get(f)}"
        for f in fams
        if sa["families"].get(f) != sb["families"].get(f)
    ]
    out["label statistics"] = labels
    return out


def render(a: Dataset, b: Dataset, diffs: dict[str, list[str]]) -> str:
    lines = [f"A {a.uri} (version {a.version})", f"B {b.uri} (version {b.version})"]
    if a.version == b.version:
        lines.append("same version id: identical data")
    for section, items in diffs.items():
        lines.append(f"{section}: {'same' if not items else ''}")
        lines += [f"  {item}" for item in items]
    return "\n".join(lines)
