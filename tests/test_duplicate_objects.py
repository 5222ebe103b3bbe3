"""A mesh given twice (a copy or a link) is one object to the splits: never on both sides of a held-out split."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh

from factory.core.spec import parse_spec
from factory.datasets.dataset import open_dataset
from factory.datasets.merge import merge_job, same_mesh_groups
from factory.generation.scheduler import run_job


def test_same_mesh_groups_relabel_only_duplicates() -> None:
    class M:
        def __init__(self, label: int, h: str, oid: str) -> None:
            self.object_label, self.content_hash, self.object_id = label, h, oid

    obj = np.array([0, 0, 1, 1, 1, 2, 2])
    pose = np.array([0, 1, 2, 3, 3, 4, 5])
    # Objects 0 and 2 share a mesh; object 1 is another.
    manifests = [M(0, "a", "box"), M(1, "b", "ball"), M(2, "a", "box-copy")]
    g_obj, g_pose, dups = same_mesh_groups(manifests, obj, pose)  # type: ignore[arg-type]
    assert g_obj.tolist() == [0, 0, 1, 1, 1, 0, 0]
    assert g_pose.tolist() == [0, 1, 2, 3, 3, 0, 1]  # object 2's poses are object 0's, rank by rank
    assert dups == (("box", "box-copy"),)
    unique = [M(0, "a", "box"), M(1, "b", "ball"), M(2, "c", "cone")]
    same_obj, same_pose, none = same_mesh_groups(unique, obj, pose)  # type: ignore[arg-type]
    assert same_obj is obj and same_pose is pose and none == ()


def test_a_copied_and_a_linked_mesh_stay_on_one_side_of_the_object_wise_split(ray_session, tmp_path: Path) -> None:
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    trimesh.creation.box((0.05, 0.06, 0.08)).export(meshes / "box.obj")
    trimesh.creation.cylinder(radius=0.03, height=0.09).export(meshes / "can.obj")
    trimesh.creation.capsule(height=0.06, radius=0.025).export(meshes / "pill.obj")
    (meshes / "box-copy.obj").write_bytes((meshes / "box.obj").read_bytes())
    os.symlink(meshes / "can.obj", meshes / "can-link.obj")
    spec = parse_spec(
        {
            "name": "dups",
            "seed": 3,
            "objects": {"source": "directory", "path": str(meshes), "count": 10},
            "stable_poses": {"max_per_object": 1},
            "grasps": {"target_num_grasps": 20, "num_candidates": 200},
            "camera": {"images_per_stable_pose": 2},
        }
    )
    out = tmp_path / "job"
    assert run_job(spec, str(out), progress=False).ok
    for train_pct in (0.2, 0.4, 0.6, 0.8):
        result = merge_job(str(out), tmp_path / f"ds-{train_pct}", progress=False, train_pct=train_pct)
        assert set(result.duplicates) == {("box-copy.obj", "box.obj"), ("can-link.obj", "can.obj")}
        with open_dataset(result.dataset) as ds:
            ids = np.array([m.object_id for _, m in ds.manifests() if m is not None])
            rows = {m.object_id: (s.start, s.start + s.count) for s, m in ds.manifests() if m is not None}
            train, val = (set(a.tolist()) for a in ds.split("object_wise"))
        for pair in result.duplicates:
            sides = set()
            for oid in pair:
                start, stop = rows[oid]
                sides |= {"train" if start in train else "val" if start in val else "?"}
            assert len(sides) == 1, (pair, sides)
        assert len(ids) >= 5
