"""Depth renderers: exact depths of known geometry, pixel conventions, backend agreement, memory."""

from __future__ import annotations

import resource

import numpy as np
import pytest
import trimesh
from scipy.ndimage import binary_erosion

from factory.core.spec import CameraSpec
from workers.images.camera import Camera, look_at_poses, project, sample_cameras
from workers.images.rendering import EmbreeRenderer, choose_backend, crop_camera, make_renderer, table_depth

W = H = 600
K = np.array([[525.0, 0, 299.5], [0, 525.0, 299.5], [0, 0, 1]])


def _down(height: float, azimuth: float = 0.0) -> Camera:
    T = look_at_poses(np.array([height]), np.array([azimuth]), np.array([0.0]), np.array([0.0]), np.zeros((1, 2)))
    return Camera(T[0], K, W, H)


@pytest.fixture(scope="module", params=["osmesa", "embree"])
def renderer(request):
    r = make_renderer(request.param, W, H, 0.05, 100.0)
    assert r.backend == request.param
    yield r
    r.close()


def _resting_box(size=(0.04, 0.06, 0.03)) -> tuple[trimesh.Trimesh, np.ndarray]:
    box = trimesh.creation.box(size)
    T = np.eye(4)
    T[2, 3] = size[2] / 2  # resting on the table
    return box, T


def test_table_plane_depth_is_exact() -> None:
    depth = table_depth(_down(0.7), 100.0)
    np.testing.assert_allclose(depth, 0.7, rtol=1e-6)
    # tilted camera: every pixel's back-projected point lies on z = 0
    cam = sample_cameras(CameraSpec(), 1, np.random.default_rng(0))[0]
    d = table_depth(cam, 100.0)
    rows, cols = np.mgrid[0:H:37, 0:W:37]
    rays = np.stack([cols.ravel(), rows.ravel(), np.ones(rows.size)], 1) @ np.linalg.inv(cam.K).T
    pts = rays * d[rows, cols].ravel()[:, None]
    world = pts @ cam.T_table_camera[:3, :3].T + cam.T_table_camera[:3, 3]
    np.testing.assert_allclose(world[:, 2], 0.0, atol=2e-7)


def test_box_top_renders_at_its_known_distance(renderer) -> None:
    box, T = _resting_box()
    renderer.set_object(box, T)
    images = renderer.render(_down(0.55))
    top = images.depth[images.mask]
    np.testing.assert_allclose(top, 0.55 - 0.03, atol=1e-5)
    # footprint: the box's top face projects to 0.06 / 0.52 × 525 px along the image x axis (table y)
    cols = np.flatnonzero(images.mask.any(axis=0))
    rows = np.flatnonzero(images.mask.any(axis=1))
    assert len(cols) == pytest.approx(0.06 / 0.52 * 525, abs=1.5)
    assert len(rows) == pytest.approx(0.04 / 0.52 * 525, abs=1.5)
    assert images.depth[0, 0] == pytest.approx(0.55, rel=1e-6)  # the table around it
    assert not images.mask[0, 0]


def test_pixel_convention_matches_projection(renderer) -> None:
    """A 4 mm cube centred on a known point lights up the pixels around that point's projection."""
    cube = trimesh.creation.box((0.004, 0.004, 0.004))
    T = np.eye(4)
    T[:3, 3] = [0.021, -0.013, 0.002]
    renderer.set_object(cube, T)
    cam = _down(0.5, azimuth=0.4)
    images = renderer.render(cam)
    rows, cols = np.nonzero(images.mask)
    centre = (np.linalg.inv(cam.T_table_camera) @ [0.021, -0.013, 0.004, 1.0])[:3]
    u, v = project(cam.K, centre[None])[0]
    assert cols.mean() == pytest.approx(u, abs=0.3)
    assert rows.mean() == pytest.approx(v, abs=0.3)


def test_osmesa_and_embree_agree_away_from_silhouettes() -> None:
    torus = trimesh.creation.torus(0.03, 0.012)
    T = np.eye(4)
    T[2, 3] = 0.012
    cams = sample_cameras(CameraSpec(), 5, np.random.default_rng(1))
    gl = make_renderer("osmesa", W, H, 0.05, 100.0)
    ray = EmbreeRenderer(W, H, 0.05, 100.0)
    for r in (gl, ray):
        r.set_object(torus, T)
    for i in range(len(cams)):
        a, b = gl.render(cams[i]), ray.render(cams[i])
        inner = binary_erosion(a.mask & b.mask, iterations=2)
        assert inner.sum() > 1000
        assert np.abs(a.depth - b.depth)[inner].max() < 1e-3
        assert (a.mask != b.mask).mean() < 0.002  # silhouettes only
    gl.close()


