"""Dex-Net's robust-metric draws replayed through ours, sample by sample (README §6.3). Run under the peer
environment (``. /work/peer/env.sh``: Dex-Net, meshpy and autolab_core on the path, README §6.1).

For the first ``COUNT`` grasps of an object's peer run with ε > 0, it draws ``SAMPLES`` perturbations as
Dex-Net's random variables do (the gripper pose and opening, the parameters, and the object pose exactly as
``GraspableObjectPoseGaussianRV.sample``), scores each with Dex-Net's ``PointGraspMetrics3D.grasp_quality``, and
scores the same draw with our metric under two readings of the object draw: Dex-Net's
(``workers.grasps.quality.dexnet_object_draw``: the surface moved by the inverse pose) and a rigid one (surface
and centre of mass moved together by the pose). It prints, per reading, how many samples give the same ε.
Usage: ``python bench/peer/replay_metric.py RUN_DIR OBJECT_ID [COUNT] [SAMPLES]``.
"""

from __future__ import annotations

import logging
import os
import sys
import warnings

import numpy as np
import scipy.linalg
import trimesh
from scipy.spatial.transform import Rotation

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(os.path.dirname(HERE)))

from factory.core.spec import parse_spec  # noqa: E402 - after the path: run from a source tree
from workers.grasps import quality as Q  # noqa: E402
from workers.grasps.closing import jaw_closer  # noqa: E402


def main() -> None:
    warnings.filterwarnings("ignore")
    logging.disable(logging.WARNING)
    run, name = sys.argv[1], sys.argv[2]
    count = int(sys.argv[3]) if len(sys.argv) > 3 else 5
    samples = int(sys.argv[4]) if len(sys.argv) > 4 else 10
    del sys.argv[1:]  # peer_run reads its own arguments at import
    sys.path.insert(0, os.path.dirname(os.path.abspath(run)))
    from autolab_core import Point, RigidTransform, SimilarityTransform
    from autolab_core.utils import skew
    from dexnet.grasping import GraspableObject3D, ParallelJawPtGrasp3D
    from dexnet.grasping.grasp_quality_config import GraspQualityConfigFactory
    from dexnet.grasping.quality import PointGraspMetrics3D
    from dexnet.grasping.random_variables import (
        GraspableObjectPoseGaussianRV,
        ParallelJawGraspPoseGaussianRV,
        ParamsGaussianRV,
    )
    from meshpy import Mesh3D
    from peer_run import CFG, dexnet_sdf

    q = parse_spec({"name": "peer", "seed": 20170712}).quality.model_copy(update={"num_quality_samples": 1})
    config = GraspQualityConfigFactory.create_config(CFG["metrics"]["robust_ferrari_canny"])
    config.force_limits, config.finger_radius = 20.0, 0.01
    z = np.load(os.path.join(run, f"{name}.npz"), allow_pickle=False)
    mesh = trimesh.Trimesh(z["vertices"], z["faces"], process=False)
    faces = np.asarray(mesh.faces)
    obj = GraspableObject3D(dexnet_sdf(mesh), Mesh3D(np.asarray(mesh.vertices), faces, center_of_mass=np.zeros(3)))
    close = jaw_closer(mesh, "sdf")
    np.random.seed(0)
    obj_rv = GraspableObjectPoseGaussianRV(
        obj, RigidTransform(from_frame="obj", to_frame="world"), config.obj_uncertainty
    )
    params_rv = ParamsGaussianRV(config, config.params_uncertainty)
    same = {"dexnet": 0, "rigid": 0}
    total = 0
    for index in np.flatnonzero(z["eps_peer"] > 0)[:count]:
        center, axis = z["centers"][index], z["axes"][index]
        grasp = ParallelJawPtGrasp3D(ParallelJawPtGrasp3D.configuration_from_params(center, axis, 0.05))
        grasp_rv = ParallelJawGraspPoseGaussianRV(grasp, config.grasp_uncertainty)
        for k in range(samples):
            g, p = grasp_rv.rvs(size=1, iteration=k), params_rv.rvs(size=1, iteration=k)
            # GraspableObjectPoseGaussianRV.sample, with the draw kept
            R = scipy.linalg.expm(skew(obj_rv.r_xi_rv_.rvs(size=1)))
            t, com = np.asarray(obj_rv.t_rv_.rvs(size=1), float), np.asarray(obj_rv.com_rv_.rvs(size=1), float)
            tf = SimilarityTransform(rotation=R.T, translation=t, scale=1.0)
            sample = obj.transform(tf)
            sample.mesh.center_of_mass = (tf * Point(com, frame=tf.from_frame)).data
            theirs = float(PointGraspMetrics3D.grasp_quality(g, sample, p))
            surface_t, com_seen = Q.dexnet_object_draw(R[None, None], t[None, None], com[None, None])
            readings = {"dexnet": (R, surface_t[0, 0], com_seen[0, 0]), "rigid": (R.T, t, com)}
            turn = Rotation.align_vectors([g.axis], [axis])[0].as_matrix()
            friction, scaling = float(np.ravel(p.friction_coef)[0]), float(np.ravel(p.torque_scaling)[0])
            for reading, (rot, trans, c) in readings.items():
                drawn = Q.Perturbations(
                    rot[None, None], trans[None, None], c[None, None], (g.center - center)[None, None],
                    turn[None, None], np.array([[friction]]), np.array([[scaling]]), np.array([[g.open_width]]),
                )  # fmt: skip
                Q.sample_perturbations = lambda n, spec, width, rng, drawn=drawn: drawn
                ours = float(Q.robust_ferrari_canny(mesh, center[None], axis[None], 0.05, q, 0.01, None, close)[0])
                same[reading] += bool(np.isclose(theirs, ours, rtol=1e-3, atol=1e-7))
            total += 1
    for reading, n in same.items():
        print(f"{name}: {reading} reading gives Dex-Net's ε on {n} of {total} samples")


if __name__ == "__main__":
    main()
