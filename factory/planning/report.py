"""The benchmark's outputs: ``benchmark.json`` (the summary, settings and model), ``trials.jsonl`` (one line per trial),
``table.md`` (the policies side by side) and ``gallery.png`` (the first trials with every policy's grasp), all
written atomically into one folder."""

from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from factory.core.formats import write_file
from factory.core.locking import OutputLocked, folder_lock
from factory.core.presets import resolve_job
from factory.core.run_records import POLICY_NAMES, BenchmarkRecord
from factory.core.spec import load_spec
from factory.core.storage import write_file_atomic
from factory.planning.benchmark import (
    BenchmarkResult,
    BenchmarkSettings,
    job_output_objects,
    run_benchmark,
    scene_noise_model,
)
from factory.planning.figures import DrawnGrasp, GalleryTile, gallery_figure
from factory.planning.model import load_planner
from factory.training import run_files as rf
from factory.training.report import rewrite_card
from workers.learning.precision import use_bf16

SUMMARY_FILE = "benchmark.json"
TRIALS_FILE = "trials.jsonl"
TABLE_FILE = "table.md"
GALLERY_FILE = "gallery.png"
COLORS = {"gqcnn_greedy": "tab:red", "gqcnn_cem": "tab:orange", "random": "tab:blue", "oracle": "tab:green"}
SHORT = {"gqcnn_greedy": "greedy", "gqcnn_cem": "cem", "random": "random", "oracle": "oracle"}


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.1f} %"


def _seconds(x: float | None) -> str:
    return "–" if x is None else f"{x:.3f} s"


def _ranking(c: dict[str, Any]) -> str:
    if not c["count"]:
        return "No candidates were found."
    auc = "–" if c["auc"] is None else f"{c['auc']:.3f}"
    line = (
        f"GQ-CNN on all {c['count']:,} candidates against their labels: ROC AUC {auc}, "
        f"precision {_pct(c['precision'])}, recall {_pct(c['recall'])} at q ≥ 0.5."
    )
    if c.get("collision_free") is not None:
        free_auc = "–" if c["collision_free_auc"] is None else f"{c['collision_free_auc']:.3f}"
        line += f" On the {c['collision_free']:,} collision-free ones alone: ROC AUC {free_auc}."
    return line


def _failures(p: dict[str, Any]) -> str:
    f = p.get("failures")
    if f is None:
        return "–"
    return f"{f['collision']} / {f['low_quality']} / {f['no_grasp']}"


def _noise_lines(noise: dict[str, Any] | None) -> list[str]:
    if noise is None:
        return []
    scenes = "clean renders" if noise["model"] is None else f"renders with the {noise['source']}'s noise model"
    if noise["as_trained"] is None:
        verdict = "the run does not record its training images' noise"
    elif noise["as_trained"]:
        verdict = "as the run's training images"
    else:
        images = noise["training_images"]
        had = "clean" if images["model"] is None else f"noisy ({images['added']})"
        verdict = f"NOT as the run's training images, which were {had}"
    return [f"Scenes: {scenes}, {verdict}.", ""]


