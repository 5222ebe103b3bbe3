"""The dataset card (README.md of a dataset folder): what it holds, its labels, configuration and provenance."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from factory.core.formats import MergeSource, RepairRecord, ShardManifest
from factory.core.layout import GALLERY_FILE, PLOTS_DIR
from factory.datasets.dataset import Dataset
from factory.datasets.report.gallery import GALLERY_PER_CLASS, GALLERY_SEED, IMAGE_FIELD
from factory.datasets.report.plots import PLOT_FILES
from factory.datasets.statistics import DEXNET2_POSITIVE_FRACTION, DEXNET2_THRESHOLD, NO_FAMILY, num, pct


def dataset_manifests(ds: Dataset) -> list[ShardManifest]:
    """The shard manifests stored with the dataset, in dataset order (files that are absent are skipped)."""
    return [m for _, m in ds.manifests() if m is not None]


DEXNET2_BIBTEX = """@inproceedings{mahler2017dexnet2,
  title     = {Dex-Net 2.0: Deep Learning to Plan Robust Grasps with Synthetic Point Clouds and Analytic Grasp Metrics},
  author    = {Mahler, Jeffrey and Liang, Jacky and Niyaz, Sherdil and Laskey, Michael and Doan, Richard and
               Liu, Xinyu and Aparicio Ojea, Juan and Goldberg, Ken},
  booktitle = {Robotics: Science and Systems (RSS)},
  year      = {2017}
}"""


def _shareable(location: str | None) -> str | None:
    """A location as a card shows it: a URL as it is; a local path by its last component alone, since a card is
    shared and the path says only where it was on the machine that made it."""
    if location is None or "://" in location and not location.startswith("file://"):
        return location
    return f"{Path(location.removeprefix('file://')).name} (a local folder)"


def front_matter(ds: Dataset, extra: list[str] | None = None) -> list[str]:
    """The card's YAML front matter, as dataset hubs read it: name, license (the job spec's, else unknown),
    tags, the version id and the code that made the dataset; then the YAML lines ``extra`` (an export's
    ``configs``)."""
    meta = ds.record
    license_id = (meta.config or {}).get("license") or "unknown"
    generator = _code((meta.merged_with or meta.imported_with or {}).get("code_version"))
    return [
        "---",
        f"pretty_name: {json.dumps(meta.name or 'dataset')}",
        f"license: {license_id}",
        "tags: [robotics, grasping, dex-net, gq-cnn, synthetic, depth-images]",
        f"version_id: {json.dumps(ds.version)}",
        f"generator: {json.dumps(generator)}",
        *(extra or []),
        "---",
        "",
    ]


def _code(code: dict[str, Any] | None) -> str:
    if not code:
        return "unknown"
    commit = code.get("git_commit")
    dirty = " (uncommitted changes)" if code.get("git_dirty") else ""
    return f"grasp-factory {code.get('package')}, git {commit[:12] if commit else 'n/a'}{dirty}"


def _config_lines(config: dict[str, Any]) -> list[str]:
    from factory.core.spec import parse_recorded_spec
    from factory.core.spec_files import SpecError

    try:
        spec = parse_recorded_spec(config, "dataset.json config")
    except SpecError as exc:
        return [f"The stored job config could not be read: {exc}"]
    o, g, c, q = spec.objects, spec.grasps, spec.camera, spec.quality

    def rng(t: tuple[float, float], unit: str = "", fmt: str = "g") -> str:
        return f"[{t[0]:{fmt}}, {t[1]:{fmt}}]{unit}"

    source = (
        o.source
        + (f" ({', '.join(o.families)})" if o.families else "")
        + (f" from `{o.path if not Path(o.path).is_absolute() else _shareable(o.path)}`" if o.path else "")
    )
    rows = [
        ("seed", str(spec.seed)),
        ("objects", f"{o.count} from {source}, {o.scaling_text()}"),
        ("stable poses", f"up to {spec.stable_poses.max_per_object} per object"),
        ("grasps", g.sampling_text()),
        ("quality", f"robust Ferrari-Canny, {q.num_quality_samples} samples, positive when ε > {q.label_threshold}"),
        ("images per stable pose", str(c.images_per_stable_pose)),
        ("camera distance", rng(c.radius_m, " m")),
        ("camera polar tilt", rng(c.polar_rad, " rad", ".3f")),
        ("camera azimuth", rng(c.azimuth_rad, " rad", ".3f")),
        ("focal length", rng(c.focal_px, " px")),
        ("object offset", rng(c.object_offset_m, " m")),
        ("render size", f"{c.width_px} × {c.height_px} px, grasp images {spec.patch.final_px} px"),
        ("gripper width", f"{spec.gripper.min_width_m:g} – {spec.gripper.max_width_m:g} m"),
    ]
    return ["| setting | value |", "|---|---|", *(f"| {k} | {v} |" for k, v in rows)]


def _listing(title: str, items: list[str], limit: int = 50) -> list[str]:
    if not items:
        return []
    lines = ["", f"### {title} ({len(items)})", ""]
    lines += [f"- {item}" for item in items[:limit]]
    if len(items) > limit:
        lines.append(f"- … and {len(items) - limit} more (see dataset.json)")
    return lines


def _repair_lines(repaired: dict[str, RepairRecord], counts: dict[str, Any]) -> list[str]:
    """The card's account of meshes whose shape a repair changed (remeshed watertight, or hulled)."""
    changed = [
        f"`{oid}` ({r.family or NO_FAMILY}): {'; '.join(r.repairs)}; Hausdorff distance to the original "
        f"{r.repair_hausdorff_m * 1000:.1f} mm"
        for oid, r in repaired.items()
        if r.repair_hausdorff_m is not None
    ]
    if not changed and not counts["cleaned"]:
        return []
    largest = counts["max_hausdorff_m"]
    lines = [
        "",
        f"Mesh repairs: {counts['remeshed']} object(s) remeshed watertight, {counts['hulled']} replaced by their "
        f"convex hull, {counts['cleaned']} only cleaned (duplicate vertices, winding, small holes)"
        + (f"; the largest shape change is {largest * 1000:.1f} mm (Hausdorff)." if largest is not None else "."),
    ]
    return lines + _listing("Meshes whose shape a repair changed", changed)


