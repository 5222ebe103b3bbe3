"""Summarise a local peer run (README §6) into the committed results: a peer report and the decomposition.

The run leaves, per object, ``<id>.json`` (counts and ε) and ``<id>.npz`` (the prepared mesh, its stable poses,
both sides' grasps and the per-pose masks). This reads only those files, never Dex-Net's code. Besides the
run's own figures it scores Dex-Net's grasps with our robust metric under each contact model and object
perturbation, so the metric's share of the gap splits into the contact model, the object perturbation and the
rest, and puts them through today's collision check, so the collision's share splits into the gripper's
geometry and the rest. Usage:

    python bench/peer/summarize.py RUN_DIR [--report bench/peer/peer-report.json] [--table bench/peer/results.md]
        [--steps LABEL_MODELS_JSONL]

``--steps`` takes ``bench/bench_label_models.py``'s output on the same objects and adds, per object, each of its
steps beside Dex-Net's figure, and the spread between two seeds of the last step (the noise floor of a
per-object comparison).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import trimesh

from factory.core.seeding import rng_for
from factory.core.spec import parse_spec
from factory.datasets.peer import PEER_REPORT_FORMAT
from workers.grasps.closing import jaw_closer
from workers.grasps.collision import GraspCollisionChecker
from workers.grasps.quality import robust_ferrari_canny
from workers.objects.mesh_prep import content_hash

SEED = 20170712  # jobs/dexnet2.yaml, the run's seed
PEER = "Dex-Net dff3940 (grasping, learning), meshpy 4e0fc8c, autolab_core 04a75b5; SDF from libigl on SDFGen's grid"
SETTINGS = "dexnet2 preset and DN-rel cfg/api_defaults.yaml; our prepared meshes and stable poses; δ = 0.002"
DEXNET_MESHES = {"bar_clamp.obj", "box.obj", "clown.obj", "spray.obj"}  # the rest of the real ones are pybullet's
STEPS = (
    ("ours", "our sampler, metric (mesh contacts) and collision"),
    ("dn_grasps_our_metric_our_collision", "Dex-Net's grasps"),
    ("dn_grasps_sdf_metric_our_collision", "+ Dex-Net's contact model (our SDF model)"),
    ("dn_grasps_sdf_dn_object_our_collision", "+ Dex-Net's object perturbation (our model of it, today's)"),
    ("dn_grasps_dn_metric_our_collision", "+ the rest of Dex-Net's metric"),
    ("dn_grasps_dn_metric_our_pieces", "+ our collision with the gripper measured from gripper.obj (today's)"),
    ("peer", "+ Dex-Net's collision (fcl, gripper.obj)"),
)


def counts(eps: np.ndarray, aligned: np.ndarray, free: np.ndarray, delta: float) -> tuple[int, int, int]:
    """(aligned pairs, collision-free, positive) over every pose; masks (poses, grasps), eps (grasps,)."""
    aligned = aligned.astype(bool)
    free = free.astype(bool) & aligned
    return int(aligned.sum()), int(free.sum()), int((free & (eps[None, :] > delta)).sum())


def object_rows(run: Path) -> list[dict]:
    spec = parse_spec({"name": "peer", "seed": SEED})
    q, g = spec.quality, spec.gripper
    rigid = q.model_copy(update={"object_perturbation": "rigid", "obj_prealloc_samples": 0})  # the metric before
    rows = []
    for path in sorted(run.glob("*.json")):
        rec = json.loads(path.read_text())
        z = np.load(path.with_suffix(".npz"), allow_pickle=False)
        mesh = trimesh.Trimesh(z["vertices"], z["faces"], process=False)
        eps = {}
        for name, metric in (("rigid", rigid), ("today", q)):
            eps[name] = np.zeros(0)
            if len(z["centers"]):
                rng = rng_for(SEED, "peer-x", rec["object_id"])  # the run's draws for our metric on its grasps
                close = jaw_closer(mesh, "sdf")
                eps[name] = robust_ferrari_canny(
                    mesh, z["centers"], z["axes"], g.max_width_m, metric, g.finger_radius_m, rng, close
                )
        checker = GraspCollisionChecker(mesh, g, spec.collision)
        today = [checker.check(T, z["centers"], z["axes"]) for T in z["transforms"]]
        today_aligned = np.array([c.aligned for c in today]).reshape(z["x_aligned"].shape)
        today_free = np.array([c.collision_free for c in today]).reshape(z["x_free"].shape)
        delta = q.label_threshold
        steps = {
            "ours": counts(z["eps_ours"], z["our_aligned"], z["our_free"], delta),
            "dn_grasps_our_metric_our_collision": counts(z["eps_ours_on_peer"], z["x_aligned"], z["x_free"], delta),
            "dn_grasps_sdf_metric_our_collision": counts(eps["rigid"], z["x_aligned"], z["x_free"], delta),
            "dn_grasps_sdf_dn_object_our_collision": counts(eps["today"], z["x_aligned"], z["x_free"], delta),
            "dn_grasps_dn_metric_our_collision": counts(z["eps_peer"], z["x_aligned"], z["x_free"], delta),
            "dn_grasps_dn_metric_our_pieces": counts(z["eps_peer"], today_aligned, today_free, delta),
            "peer": counts(z["eps_peer"], z["peer_aligned"], z["peer_free"], delta),
        }
        rows.append(
            {
                "object_id": rec["object_id"],
                "family": family(rec),
                "content_hash": content_hash(z["vertices"], z["faces"]),
                "extents_m": rec["extents_m"],
                "grasps": {"ours": len(z["eps_ours"]), "peer": len(z["eps_peer"])},
                "steps": steps,
                "eps_peer": z["eps_peer"].tolist(),
                "eps_ours": z["eps_ours"].tolist(),
                "peer_off_centre_mm_median": float(np.median(rec["off_centre_mm"])) if rec["off_centre_mm"] else None,
                "peer_seconds": rec["time_s"],
            }
        )
    return rows


def family(rec: dict) -> str:
    """The procedural family, or where a real mesh came from (the run labelled every file mesh real-dexnet)."""
    if not rec["family"].startswith("real"):
        return rec["family"]
    return "real-dexnet" if rec["object_id"] in DEXNET_MESHES else "real-pybullet"


def fraction(c: tuple[int, int, int]) -> float | None:
    return c[2] / c[0] if c[0] else None


def table(rows: list[dict]) -> str:
    def pct(x: float | None) -> str:
        return "–" if x is None else f"{100 * x:.1f}"

    out = [
        "| object | family | grasps ours / DN | positive ours | positive DN | collision-free ours "
        "| collision-free DN |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        o, p = r["steps"]["ours"], r["steps"]["peer"]
        cf = (o[1] / o[0] if o[0] else None, p[1] / p[0] if p[0] else None)
        out.append(
            f"| {r['object_id']} | {r['family']} | {r['grasps']['ours']} / {r['grasps']['peer']} | "
            f"{pct(fraction(o))} | {pct(fraction(p))} | {pct(cf[0])} | {pct(cf[1])} |"
        )
    totals = {name: np.sum([r["steps"][name] for r in rows], axis=0) for name, _ in STEPS}
    out += ["", "| step (pair-weighted over all objects) | positive % | change (points) |", "|---|---|---|"]
    previous = None
    for name, label in STEPS:
        f = fraction(tuple(int(v) for v in totals[name]))
        change = "" if previous is None or f is None else f"{100 * (f - previous):+.1f}"
        out.append(f"| {label} | {pct(f)} | {change} |")
        previous = f
    return "\n".join(out)


def steps_table(rows: list[dict], steps_file: Path) -> str:
    """Per object: the factory's steps towards Dex-Net's behaviour beside Dex-Net's own positive fraction."""
    lines = [json.loads(line) for line in steps_file.read_text().splitlines() if line.strip()]
    by_hash = {r["content_hash"]: r for r in lines if r.get("metric") == "object"}
    names = ("factory", "friction_0.75", "dexnet_sampler", "sdf_contacts", "gripper_pieces", "object_perturbation")
    names += ("repeat",)
    last = len(names) - 2
    out = [
        "| object | family | DN | " + " | ".join(names) + " | last − DN |",
        "|---|---|---|" + "---|" * len(names) + "---|",
    ]
    gaps, noise, matched = [], [], []
    for r in rows:
        b = by_hash.get(r["content_hash"])
        dn = fraction(tuple(r["steps"]["peer"]))
        if b is None or dn is None:
            continue
        matched.append(r)
        values = [b.get(f"{n}_positive") for n in names]
        gap = values[last] - dn
        gaps.append(gap)
        noise.append(values[last + 1] - values[last])
        cells = " | ".join(f"{100 * v:.1f}" for v in values)
        out.append(f"| {r['object_id']} | {r['family']} | {100 * dn:.1f} | {cells} | {100 * gap:+.1f} |")
    if gaps:
        g, n = 100 * np.abs(gaps), 100 * np.abs(noise)
        means = [np.mean([by_hash[r["content_hash"]][f"{n_}_positive"] for r in matched]) for n_ in names]
        dn_mean = np.mean([fraction(tuple(r["steps"]["peer"])) for r in matched])
        out += [
            "",
            "| mean over these objects | DN | " + " | ".join(names) + " |",
            "|---|---|" + "---|" * len(names),
            f"| positive % | {100 * dn_mean:.1f} | " + " | ".join(f"{100 * m:.1f}" for m in means) + " |",
            "",
            f"{len(gaps)} objects: |last step − Dex-Net| median {np.median(g):.1f}, within 3 points for "
            f"{int((g <= 3).sum())}; |two seeds of the last step| median {np.median(n):.1f}, within 3 points for "
            f"{int((n <= 3).sum())}.",
        ]
    return "\n".join(out)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("run", type=Path)
    parser.add_argument("--report", type=Path, default=Path(__file__).with_name("peer-report.json"))
    parser.add_argument("--table", type=Path, default=Path(__file__).with_name("results.md"))
    parser.add_argument("--steps", type=Path, default=None, help="bench_label_models.py output on the same objects")
    args = parser.parse_args()
    rows = object_rows(args.run)
    report = {
        "format": PEER_REPORT_FORMAT,
        "peer": PEER,
        "settings": SETTINGS,
        "threshold": 0.002,
        "objects": {
            r["content_hash"]: {
                "object_id": r["object_id"],
                "family": r["family"],
                "pairs": r["steps"]["peer"][0],
                "collision_free": r["steps"]["peer"][1],
                "positives": r["steps"]["peer"][2],
                "ours_pairs": r["steps"]["ours"][0],
                "ours_positives": r["steps"]["ours"][2],
            }
            for r in rows
        },
    }
    args.report.write_text(json.dumps(report, indent=1, sort_keys=True) + "\n")
    args.report.with_name("results.json").write_text(json.dumps(rows, sort_keys=True) + "\n")
    text = table(rows) + ("\n\n" + steps_table(rows, args.steps) if args.steps else "")
    args.table.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
