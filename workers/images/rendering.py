"""Depth rendering of an object resting on the table: pyrender (OSMesa or EGL) or Embree ray casting.

Every backend renders only the object; the table is the plane z = 0 of the table frame and its depth is
computed exactly from the camera, so the scene depth (Dex-Net's DEPTH_SCENE, the object merged with the
table, the nearer pixel winning) costs one render. Depth is the camera-frame z in metres, float32, with 0
where nothing is hit. Pixel (row i, column j) has its centre at (u, v) = (j, i), the OpenCV convention of
:mod:`workers.images.camera`.

A renderer holds its OpenGL context or ray-casting scene for its lifetime: make one per task and reuse it
across objects and images (a new context per image costs milliseconds and leaks in some drivers).
"""

from __future__ import annotations

import glob
import os
import sys
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
import trimesh

from workers.images.camera import Camera

GL_BACKENDS = ("osmesa", "egl")
BACKENDS = (*GL_BACKENDS, "embree")


class RenderBackendError(RuntimeError):
    """A requested rendering backend cannot run here; the message says why and what to do."""


@dataclass(frozen=True)
class DepthImages:
    """One rendered view, each (H, W).

    depth : float32 metres, the object merged with the table (nearer wins), 0 = no hit.
    object_depth : float32 metres, the object alone, 0 = background.
    table_depth : float32 metres, the table plane alone, 0 where the ray misses it.
    mask : bool, pixels where the object is seen.
    """

    depth: np.ndarray
    object_depth: np.ndarray
    table_depth: np.ndarray
    mask: np.ndarray


def _pixel_rays(camera: Camera) -> np.ndarray:
    """(H·W, 3) camera-frame ray directions with z = 1 through every pixel centre, row-major."""
    r, c = np.mgrid[0 : camera.height_px, 0 : camera.width_px]
    pix = np.stack([c.ravel(), r.ravel(), np.ones(r.size)], axis=1).astype(np.float64)
    return pix @ np.linalg.inv(camera.K).T


def crop_camera(camera: Camera, rows: slice, cols: slice) -> Camera:
    """The camera that sees exactly the pixel block ``rows`` × ``cols`` of ``camera``'s image."""
    K = camera.K.copy()
    K[0, 2] -= cols.start
    K[1, 2] -= rows.start
    return Camera(camera.T_table_camera, K, cols.stop - cols.start, rows.stop - rows.start)


def table_depth(camera: Camera, z_far: float, window: tuple[slice, slice] | None = None) -> np.ndarray:
    """(H, W) float32 camera z of the table plane z = 0 at every pixel; 0 where it is behind or past z_far.
    With ``window`` (rows, cols), only that pixel block of the image, with the same values as there.

    For a plane, 1/depth is affine in the pixel coordinates: the ray through (u, v) with camera z = 1 has
    table-frame z component a·u + b·v + d, so depth = −c_z / (a·u + b·v + d) with c the camera centre.
    """
    rows, cols = window or (slice(0, camera.height_px), slice(0, camera.width_px))
    K, R, c = camera.K, camera.T_table_camera[:3, :3], camera.T_table_camera[:3, 3]
    g = R[2]  # table z component of a camera-frame direction
    a, b = g[0] / K[0, 0], g[1] / K[1, 1]
    d = g[2] - a * K[0, 2] - b * K[1, 2]
    u = np.arange(cols.start, cols.stop, dtype=np.float32)[None, :]
    v = np.arange(rows.start, rows.stop, dtype=np.float32)[:, None]
    dz = np.float32(a) * u + (np.float32(b) * v + np.float32(d))
    z = np.zeros(dz.shape, dtype=np.float32)
    np.divide(np.float32(-c[2]), dz, out=z, where=dz < 0)
    z[(z <= 0) | (z > z_far)] = 0.0
    return z


def compose(object_depth: np.ndarray, table: np.ndarray) -> DepthImages:
    """Merge object and table depth as perception's DepthImage.combine_with: fill the object's zeros from
    the table, and let the nearer surface win elsewhere."""
    seen = object_depth > 0
    seen &= (table == 0) | (object_depth <= table)
    depth = np.where(seen, object_depth, table)
    return DepthImages(depth=depth, object_depth=object_depth, table_depth=table, mask=seen)


def _overlap(a: slice, b: slice) -> slice:
    """The pixel range two ranges share (empty when start ≥ stop)."""
    return slice(max(a.start, b.start), min(a.stop, b.stop))


def _shift(a: slice, origin: int) -> slice:
    """The pixel range ``a`` counted from ``origin``."""
    return slice(a.start - origin, a.stop - origin)