def peer_lines(comparison: dict[str, Any] | None) -> list[str]:
    """The card's line comparing the positive fraction with a peer's, when the merge was given a report."""
    if not comparison:
        return []
    return [
        f"- beside {comparison['peer']}: **{pct(comparison['positive_fraction'])}** here against "
        f"**{pct(comparison['peer_positive_fraction'])}** by the peer, over the {comparison['matched_objects']} of "
        f"{comparison['dataset_objects']} objects both labelled ({comparison['settings']})"
    ]


def dataset_card(ds: Dataset, stats: dict[str, Any], warning: str | None, manifests: list[ShardManifest]) -> str:
    """The dataset card (README.md) as Markdown."""
    meta = ds.record
    src = meta.source if isinstance(meta.source, MergeSource) else None  # an import has no job
    dpo = stats["datapoints_per_object"]
    lines = [
        *front_matter(ds),
        f"# {meta.name if meta.name is not None else 'dataset'} — version `{ds.version}`",
        "",
        "A Dex-Net 2.0-style grasp dataset made by the grasp dataset factory. This card is generated at merge "
        "time from `dataset.json`, `stats.json` and the shard manifests.",
        "",
        "## Identity and lineage",
        "",
        "| | |",
        "|---|---|",
        f"| version id | `{ds.version}` |",
        f"| source job | {src.job if src else None} |",
        f"| config hash | `{src.config_hash if src else None}` |",
        f"| job output | `{_shareable(src.output_uri) if src else None}` |",
        f"| parent version | {('`' + meta.parent_version + '`') if meta.parent_version else 'none'} |",
        f"| storage | {ds.format}, {ds.chunk:,} rows per block |",
        "",
        "## Counts",
        "",
        f"- datapoints: {stats['num_datapoints']:,}",
        f"- shards: {stats['num_shards']:,}",
        f"- objects: {stats['num_objects']:,}",
        f"- stable poses: {stats['num_stable_poses']:,}",
        f"- datapoints per object: min {dpo['min']}, median {dpo['median']}, max {dpo['max']}",
        "",
        "## Splits",
        "",
    ]
    if meta.splits:
        lines += ["| split | unit | train | val | train fraction |", "|---|---|---|---|---|"]
        for name, s in sorted(meta.splits.items()):
            lines.append(f"| {name} | {s.unit} | {s.train:,} | {s.val:,} | {s.train_pct} |")
    else:
        lines.append("none")
    lines += [
        "",
        "## Label statistics",
        "",
        f"- positive fraction: **{pct(stats['positive_fraction'])}** at δ = {stats['threshold']:g} "
        f"({stats['positives']:,} positives); Dex-Net 2.0 reports {DEXNET2_POSITIVE_FRACTION:.1%} at "
        f"δ = {DEXNET2_THRESHOLD:g}",
        *peer_lines(stats.get("peer")),
        f"- collision-free rate: {pct(stats['collision_free_rate'])}",
        f"- robust ε: max {num(stats['robust_epsilon']['max'])}, exactly zero for "
        f"{stats['robust_epsilon']['histogram']['zero']:,} datapoints",
    ]
    if warning:
        lines += ["", f"> **Warning:** {warning}"]
    lines += [
        "",
        "| family | objects | stable poses | datapoints | positives | positive fraction | collision-free "
        "| remeshed / hulled meshes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, f in stats["families"].items():
        lines.append(
            f"| {name} | {f['objects']} | {f['stable_poses']} | {f['datapoints']:,} | {f['positives']:,} | "
            f"{pct(f['positive_fraction'])} | {pct(f['collision_free_rate'])} | {f['remeshed']} / {f['hulled']} |"
        )
    lines += _repair_lines(meta.repaired, stats["repairs"])
    lines += [
        "",
        f"![robust ε histogram]({PLOTS_DIR}/{PLOT_FILES['robust_epsilon_hist']})",
        f"![positive fraction by family]({PLOTS_DIR}/{PLOT_FILES['positive_fraction_by_family']})",
        f"![datapoints per object]({PLOTS_DIR}/{PLOT_FILES['datapoints_per_object']})",
        "",
        *(
            [
                f"Grasp images ([gallery]({GALLERY_FILE})): up to {GALLERY_PER_CLASS} positive and "
                f"{GALLERY_PER_CLASS} negative `{IMAGE_FIELD}` images drawn with seed {GALLERY_SEED}, each normalised "
                "to its own depth range (the nearest point black).",
                "",
                f"![gallery]({GALLERY_FILE})",
            ]
            if IMAGE_FIELD in ds.fields
            else [f"No gallery: the dataset has no `{IMAGE_FIELD}` field."]
        ),
        "",
        "## Configuration",
        "",
        *_config_lines(meta.config or {}),
        "",
        "## Provenance",
        "",
    ]
    merged = meta.merged_with or {}
    first = manifests[0] if manifests else None
    codes = sorted({_code(m.code_version) for m in manifests})
    renderers = sorted({m.renderer.backend or "unknown" for m in manifests})
    lines += [
        f"- shards made with: {_code(first.code_version) if first else 'unknown (no manifests stored)'}"
        + (f" ({len(codes)} distinct code versions over the shards)" if len(codes) > 1 else ""),
        f"- renderer: {', '.join(renderers) if manifests else 'unknown'}",
        f"- merged with: {_code(merged.get('code_version'))}",
        "",
        "| package | shards (first manifest) | merge |",
        "|---|---|---|",
    ]
    shard_pk, merge_pk = (first.packages if first else {}), merged.get("packages") or {}
    for name in sorted(set(shard_pk) | set(merge_pk)):
        lines.append(f"| {name} | {shard_pk.get(name, '—')} | {merge_pk.get(name, '—')} |")
    missing, quarantined = list(meta.missing), list(meta.quarantined)
    if missing or quarantined:
        lines += ["", "## Incomplete parts"]
        lines += _listing("Missing (planned, not merged)", missing)
        lines += _listing("Quarantined objects", quarantined)
    lines += [
        "",
        "## Citation",
        "",
        "The method and its parameters are Dex-Net 2.0's:",
        "",
        "```bibtex",
        DEXNET2_BIBTEX,
        "```",
    ]
    return "\n".join(lines) + "\n"