def format_table(summary: dict[str, Any]) -> str:
    """A Markdown table of the policies: success rate with its 95 % interval, precision, planning time."""
    lines = [
        *_noise_lines(summary.get("noise")),
        f"{summary['trials']} trials on {summary['objects']} objects; "
        f"{_pct(summary['pool_success_rate'])} of all candidates are successes.",
        _ranking(summary["candidates"]),
        "",
        "| policy | success | 95 % interval | precision (q ≥ 0.5) | failures: collision / low ε / no grasp "
        "| planning time median | p90 |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in POLICY_NAMES:
        p = summary["policies"][name]
        t = p["planning_time_s"]
        lines.append(
            f"| {name} | {_pct(p['success_rate'])} ({p['successes']}/{p['trials']}) "
            f"| {_pct(p['ci95'][0])} – {_pct(p['ci95'][1])} "
            f"| {_pct(p['precision'])} ({p['predicted_positive']}) | {_failures(p)} "
            f"| {_seconds(t['median'])} | {_seconds(t['p90'])} |"
        )
    ratios = summary.get("of_oracle", {})
    if ratios:
        shown = ", ".join(f"{SHORT[name]} {'–' if r is None else f'{r:.2f}'}" for name, r in ratios.items())
        lines += ["", f"Of the oracle's success rate (what the network makes of the pool): {shown}."]
    if len(summary["per_family"]) > 1:
        lines += ["", "| family | " + " | ".join(POLICY_NAMES) + " |", "|---" * (len(POLICY_NAMES) + 1) + "|"]
        for family, rates in summary["per_family"].items():
            lines.append(f"| {family} | " + " | ".join(_pct(rates[name]) for name in POLICY_NAMES) + " |")
    for key, label in (("gap_greedy_vs_random", "greedy − random"), ("gap_cem_vs_random", "CEM − random")):
        g = summary[key]
        lines.append(
            f"\n{label}: {100 * g['difference']:+.1f} points "
            f"(95 % interval {100 * g['ci95'][0]:+.1f} to {100 * g['ci95'][1]:+.1f})"
        )
    return "\n".join(lines)


def write_report(out: Path, result: BenchmarkResult, header: dict[str, Any], width_m: float) -> None:
    """Write the four files of the module docstring into ``out`` (created if needed), ``benchmark.json`` last (a
    :class:`factory.core.run_records.BenchmarkRecord`, checked before anything is written)."""
    record = BenchmarkRecord.model_validate({**header, **result.summary, "skipped": result.skipped})
    out.mkdir(parents=True, exist_ok=True)
    lines = "".join(json.dumps(t, sort_keys=True, allow_nan=False) + "\n" for t in result.trials)
    write_file_atomic(out / TRIALS_FILE, lines.encode("utf-8"))
    write_file_atomic(out / TABLE_FILE, (format_table(result.summary) + "\n").encode("utf-8"))
    tiles = [
        GalleryTile(
            t.depth,
            tuple(
                DrawnGrasp(np.asarray(c), a, d, COLORS[name], SHORT[name]) for name, (c, a, d, ok) in t.grasps.items()
            ),
            t.fx,
            t.title + "\n" + "  ".join(f"{SHORT[name]} {'✓' if ok else '✗'}" for name, (*_, ok) in t.grasps.items()),
        )
        for t in result.tiles
    ]
    if tiles:
        gallery_figure(out / GALLERY_FILE, tiles, width_m)
    write_file(out / SUMMARY_FILE, record)


def _same_noise(a: dict[str, Any] | None, b: dict[str, Any] | None) -> bool:
    """Whether two noise models (JSON) corrupt images alike: equal but for where they were added."""
    if a is None or b is None:
        return a is b
    return {k: v for k, v in a.items() if k != "at_generation"} == {k: v for k, v in b.items() if k != "at_generation"}


def benchmark_command(
    run: Path,
    job: str,
    settings: BenchmarkSettings,
    out: Path | None = None,
    device: str = "cpu",
    checkpoint: str = "best",
    progress: bool = False,
    from_job: str | None = None,
    sets: tuple[str, ...] = (),
    noise: str = "run",
) -> tuple[dict[str, Any], Path]:
    """`factory benchmark`: load RUN's planner and the held-out job, run the benchmark and write its report into
    ``out`` (default ``RUN/benchmarks/<job name>``); ``job`` a spec file or a built-in name. With ``from_job`` (a job
    output) the objects are the first ``objects.count`` of its records and the spec gives the settings. Returns the
    summary (the JSON of ``--json``) and the folder. ``sets``: ``--set`` fields of the held-out job's spec.
    ``noise``: where the scenes' noise model comes from (:func:`scene_noise_model`; ``settings.noise`` is
    replaced by it); the report records it beside the training images' and whether the two are the same."""
    spec_path = resolve_job(job)
    spec = load_spec(spec_path, sets)
    planner = load_planner(run, checkpoint, device)
    settings = replace(settings, noise=scene_noise_model(noise, planner, spec))
    scenes = None if settings.noise is None else settings.noise.model_dump(mode="json")
    trained = None if planner.images_noise is None else planner.images_noise["model"]
    objects = None if from_job is None else job_output_objects(from_job, spec.objects.count)
    name = spec.name if from_job is None else f"{spec.name}-{Path(from_job).name}"
    out = out or Path(run) / rf.BENCHMARKS / name
    result = run_benchmark(planner, spec, settings, progress=progress, objects=objects)
    result.summary["noise"] = {
        "source": noise,
        "model": scenes,
        "training_images": planner.images_noise,
        # A network judged on images unlike those it learned from answers another question: said beside the table.
        "as_trained": None if planner.images_noise is None else _same_noise(scenes, trained),
    }
    header = {
        "job": {"name": spec.name, "seed": spec.seed, "config_hash": spec.config_hash(), "spec": str(spec_path)},
        "objects_from": from_job or str(spec_path),
        "model": planner.info,
        "settings": {
            "trials_per_pose": settings.trials,
            "num_candidates": settings.num_candidates,
            "max_poses": settings.max_poses,
            "bf16": use_bf16(settings.bf16, planner.device),
            "cem": asdict(settings.cem),
            "patch": planner.patch.model_dump(mode="json"),
        },
    }
    write_report(out, result, header, spec.gripper.max_width_m)
    if out.resolve().parent == (Path(run) / rf.BENCHMARKS).resolve():
        # The card lists the benchmarks in their default folders; while a training driver holds the run, its own
        # last card will.
        try:
            with folder_lock(run, "factory benchmark"):
                rewrite_card(Path(run))
        except OutputLocked:
            pass
    return result.summary, out