class DepthRenderer(ABC):
    """Base of the backends: holds one posed object and renders it from cameras."""

    backend: str = ""

    def __init__(self, width_px: int, height_px: int, z_near: float, z_far: float) -> None:
        self.width_px, self.height_px = width_px, height_px
        self.z_near, self.z_far = z_near, z_far

    @property
    def vendor(self) -> str:
        """What actually renders (the GL vendor and renderer strings, or the ray tracer's name)."""
        return self.backend

    # Blocks are rounded up to this many pixels: GL framebuffers are reallocated whenever the size changes.
    block_quantum: int = 1

    @abstractmethod
    def set_object(self, mesh: trimesh.Trimesh, T_table_obj: np.ndarray) -> None:
        """Place ``mesh`` (object frame, metres) in the table frame by the (4, 4) stable-pose transform."""

    @abstractmethod
    def object_depth(self, camera: Camera) -> np.ndarray:
        """(camera.height_px, camera.width_px) float32 depth of the object alone."""

    def _set_bounds(self, mesh: trimesh.Trimesh, T_table_obj: np.ndarray) -> None:
        self._corners = trimesh.transform_points(trimesh.bounds.corners(mesh.bounds), T_table_obj)

    def _footprint(self, camera: Camera) -> tuple[slice, slice] | None:
        """The pixel block covering the projection of the object's bounding box (None if off-image), rounded
        up to ``block_quantum``. Only rays in it can hit the object: a few thousand instead of the image."""
        cam = trimesh.transform_points(self._corners, np.linalg.inv(camera.T_table_camera))
        full = (slice(0, camera.height_px), slice(0, camera.width_px))
        if (cam[:, 2] <= self.z_near).any():  # the box reaches the camera plane
            return full
        uv = cam[:, :2] / cam[:, 2:3] * np.diag(camera.K)[:2] + camera.K[:2, 2]
        size = np.array([camera.width_px, camera.height_px])
        lo = np.floor(uv.min(axis=0)).astype(int) - 1
        hi = np.ceil(uv.max(axis=0)).astype(int) + 2
        if (hi <= 0).any() or (lo >= size).any():
            return None
        q = self.block_quantum
        span = np.minimum(-(-(hi - lo) // q) * q, size)
        lo = np.clip(lo, 0, size - span)
        return slice(lo[1], lo[1] + span[1]), slice(lo[0], lo[0] + span[0])

    def render(self, camera: Camera, window: tuple[slice, slice] | None = None) -> DepthImages:
        """Render the current object on the table from ``camera``: the whole image, or with ``window``
        (rows, cols: a pixel block of the image) only that block, with the values the whole image has there.

        The object is rendered in its footprint block either way (its size and place decide the rendered
        bytes); a window spares the full-frame table, composition and copies, for callers that read a part.
        """
        if (camera.width_px, camera.height_px) != (self.width_px, self.height_px):
            raise ValueError(
                f"camera is {camera.width_px}×{camera.height_px} px, renderer {self.width_px}×{self.height_px}"
            )
        if not hasattr(self, "_corners"):
            raise RuntimeError("set_object() first")
        rows, cols = window or (slice(0, self.height_px), slice(0, self.width_px))
        if not (0 <= rows.start < rows.stop <= self.height_px and 0 <= cols.start < cols.stop <= self.width_px):
            raise ValueError(
                f"window rows {rows}, cols {cols} is not a pixel block of the {self.width_px}×{self.height_px} image"
            )
        depth = np.zeros((rows.stop - rows.start, cols.stop - cols.start), dtype=np.float32)
        block = self._footprint(camera)
        if block is not None:
            seen_rows, seen_cols = _overlap(block[0], rows), _overlap(block[1], cols)
            if seen_rows.start < seen_rows.stop and seen_cols.start < seen_cols.stop:
                rendered = self.object_depth(crop_camera(camera, *block))
                into = _shift(seen_rows, rows.start), _shift(seen_cols, cols.start)
                depth[into] = rendered[_shift(seen_rows, block[0].start), _shift(seen_cols, block[1].start)]
        return compose(depth, table_depth(camera, self.z_far, (rows, cols)))

    def close(self) -> None:  # noqa: B027 - only GL backends hold something to release
        """Release the context or scene."""

    def __enter__(self) -> DepthRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class EmbreeRenderer(DepthRenderer):
    """Ray casting through every pixel with Embree (trimesh + embreex): needs no OpenGL at all."""

    backend = "embree"

    @property
    def vendor(self) -> str:
        return "Embree (embreex, via trimesh)"

    def set_object(self, mesh: trimesh.Trimesh, T_table_obj: np.ndarray) -> None:
        posed = mesh.copy()
        posed.apply_transform(T_table_obj)
        self._mesh = posed
        self._set_bounds(mesh, T_table_obj)

    def object_depth(self, camera: Camera) -> np.ndarray:
        rays = _pixel_rays(camera)
        R, c = camera.T_table_camera[:3, :3], camera.T_table_camera[:3, 3]
        norm = np.linalg.norm(rays, axis=1)
        directions = (rays / norm[:, None]) @ R.T
        origins = np.broadcast_to(c, directions.shape)
        locations, ray_idx, _ = self._mesh.ray.intersects_location(origins, directions, multiple_hits=False)
        depth = np.zeros(len(rays))
        # camera z = distance along the ray / length of the z = 1 ray
        depth[ray_idx] = np.linalg.norm(locations - c, axis=1) / norm[ray_idx]
        depth[(depth < self.z_near) | (depth > self.z_far)] = 0.0
        return depth.reshape(camera.height_px, camera.width_px).astype(np.float32)


def _gpu_present() -> bool:
    return os.path.exists("/dev/nvidia0") or bool(glob.glob("/dev/dri/renderD*"))


def _set_gl_platform(platform: str) -> None:
    """Select the PyOpenGL platform; it is fixed once OpenGL is imported in this process."""
    current = os.environ.get("PYOPENGL_PLATFORM")
    if "OpenGL" in sys.modules and current != platform:
        raise RenderBackendError(
            f"OpenGL was already loaded for platform {current!r} in this process; cannot switch to {platform!r} "
            f"(set PYOPENGL_PLATFORM={platform} before starting)"
        )
    os.environ["PYOPENGL_PLATFORM"] = platform


def _single_context_program_cache(pyrender_module):
    """A pyrender ShaderProgramCache keyed by shaders and defines only.

    pyrender keys compiled programs by ``OpenGL.contextdata.getContext()``, which under OSMesa returns a new
    ctypes pointer object on every call; pointers compare by identity, so every frame misses the cache and
    compiles fresh shaders, growing memory and time with every frame, without bound. Each of our renderers
    owns exactly one context, so the context can be left out of the key.
    """
    base = pyrender_module.shader_program.ShaderProgramCache

    class SingleContextProgramCache(base):
        single_context = True

        def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
            key = (vertex_shader, fragment_shader, geometry_shader, tuple(sorted((defines or {}).items())))
            programs = self.__dict__.setdefault("_by_shaders", {})
            if key not in programs:
                programs[key] = super().get_program(vertex_shader, fragment_shader, geometry_shader, defines)
            return programs[key]

    return SingleContextProgramCache()


class PyrenderRenderer(DepthRenderer):
    """pyrender off-screen depth rendering through OSMesa (CPU) or EGL (GPU driver or Mesa)."""

    # pyrender destroys and recreates an OSMesa context (with a gc.collect) whenever the viewport size
    # changes; :meth:`_fit_viewport` rebinds the one context instead. Blocks still come in few, large sizes
    # (256 px holds a 30 cm object at the closest camera): the size and place of a block decide the bytes of
    # its depth, which stay those of earlier jobs.
    block_quantum = 256

    def __init__(self, width_px: int, height_px: int, z_near: float, z_far: float, platform: str) -> None:
        super().__init__(width_px, height_px, z_near, z_far)
        if platform not in GL_BACKENDS:
            raise ValueError(f"unknown GL platform {platform!r}")
        _set_gl_platform(platform)
        self.backend = platform
        try:
            import pyrender
        except Exception as exc:  # noqa: BLE001 - any import failure means this backend is unavailable
            raise RenderBackendError(f"pyrender cannot load with PYOPENGL_PLATFORM={platform}: {exc}") from exc
        self._pyrender = pyrender
        try:
            self._renderer = pyrender.OffscreenRenderer(width_px, height_px)
        except Exception as exc:  # noqa: BLE001
            hint = "install libosmesa6" if platform == "osmesa" else "an EGL driver (GPU or Mesa libegl1)"
            raise RenderBackendError(f"cannot create an {platform} context ({hint}): {exc}") from exc
        self._scene = pyrender.Scene(bg_color=np.zeros(4), ambient_light=np.ones(3))
        self._camera = pyrender.IntrinsicsCamera(1.0, 1.0, 0.0, 0.0, znear=z_near, zfar=z_far)
        self._camera_node = self._scene.add(self._camera)
        self._object_node = None
        self._vendor = self._read_vendor()
        # OSMesa colour buffers by (width, height), reused across renders of the same block size.
        self._osmesa_buffers: dict[tuple[int, int], object] = {}

    def _read_vendor(self) -> str:
        from OpenGL import GL

        # The context is current after OffscreenRenderer's creation on both platforms.
        strings = []
        for name in (GL.GL_VENDOR, GL.GL_RENDERER):
            value = GL.glGetString(name)
            strings.append(value.decode() if isinstance(value, bytes) else str(value))
        return " / ".join(strings)

    @property
    def vendor(self) -> str:
        return self._vendor

    def set_object(self, mesh: trimesh.Trimesh, T_table_obj: np.ndarray) -> None:
        if self._object_node is not None:
            self._scene.remove_node(self._object_node)
        node_mesh = self._pyrender.Mesh.from_trimesh(mesh, smooth=False)
        self._object_node = self._scene.add(node_mesh, pose=np.asarray(T_table_obj, dtype=np.float64))
        self._set_bounds(mesh, T_table_obj)

    def _fit_viewport(self, width: int, height: int) -> None:
        """Size the viewport to ``width`` × ``height`` px without a new context.

        pyrender's OffscreenRenderer, for a platform without framebuffer objects (OSMesa), deletes the
        context, runs gc.collect and creates a new context and inner renderer (shaders, mesh buffers) on every
        size change, most of a shard's render time (bench/bench_render.py).
        OSMesa binds a context to a buffer of any size at each OSMesaMakeCurrent, so the platform is handed a
        buffer of the new size, which the next make_current binds; the depth buffer is Mesa's, sized with it.
        The frame then rasterises exactly as in a new context of that size (tests/test_rendering.py).
        """
        self._renderer.viewport_width, self._renderer.viewport_height = width, height
        platform = self._renderer._platform
        if platform.supports_framebuffers() or (platform.viewport_width, platform.viewport_height) == (width, height):
            return
        from OpenGL import arrays

        key = (width, height)
        if key not in self._osmesa_buffers:
            self._osmesa_buffers[key] = arrays.GLubyteArray.zeros((height, width, 4))
        platform._buffer = self._osmesa_buffers[key]
        platform.viewport_width, platform.viewport_height = width, height

    def object_depth(self, camera: Camera) -> np.ndarray:
        self._fit_viewport(camera.width_px, camera.height_px)
        K = camera.K
        # OpenGL pixel centres sit at half-integers: shift the principal point by half a pixel so that
        # pixel (i, j) samples the OpenCV point (u, v) = (j, i).
        self._camera.fx, self._camera.fy = K[0, 0], K[1, 1]
        self._camera.cx, self._camera.cy = K[0, 2] + 0.5, K[1, 2] + 0.5
        # OpenCV camera axes (y down, z forward) to OpenGL's (y up, looking along −z).
        pose = camera.T_table_camera @ np.diag([1.0, -1.0, -1.0, 1.0])
        self._scene.set_pose(self._camera_node, pose)
        flags = self._pyrender.RenderFlags.DEPTH_ONLY
        # The first frame's inner Renderer comes with pyrender's own program cache: ours replaces it.
        inner = self._renderer._renderer
        if not getattr(inner._program_cache, "single_context", False):
            inner._program_cache = _single_context_program_cache(self._pyrender)
        return np.asarray(self._renderer.render(self._scene, flags=flags), dtype=np.float32)

    def close(self) -> None:
        if getattr(self, "_renderer", None) is not None:
            self._renderer.delete()
            self._renderer = None


def choose_backend(requested: str) -> str:
    """The backend a request resolves to: a named one as is; ``auto`` follows PYOPENGL_PLATFORM when set,
    else EGL where a GPU device node exists, else OSMesa."""
    if requested in BACKENDS:
        return requested
    if requested != "auto":
        raise ValueError(f"unknown render backend {requested!r}; expected auto or one of {', '.join(BACKENDS)}")
    env = os.environ.get("PYOPENGL_PLATFORM")
    if env in GL_BACKENDS:
        return env
    return "egl" if _gpu_present() else "osmesa"


def make_renderer(requested: str, width_px: int, height_px: int, z_near: float, z_far: float) -> DepthRenderer:
    """A renderer for ``requested`` (auto, osmesa, egl or embree). ``auto`` falls back to Embree when no
    OpenGL backend can start; a named backend that cannot start raises :class:`RenderBackendError`."""
    backend = choose_backend(requested)
    if backend == "embree":
        return EmbreeRenderer(width_px, height_px, z_near, z_far)
    try:
        return PyrenderRenderer(width_px, height_px, z_near, z_far, backend)
    except RenderBackendError:
        if requested != "auto":
            raise
        return EmbreeRenderer(width_px, height_px, z_near, z_far)