def test_renderer_memory_does_not_grow() -> None:
    r = make_renderer("osmesa", W, H, 0.05, 100.0)
    box, T = _resting_box()
    r.set_object(box, T)
    cams = sample_cameras(CameraSpec(), 50, np.random.default_rng(2))
    for i in range(50):
        r.render(cams[i])
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    for _ in range(6):
        for i in range(50):
            r.render(cams[i])
        r.set_object(box, T)  # replacing the object must not leak either
    growth_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert growth_mb < 20
    r.close()


def test_backend_choice(monkeypatch) -> None:
    assert choose_backend("embree") == "embree"
    monkeypatch.setenv("PYOPENGL_PLATFORM", "osmesa")
    assert choose_backend("auto") == "osmesa"
    with pytest.raises(ValueError, match="unknown render backend"):
        choose_backend("vulkan")
    monkeypatch.delenv("PYOPENGL_PLATFORM")
    monkeypatch.setattr("workers.images.rendering._gpu_present", lambda: True)
    assert choose_backend("auto") == "egl"
    monkeypatch.setattr("workers.images.rendering._gpu_present", lambda: False)
    assert choose_backend("auto") == "osmesa"


EGL_SCRIPT = """
import sys, numpy as np, trimesh
from workers.images.camera import sample_cameras
from factory.core.spec import CameraSpec
from workers.images.rendering import make_renderer
r = make_renderer("egl", 600, 600, 0.05, 100.0)
T = np.eye(4); T[2, 3] = 0.012
r.set_object(trimesh.creation.torus(0.03, 0.012), T)
cams = sample_cameras(CameraSpec(), 3, np.random.default_rng(1))
np.save(sys.argv[1], np.stack([r.render(cams[i]).depth for i in range(3)]), allow_pickle=False)
print(r.vendor)
"""


def test_egl_agrees_with_embree(tmp_path) -> None:
    """EGL runs in its own process: the OpenGL platform is fixed when OpenGL is first imported."""
    import os
    import subprocess
    import sys

    out = tmp_path / "egl.npy"
    env = {**os.environ, "PYOPENGL_PLATFORM": "egl"}
    done = subprocess.run([sys.executable, "-c", EGL_SCRIPT, str(out)], env=env, capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"no EGL here: {done.stderr.strip().splitlines()[-1] if done.stderr else done.returncode}")
    egl = np.load(out, allow_pickle=False)
    ray = EmbreeRenderer(W, H, 0.05, 100.0)
    T = np.eye(4)
    T[2, 3] = 0.012
    ray.set_object(trimesh.creation.torus(0.03, 0.012), T)
    cams = sample_cameras(CameraSpec(), 3, np.random.default_rng(1))
    for i in range(3):
        b = ray.render(cams[i])
        inner = binary_erosion(b.mask & (egl[i] < b.table_depth - 1e-4), iterations=2)
        assert inner.sum() > 1000
        assert np.abs(egl[i] - b.depth)[inner].max() < 1e-3


def test_a_window_renders_what_the_whole_frame_has_there(renderer) -> None:
    box, T = _resting_box()
    renderer.set_object(box, T)
    cam = sample_cameras(CameraSpec(), 1, np.random.default_rng(4))[0]
    whole = renderer.render(cam)
    rows, cols = np.flatnonzero(whole.mask.any(axis=1)), np.flatnonzero(whole.mask.any(axis=0))
    middle = (slice(int(rows.mean()) - 20, int(rows.mean()) + 20), slice(int(cols.mean()) - 90, int(cols.mean())))
    for window in (middle, (slice(0, 600), slice(0, 30)), (slice(rows[0] - 5, 600), slice(0, 600))):
        part = renderer.render(cam, window)
        for field in ("depth", "object_depth", "table_depth", "mask"):
            assert getattr(part, field).tobytes() == getattr(whole, field)[window].tobytes(), (field, window)
    assert renderer.render(cam, middle).mask.any()  # the window cuts through the object
    with pytest.raises(ValueError, match="not a pixel block"):
        renderer.render(cam, (slice(590, 610), slice(0, 10)))


def test_osmesa_size_changes_render_as_in_a_new_context() -> None:
    """One OSMesa renderer resized from block to block renders each block as a renderer made at that size."""
    box, T = _resting_box()
    reused = make_renderer("osmesa", W, H, 0.05, 100.0)
    reused.set_object(box, T)
    cam = sample_cameras(CameraSpec(), 1, np.random.default_rng(6))[0]
    blocks = [(slice(172, 428), slice(172, 428)), (slice(44, 556), slice(172, 428)), (slice(0, 600), slice(0, 600))]
    for rows, cols in blocks * 2:
        block = crop_camera(cam, rows, cols)
        fresh = make_renderer("osmesa", block.width_px, block.height_px, 0.05, 100.0)
        fresh.set_object(box, T)
        want = fresh.object_depth(block)
        fresh.close()
        assert (want > 0).any()
        assert reused.object_depth(block).tobytes() == want.tobytes(), (rows, cols)
    reused.close()
