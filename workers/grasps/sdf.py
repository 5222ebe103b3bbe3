"""Where the jaws touch an object as Dex-Net computes it: on a grid of distances to the surface.

Dex-Net 2.0 never intersects the mesh. It samples the distance to the surface on a cube of 100³ nodes (SDFGen,
dx = longest extent / 90, centred on the bounding box), keeps only its magnitude (meshpy ``Sdf3D`` takes
the absolute value), and marches each jaw's line of action through that grid: the first sample whose
trilinearly interpolated distance is inside the surface band (dx·√2/2) and is not followed by a smaller one
is refined to sub-cell by a quadratic fit, and the contact normal is the normal of a plane fitted to the
band points on a sphere of 1.5 cells about it (bench/peer/README.md §1.1–1.2 reads the code line by line).
This module is that model over arrays, for every jaw of a batch at once.

Where this differs from the original, on purpose: distances are exact everywhere (SDFGen is exact within one
cell of a triangle and swept beyond; only band values and their neighbours reach a contact), kept in
float64 rather than SDFGen's 6-digit text, and points are not cast to float32 on the way into the grid.
Of the 100³ nodes only the band is computed up front, the rest when a look-up first reads them: a grid
reads the same as one computed in full, at a fraction of the distance queries.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import igl
import numpy as np
import trimesh

from workers.grasps.contacts import Contacts

#: SDFGen's grid size and padding as Dex-Net called it (``sdf_dim`` 100, ``sdf_padding`` 5).
GRID_DIM = 100
GRID_PADDING = 5
#: Jaw line samples per cell of the opening (Dex-Net ``Grasp.samples_per_grid``).
SAMPLES_PER_CELL = 2
#: Radius of the normal's plane fit, cells (meshpy ``surface_normal`` delta).
NORMAL_RADIUS_CELLS = 1.5

_CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
_STENCIL = np.array([[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)], dtype=np.float64)
_STENCIL[np.any(_STENCIL != 0, axis=1)] *= NORMAL_RADIUS_CELLS / np.linalg.norm(
    _STENCIL[np.any(_STENCIL != 0, axis=1)], axis=1, keepdims=True
)


@dataclass(frozen=True)
class DistanceGrid:
    """Unsigned distance to a surface on a regular grid, computed where it is read.

    values : (nx, ny, nz) float64, metres; node (i, j, k) sits at ``origin + (i, j, k)·dx``. NaN marks a node
        not computed yet: :meth:`at` computes the nodes it reads (with ``exact``), and every node nearer the
        surface than the band is computed from the start, so a grid reads as if every node held its exact
        distance.
    origin : (3,) float64, metres.
    dx : cell size, metres.
    exact : (k, 3) node positions, metres → (k,) distances, metres; None when ``values`` has no NaN.
    lower : (nx, ny, nz) float64, metres: ``values`` where computed, a lower bound of the distance elsewhere,
        never below the band where not computed; None: ``values`` (every node computed).
    """

    values: np.ndarray
    origin: np.ndarray
    dx: float
    exact: Callable[[np.ndarray], np.ndarray] | None = None
    lower: np.ndarray | None = None

    @property
    def band_m(self) -> float:
        """Half-width of the surface band, metres (meshpy ``surface_thresh`` = dx·√2/2)."""
        return self.dx * np.sqrt(2.0) / 2.0

    def band_nodes(self) -> np.ndarray:
        """(k, 3) int64 indices of the nodes inside the band, in C order (meshpy's ``surface_points``)."""
        return np.argwhere(self.values < self.band_m)

    def to_grid(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) metres → (..., 3) grid coordinates (cells)."""
        return (points - self.origin) / self.dx

    def at(self, coords: np.ndarray) -> np.ndarray:
        """Interpolated distance, metres, at (..., 3) grid coordinates; shape (...).

        meshpy's look-up: coordinates are clamped into the grid, then the eight surrounding nodes are
        blended trilinearly, a node past the last one counting as 0.
        """
        return self._interpolate(coords, exact=True)

    def at_lower(self, coords: np.ndarray) -> np.ndarray:
        """:meth:`at` on the lower bounds, computing nothing: ≤ :meth:`at` everywhere, equal where every node read
        is computed, and inside the band only where :meth:`at` may be (the weights are non-negative)."""
        return self._interpolate(coords, exact=False)

    def _interpolate(self, coords: np.ndarray, exact: bool) -> np.ndarray:
        nx, ny, nz = self.values.shape
        c = np.clip(coords, 0.0, np.array([nx - 1, ny - 1, nz - 1]))
        lo = np.floor(c).astype(np.int64)
        frac = c - lo
        # Per axis, the lower and upper node, whether the upper one is inside the grid, and the two weights.
        x, y, z = (
            (lo[..., a], np.minimum(lo[..., a] + 1, n - 1), lo[..., a] + 1 <= n - 1, 1.0 - frac[..., a], frac[..., a])
            for a, n in enumerate((nx, ny, nz))
        )
        flat = np.stack([(x[i] * ny + y[j]) * nz + z[k] for i, j, k in _CORNERS], axis=-1)  # (..., 8)
        source = self.values if exact or self.lower is None else self.lower
        found = source.reshape(-1)[flat]
        if exact:
            missing = np.isnan(found)
            if missing.any():
                self._compute(np.unique(flat[missing]))
                found = self.values.reshape(-1)[flat]
        out = np.zeros(c.shape[:-1])
        for n, (i, j, k) in enumerate(_CORNERS):
            weight = x[3 + i] * y[3 + j] * z[3 + k]
            inside = (x[2] if i else True) & (y[2] if j else True) & (z[2] if k else True)
            out += weight * np.where(inside, found[..., n], 0.0)
        return out

    def _compute(self, flat: np.ndarray) -> None:
        """Fill the nodes of (k,) flat indices, none computed yet, with their exact distances."""
        if self.exact is None:
            raise ValueError("this distance grid has nodes with no distance and no way to compute them")
        where = np.stack(np.unravel_index(flat, self.values.shape), axis=-1) * self.dx + self.origin
        d = self.exact(where)
        np.put(self.values, flat, d)
        if self.lower is not None:
            np.put(self.lower, flat, d)


def distance_grid(mesh: trimesh.Trimesh, dim: int = GRID_DIM, padding: int = GRID_PADDING) -> DistanceGrid:
    """SDFGen's grid for a mesh (metres): a dim³ cube with dx = longest extent / (dim − 2·padding), centred on
    the bounding box, holding the exact distance from each node to the nearest triangle.

    Only the band is computed here (:func:`band_distances`); the rest of the nodes as they are read.
    """
    lo, hi = mesh.bounds
    dx = float((hi - lo).max()) / (dim - 2 * padding)
    origin = (lo + hi) / 2.0 - dim * dx / 2.0
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    tree = igl.AABB()
    tree.init(vertices, faces)

    def exact(points: np.ndarray) -> np.ndarray:
        squared, _, _ = tree.squared_distance(vertices, faces, np.ascontiguousarray(points, dtype=np.float64))
        return np.sqrt(squared)

    values, lower = band_distances(dim, origin, dx, dx * np.sqrt(2.0) / 2.0, exact)
    return DistanceGrid(values, origin, dx, exact, lower)


#: Node strides of the coarse-to-fine pass, coarsest first.
_STRIDES = (16, 8, 4, 2, 1)


def band_distances(
    dim: int, origin: np.ndarray, dx: float, band: float, exact: Callable[[np.ndarray], np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """Two (dim, dim, dim) float64 arrays, metres: the exact distance at every node nearer than ``band`` to the
    surface and at some others, NaN elsewhere; and the same with a lower bound of the distance (at least
    ``band``) in place of each NaN.

    Coarse to fine: the nodes at stride 16 are computed; at each finer stride a node inherits its nearest
    coarser node's lower bound less the distance between them (the distance is 1-Lipschitz), and is computed
    only where that bound leaves it within reach of the band at the strides still to come. At stride 1 every
    node whose bound is below ``band`` is computed, so no band node is missed.
    """
    values = np.full((dim, dim, dim), np.nan)
    axis = np.unique(np.r_[np.arange(0, dim, _STRIDES[0]), dim - 1])
    bound = _exact_on(values, axis, np.ones((len(axis),) * 3, dtype=bool), origin, dx, exact)
    for stride in _STRIDES[1:]:
        finer = np.unique(np.r_[np.arange(0, dim, stride), dim - 1])
        parent = np.abs(finer[:, None] - axis[None, :]).argmin(axis=1)
        off = (finer - axis[parent]).astype(np.float64) ** 2
        gap = np.sqrt(off[:, None, None] + off[None, :, None] + off[None, None, :]) * dx
        inherited = bound[np.ix_(parent, parent, parent)] - gap
        # Within reach: a node's offsets from its own nearest coarser node add up to under stride − 1 per axis.
        reach = band + (stride - 1) * np.sqrt(3.0) * dx
        needed = inherited < reach
        computed = _exact_on(values, finer, needed, origin, dx, exact)
        bound = np.where(needed, computed, inherited)
        axis = finer
    return values, bound


def _exact_on(values, axis, needed, origin, dx, exact) -> np.ndarray:
    """The distances of the ``needed`` nodes of the product grid ``axis``³ (NaN elsewhere), computing into
    ``values`` those not computed yet."""
    sub = np.ix_(axis, axis, axis)
    todo = needed & np.isnan(values[sub])
    if todo.any():
        ijk = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1)[todo]
        values[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = exact(ijk * dx + origin)
    return np.where(needed, values[sub], np.nan)


def quadratic_minimum(values: np.ndarray, step: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dex-Net's ``find_zero_crossing_quadratic`` on three samples at t = 0, h, 2h cells.

    values : (k, 3) distances, metres; step : (k,) h > 0, cells.
    Returns (ok (k,) bool, t (k,) cells from the first sample): the last real root in [0, 10] in the order
    numpy's ``roots`` lists them, else the parabola's vertex; not ok when the parabola is flat (|a| < 1e−10)
    or t lies outside [−1, 1].
    """
    h = step
    y1, y2, y3 = values[:, 0], values[:, 1], values[:, 2]
    # y = a t² + b t + c through (0, y1), (h, y2), (2h, y3).
    c = y1
    a = (y3 - 2.0 * y2 + y1) / (2.0 * h * h)
    b = (y2 - y1) / h - a * h
    flat = np.abs(a) < 1e-10
    safe_a = np.where(flat, 1.0, a)
    # numpy.roots takes the eigenvalues of the companion matrix; doing the same keeps its order.
    companion = np.zeros((len(a), 2, 2))
    companion[:, 0, 0] = -b / safe_a
    companion[:, 0, 1] = -c / safe_a
    companion[:, 1, 0] = 1.0
    roots = np.linalg.eigvals(companion) if len(a) else np.zeros((0, 2))
    real = np.abs(np.imag(roots)) == 0.0
    r = np.real(roots)
    usable = real & (r >= 0.0) & (r <= 10.0)
    t = np.where(usable[:, 1], r[:, 1], np.where(usable[:, 0], r[:, 0], -b / (2.0 * safe_a)))
    ok = ~flat & (t >= -1.0) & (t <= 1.0)
    return ok, t


def surface_normals(grid: DistanceGrid, coords: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unoriented unit normals at (k, 3) grid coordinates, meshpy's ``surface_normal``.

    The point (clamped into the grid) must lie in the band; the normal is the direction of least spread of the
    band points among it and 26 points on a sphere of 1.5 cells about it. Returns (ok (k,), normals (k, 3)).
    """
    dims = np.array(grid.values.shape)
    c = np.clip(coords, 0.0, dims - 1)
    pts = c[:, None, :] + _STENCIL[None, :, :]  # (k, 27, 3)
    in_band = grid.at(pts) < grid.band_m
    ok = grid.at(c) < grid.band_m
    w = in_band.astype(np.float64)
    count = np.maximum(w.sum(axis=1, keepdims=True), 1.0)
    mean = (pts * w[..., None]).sum(axis=1) / count
    centred = (pts - mean[:, None, :]) * w[..., None]
    scatter = np.einsum("kpi,kpj->kij", centred, centred)
    _, vectors = np.linalg.eigh(scatter)
    return ok, vectors[:, :, 0]


def close_jaws_sdf(grid: DistanceGrid, centers: np.ndarray, axes: np.ndarray, width: float | np.ndarray) -> Contacts:
    """Close jaws on the grid as Dex-Net's ``close_fingers`` does (no approach check, close width 0).

    Each jaw starts ``width``/2 from the centre along ∓axis and samples its line of action over half the
    opening (to the centre) with int(width / dx) samples (at least 3, a half-cell step): :func:`march_lines`.
    The pair is valid when both jaws find a contact. Normals point against each jaw's motion.

    Parameters and result as :func:`workers.grasps.contacts.close_jaws`; ``centers``, ``axes`` (m, 3) metres and
    unit vectors in the grid's frame.
    """
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    axes = np.asarray(axes, dtype=np.float64).reshape(-1, 3)
    m = len(centers)
    widths = np.broadcast_to(np.asarray(width, dtype=np.float64), (m,))
    jaw_dirs = np.stack([axes, -axes], axis=1)  # (m, 2, 3)
    starts = centers[:, None, :] - jaw_dirs * (widths / 2.0)[:, None, None]
    counts = np.maximum((SAMPLES_PER_CELL * (widths / grid.dx) / 2.0).astype(np.int64), 3)
    found, points, normals = march_lines(
        grid, starts.reshape(-1, 3), jaw_dirs.reshape(-1, 3), np.repeat(widths / 2.0, 2), np.repeat(counts, 2)
    )
    found &= np.repeat(widths > 0.0, 2)
    valid: np.ndarray = np.all(found.reshape(m, 2), axis=1)
    return Contacts(valid=valid, points=points.reshape(m, 2, 3), normals=normals.reshape(m, 2, 3), jaw_dirs=jaw_dirs)


def march_lines(
    grid: DistanceGrid, starts: np.ndarray, dirs: np.ndarray, lengths: np.ndarray, counts: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dex-Net's ``find_contact`` on k lines of action.

    starts : (k, 3) metres; dirs : (k, 3) unit; lengths : (k,) metres; counts : (k,) samples (≥ 3), evenly
    spaced from the start over the length. A line's contact is its first sample in the band whose successor is
    not closer (the last sample needs no successor) and whose quadratic fit (:func:`quadratic_minimum`) exists,
    moved to the fit's minimum; it counts only if a normal can be fitted there (:func:`surface_normals`).

    Returns found (k,) bool, points (k, 3) metres, normals (k, 3) unit, pointing against the line's direction;
    both 0 where no contact is found.
    """
    k = len(starts)
    found = np.zeros(k, dtype=bool)
    points = np.zeros((k, 3))
    normals = np.zeros((k, 3))
    for count in np.unique(counts):
        rows = np.flatnonzero(counts == count)
        f, p, n = _march(grid, starts[rows], dirs[rows], lengths[rows], int(count))
        found[rows], points[rows], normals[rows] = f, p, n
    return found, points, normals


def _march(grid: DistanceGrid, starts, dirs, lengths, count: int):
    """:func:`march_lines` for lines that share one sample count."""
    r = len(starts)
    t = np.linspace(0.0, 1.0, count)[None, :, None] * lengths[:, None, None]
    line = grid.to_grid(starts[:, None, :] + t * dirs[:, None, :])  # (r, count, 3)
    # The three samples of each candidate i: (i−1, i, i+1) inside, (0, 1, 2) at the start, (n−3, n−2, n−1) last.
    first = np.clip(np.arange(count) - 1, 0, count - 3)
    # Only samples that may be in the band decide a contact, through their own, their successor's and their fit's
    # distances: those are read exactly, the rest stay at their lower bounds, which keep them out of the band.
    d = grid.at_lower(line)  # (r, count)
    maybe = d < grid.band_m
    rows, cols = np.nonzero(maybe)
    exact = maybe.copy()
    exact[rows, np.minimum(cols + 1, count - 1)] = True
    for k in range(3):
        exact[rows, first[cols] + k] = True
    d[exact] = grid.at(line[exact])
    step = np.maximum(lengths / (count - 1) / grid.dx, 1e-12)  # cells between samples
    ok = np.zeros((r, count), dtype=bool)
    tz = np.zeros((r, count))
    triples = d[rows[:, None], first[cols][:, None] + np.arange(3)]  # (candidates, 3)
    ok[rows, cols], tz[rows, cols] = quadratic_minimum(triples, step[rows])
    closer_next = np.zeros((r, count), dtype=bool)
    closer_next[:, :-1] = d[:, 1:] < d[:, :-1]
    accept = (d < grid.band_m) & ok & ~closer_next
    hit = np.flatnonzero(accept.any(axis=1) & (lengths > 0.0))
    pick = np.argmax(accept[hit], axis=1)
    # The grid is a uniform scaling of the object frame, so the line's unit direction is the same in both.
    contact = line[hit, first[pick]] + tz[hit, pick][:, None] * dirs[hit]
    normal_ok, n = surface_normals(grid, contact)
    # Dex-Net flips the normal to point against the line's direction.
    n = np.where((np.einsum("ri,ri->r", n, dirs[hit]) > 0.0)[:, None], -n, n)
    found = np.zeros(r, dtype=bool)
    points, normals = np.zeros((r, 3)), np.zeros((r, 3))
    found[hit], points[hit], normals[hit] = normal_ok, contact * grid.dx + grid.origin, n
    return found, points, normals
