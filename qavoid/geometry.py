"""Vectorised ray casting and box collision tests against line segments and circles.

The World's sensors are rays and its car is an oriented rectangle; everything it needs
from geometry is here, in numpy only.

Ray against segment. A ray starts at ``p`` with unit direction ``d = (cos a, sin a)``;
a segment runs from ``A`` with edge ``e = B - A``. With ``w = A - p`` and the 2-D cross
product ``u x v = ux vy - uy vx``, solving ``p + t d = A + u e`` gives::

    denom = d x e,    t = (w x e) / denom,    u = (w x d) / denom

and the ray hits the segment at distance ``t`` when ``t >= 0`` and ``0 <= u <= 1``.
``denom == 0`` means parallel: a parallel segment off the ray's line is missed; a
*collinear* one (``w x e == 0`` too) is hit at the nearest of its points ahead of
``p`` (0 if ``p`` lies on it), and missed if it lies wholly behind.

Ray against circle (centre ``c``, radius ``r``). With ``f = c - p``, ``b = f . d``
and ``g = |f|^2 - r^2``, the ray meets the circle where ``t^2 - 2 b t + g = 0``, i.e.
``t = b -+ sqrt(b^2 - g)``. It hits when the discriminant is ``>= 0`` and the far
root ``b + sqrt(b^2 - g)`` is ``>= 0``; the reading is ``max(b - sqrt(b^2 - g), 0)``,
which is 0 for a ray that starts inside the circle or on its boundary (``g <= 0``).

Readings never exceed ``max_range``: a ray that meets nothing within range reads
``max_range``. Angles may be any real number (they only enter through cos and sin).
Non-finite angles read ``max_range``; non-finite origins or shapes are rejected.

Two implementations give the same answers (to rounding: ~1e-12 relative, tested to 1e-9):

* :func:`cast_rays_allpairs`, the clear version: every ray against every shape.
  :func:`cast_rays` uses it (building a :class:`Scene` index only pays off when the
  same scene is queried many times).
* :class:`Scene`, a static scene indexed once on a uniform grid, for the World's hot
  path; see its docstring for the culling, the matmul trick for one car and the aimed
  rays for many. :meth:`Scene.cast_fan` takes each car's heading and one set of ray
  offsets (the car's sensors) instead of every ray's angle.
"""

import math

import numpy as np

__all__ = ["cast_rays", "cast_rays_allpairs", "Scene"]


# ----------------------------------------------------------------------------------
# input checks (public boundary only)
# ----------------------------------------------------------------------------------

def _shapes_array(name, value, width):
    """Return ``value`` as a float64 (M, width) array or raise ValueError naming it."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.size == 0 and (arr.ndim == 1 or (arr.ndim == 2 and arr.shape[0] == 0)):
        return np.zeros((0, width))
    if arr.ndim != 2 or arr.shape[1] != width:
        raise ValueError(f"{name} must have shape (M, {width}), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got non-finite values")
    return arr


def _check_max_range(max_range):
    value = float(max_range)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"max_range must be a positive finite number, got {max_range!r}")
    return value


def _rays_arrays(origins, angles):
    """Check ``origins`` (N, 2) and ``angles`` (N, R); return them as arrays."""
    o = np.asarray(origins)
    a = np.asarray(angles)
    if o.ndim != 2 or o.shape[1] != 2:
        raise ValueError(f"origins must have shape (N, 2), got shape {o.shape}")
    if a.ndim != 2 or a.shape[0] != o.shape[0]:
        raise ValueError(f"angles must have shape (N, R) = ({o.shape[0]}, R) to match "
                         f"origins, got shape {a.shape}")
    return o, a


def _minimum_rows_at(out, rows, values):
    """``out[rows[k]] = min(out[rows[k]], values[k])`` for every k, repeated rows included.

    ``np.minimum.at`` on whole rows of a 2-D array; as flat indices into ``out`` (C order)
    it takes numpy's fast 1-D path, about 3x faster.
    """
    if not out.flags.c_contiguous:                # then reshape would copy: the slow path
        np.minimum.at(out, rows, values)
        return
    R = out.shape[1]
    np.minimum.at(out.reshape(-1), (rows[:, None] * R + np.arange(R)).reshape(-1),
                  values.reshape(-1))


def _poses_arrays(name, points, headings):
    """Check ``points`` (N, 2) (called ``name``) and ``headings`` (N,); return them as arrays."""
    p = np.asarray(points)
    h = np.asarray(headings)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2), got shape {p.shape}")
    if h.shape != (p.shape[0],):
        raise ValueError(f"headings must have shape (N,) = ({p.shape[0]},) to match "
                         f"{name}, got shape {h.shape}")
    return p, h


def _out_dtype(*dtypes):
    """Output dtype: the inputs' result type, at least float32."""
    return np.result_type(np.float32, *dtypes)


# ----------------------------------------------------------------------------------
# the clear, all-pairs version
# ----------------------------------------------------------------------------------

def _collinear_distance(px, py, dx, dy, ax, ay, bx, by):
    """Distance along a ray to a segment lying on the ray's own line (inf if behind).

    ``ta``, ``tb`` are the endpoints' positions along the ray (``(A - p) . d``); the
    nearest point ahead is ``min(ta, tb)``, or 0 if the ray starts between them.
    """
    ta = (ax - px) * dx + (ay - py) * dy
    tb = (bx - px) * dx + (by - py) * dy
    near, far = np.minimum(ta, tb), np.maximum(ta, tb)
    return np.where(far < 0, np.inf, np.maximum(near, 0.0))


def _segment_distances(px, py, dx, dy, segments):
    """Distance from each ray to each segment, inf where missed: (N, R, S).

    ``px, py`` are (N, 1, 1), ``dx, dy`` (N, R, 1), ``segments`` (S, 4).
    """
    ax, ay, bx, by = segments.T
    ex, ey = bx - ax, by - ay
    wx, wy = ax - px, ay - py                      # w = A - p, (N, 1, S)
    denom = dx * ey - dy * ex                      # d x e
    num_t = wx * ey - wy * ex                      # w x e
    num_u = wx * dy - wy * dx                      # w x d
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t = num_t / denom                          # nan/inf where parallel: no hit below
        u = num_u / denom
    dist = np.where((t >= 0) & (u >= 0) & (u <= 1), t, np.inf)
    collinear = (denom == 0) & (num_t == 0) & (num_u == 0)
    if collinear.any():
        n, r, s = np.nonzero(collinear)
        dist[n, r, s] = _collinear_distance(px[n, 0, 0], py[n, 0, 0], dx[n, r, 0], dy[n, r, 0],
                                            ax[s], ay[s], bx[s], by[s])
    return dist


def _pair_segment_distances(px, py, dx, dy, ax, ay, bx, by):
    """Distance along rays to one segment per row (inf where missed): (K, R).

    The all-pairs formula, collinear case included, for K origins ``px, py`` (K, 1),
    their rays ``dx, dy`` (K, R) and one segment ``A, B`` (K, 1) each.
    """
    ex, ey = bx - ax, by - ay
    wx, wy = ax - px, ay - py
    denom = dx * ey - dy * ex
    num_t = wx * ey - wy * ex
    num_u = wx * dy - wy * dx
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        t = num_t / denom
        u = num_u / denom
    dist = np.where((t >= 0) & (u >= 0) & (u <= 1), t, np.inf)
    collinear = (denom == 0) & (num_t == 0) & (num_u == 0)
    if collinear.any():
        near = _collinear_distance(px, py, dx, dy, ax, ay, bx, by)
        dist[collinear] = near[collinear]
    return dist


def _circle_distances(px, py, dx, dy, circles):
    """Distance from each ray to each circle, inf where missed: (N, R, C)."""
    cx, cy, r = circles.T
    fx, fy = cx - px, cy - py                      # f = c - p, (N, 1, C)
    b = fx * dx + fy * dy                          # f . d
    g = fx * fx + fy * fy - r * r                  # |f|^2 - r^2  (<= 0: p inside)
    disc = b * b - g
    root = np.sqrt(np.maximum(disc, 0.0))
    hit = (disc >= 0) & (b + root >= 0)            # a root exists and the far one is ahead
    return np.where(hit, np.maximum(b - root, 0.0), np.inf)


def cast_rays_allpairs(origins, angles, segments, circles, max_range):
    """Cast every ray against every shape (the clear reference formula).

    Args:
        origins: (N, 2) ray start points, metres.
        angles: (N, R) ray directions in the world frame, radians (any real value).
        segments: (S, 4) rows ``x1, y1, x2, y2``; S may be 0.
        circles: (C, 3) rows ``cx, cy, r``; C may be 0.
        max_range: the sensor range, metres.

    Returns:
        (N, R) distance to the first shape along each ray, ``max_range`` if none within
        range; dtype = the inputs' result type, at least float32 (computed in float64).

    Cost is O(N R (S + C)) time and memory; see :class:`Scene` for large scenes.
    """
    o, a = _rays_arrays(origins, angles)
    dtype = _out_dtype(o.dtype, a.dtype, np.asarray(segments).dtype, np.asarray(circles).dtype)
    segs = _shapes_array("segments", segments, 4)
    circs = _shapes_array("circles", circles, 3)
    max_range = _check_max_range(max_range)
    o = o.astype(np.float64)
    if not np.isfinite(o).all():
        raise ValueError("origins must be finite, got non-finite values")
    a = a.astype(np.float64)
    dist = np.full(a.shape, max_range)
    step = max(1, 4_000_000 // (a.shape[1] * (len(segs) + len(circs)) + 1))
    for start in range(0, len(o), step):        # chunks of rays bound the memory
        rows = slice(start, start + step)
        px, py = o[rows, 0, None, None], o[rows, 1, None, None]
        dx, dy = np.cos(a[rows])[..., None], np.sin(a[rows])[..., None]
        if len(segs):
            dist[rows] = np.minimum(dist[rows], _segment_distances(px, py, dx, dy, segs).min(axis=-1))
        if len(circs):
            dist[rows] = np.minimum(dist[rows], _circle_distances(px, py, dx, dy, circs).min(axis=-1))
    return dist.astype(dtype, copy=False)


def cast_rays(origins, angles, segments, circles, max_range):
    """Distance along each ray to the first segment or circle it meets.

    Same arguments and result as :func:`cast_rays_allpairs`, which it calls: for a
    one-off query, indexing the scene costs more than it saves. To query one scene
    many times (the World does, every step), build a :class:`Scene` once and call
    :meth:`Scene.cast`.

    Example:
        >>> cast_rays([[0, 0]], [[0.0]], [[5, -1, 5, 1]], np.zeros((0, 3)), 30.0)
        array([[5.]])
    """
    return cast_rays_allpairs(origins, angles, segments, circles, max_range)


# ----------------------------------------------------------------------------------
# the indexed scene
# ----------------------------------------------------------------------------------

def _point_segment_distance(points, segments):
    """Euclidean distance from each point (M, 2) to each segment (S, 4): (M, S)."""
    ax, ay, bx, by = segments.T
    ex, ey = bx - ax, by - ay
    length2 = np.maximum(ex * ex + ey * ey, 1e-300)       # zero-length segment: a point
    wx, wy = points[:, 0, None] - ax, points[:, 1, None] - ay
    u = np.clip((wx * ex + wy * ey) / length2, 0.0, 1.0)  # nearest point A + u e
    return np.hypot(wx - u * ex, wy - u * ey)


def _near_lists(points, segments, circles, reach):
    """Per point, the indices of the segments / circles within ``reach`` of it.

    Returns ``(seg_idx (M, Ws), seg_count (M,), circ_idx (M, Wc), circ_count (M,))``:
    each row lists its shapes first, then is padded with the sentinel index S (resp. C);
    Ws, Wc are the largest counts (0 if no point has any).
    """
    def padded(mask, sentinel):
        width = int(mask.sum(axis=1).max(initial=0))
        order = np.argsort(~mask, axis=1, kind="stable")[:, :width]
        return np.where(np.take_along_axis(mask, order, axis=1), order, sentinel)

    seg_rows, circ_rows = [], []
    chunk = max(1, 2_000_000 // max(1, len(segments) + len(circles)))
    for start in range(0, len(points), chunk):      # chunks bound the memory, not a hot loop
        p = points[start:start + chunk]
        seg_rows.append(padded(_point_segment_distance(p, segments) <= reach, len(segments)))
        gap = np.hypot(p[:, 0, None] - circles[:, 0], p[:, 1, None] - circles[:, 1]) - circles[:, 2]
        circ_rows.append(padded(gap <= reach, len(circles)))

    def stack(rows, sentinel):
        width = max(r.shape[1] for r in rows)
        idx = np.concatenate([np.pad(r, ((0, 0), (0, width - r.shape[1])),
                                     constant_values=sentinel) for r in rows]).astype(np.intp)
        return idx, (idx != sentinel).sum(axis=1)
    return stack(seg_rows, len(segments)) + stack(circ_rows, len(circles))


def _kinds_array(name, value, count):
    if value is None:
        return np.zeros(count, dtype=np.int64)
    arr = np.asarray(value)
    if arr.shape != (count,):
        raise ValueError(f"{name} must have shape ({count},), one kind per shape, "
                         f"got shape {arr.shape}")
    if arr.dtype.kind not in "iub":
        raise TypeError(f"{name} must hold integers, got dtype {arr.dtype}")
    if count and arr.min() < 0:
        raise ValueError(f"{name} must be non-negative, got minimum {arr.min()}")
    return arr.astype(np.int64)


_CACHED_CELLS = 4096                              # per-cell blocks kept for one-car queries
_MAX_CELLS = 2_000_000                            # grid size limit (memory, build time)
_CHUNK = 1_000_000                                # batched casts: (car, shape, ray) triples per block, at most
_TWO_PI = 2 * math.pi
_ANGLE_MARGIN = 1e-7                              # radians added to each side of a segment's angles
_ROW_STRIDE = 20.0                                # > 6 pi: the cars' stretches of one angle table
_FAN_BIN = 1e-3                                   # radians: the bins of a fan's lookup grid


class Scene:
    """A static scene of segments and circles, indexed once for fast repeated queries.

    Args:
        segments: (S, 4) rows ``x1, y1, x2, y2`` (metres); S may be 0.
        circles: (C, 3) rows ``cx, cy, r``; C may be 0.
        max_range: the ray length (sensor range), metres.
        segment_kind, circle_kind: (S,) and (C,) non-negative ints labelling the shapes
            (the World uses 0 = road border, 1 = obstacle); default all 0.
        cell: grid cell size in metres; default ``max_range / 4``, or coarser for a
            scene so big that the grid would pass ~300 cells a side.

    Attributes (read-only): ``segments`` (S, 4), ``circles`` (C, 3) float64,
    ``segment_kind`` (S,), ``circle_kind`` (C,) int64, ``max_range``, ``cell``.

    Culling. A uniform grid covers the scene's bounding box grown by
    ``max_range + cell`` on every side. Every cell lists the shapes within
    ``max_range + cell half-diagonal`` of its centre: all that a ray of length
    ``max_range`` from anywhere in the cell can reach. A point outside the grid is
    clipped to the nearest cell; it is more than ``max_range`` from every shape, so the
    exact test finds nothing, as it should. All the rays of one origin share its
    cell's list.

    One origin (the World's one-car step): matrix products. Each quantity of the ray
    tests is bilinear in ``V = (cos a, sin a, 1)`` (per ray) and, for a fixed shape, in
    ``P = (1, px, py, px^2 + py^2)`` (per origin); for example
    ``w x e = (Ax - px) ey - (Ay - py) ex = (A x e) - ey px + ex py``. So the scene
    stores, per shape, the 3x4 matrices ``Q`` with ``value = V^T Q P`` of
    ``d x e``, ``w x e``, ``w x d``, ``d x e - w x d`` (segments) and ``b``, ``g``
    (circles), and a query is two matrix products, ``(Q_cell P) V``, over the cell's
    cached block. The ray hits where ``t = (w x e) / (d x e) >= 0`` and
    ``(w x d) (d x e - w x d) >= 0``, which says ``0 <= u <= 1`` without a division.

    Many origins (:meth:`cast` with N > 1, :meth:`cast_fan`): aimed rays. Seen from
    an origin, a segment covers an interval of angles, and only the rays inside it can
    hit it. Two ``arctan2`` per (origin, listed segment) pair and a search of the sorted
    ray angles find those rays (the interval widened by 1e-7 rad, so rounding never
    drops a hit), and the exact test runs on those (origin, segment, ray) triples only:
    about 30 per car in the World's town instead of 17 rays x ~16 listed segments.

    :meth:`collide_boxes` uses a second grid, built lazily per box size, of the
    shapes within ``box half-diagonal + cell half-diagonal`` of each cell centre.

    Building costs O(cells x shapes) time (about 0.1 s for the 700-segment benchmark
    town) and O(cells x widest list) memory. Queries reuse small internal buffers, so
    one Scene should not be queried from several threads at once.
    """

    def __init__(self, segments, circles, max_range, segment_kind=None, circle_kind=None,
                 cell=None):
        self._dtype = _out_dtype(np.asarray(segments).dtype, np.asarray(circles).dtype)
        segs = _shapes_array("segments", segments, 4).copy()
        circs = _shapes_array("circles", circles, 3).copy()
        if len(circs) and circs[:, 2].min() < 0:
            raise ValueError(f"circles radii must be >= 0, got minimum {circs[:, 2].min()}")
        self.max_range = _check_max_range(max_range)
        self.segment_kind = _kinds_array("segment_kind", segment_kind, len(segs))
        self.circle_kind = _kinds_array("circle_kind", circle_kind, len(circs))
        corners = np.concatenate([segs.reshape(-1, 2), circs[:, :2] - circs[:, 2:],
                                  circs[:, :2] + circs[:, 2:]])
        lo = corners.min(axis=0) if len(corners) else np.zeros(2)
        hi = corners.max(axis=0) if len(corners) else np.zeros(2)
        if cell is None:             # max_range / 4, coarser for big scenes (<= ~300 cells a side)
            cell = max(self.max_range / 4, float((hi - lo).max() + 2 * self.max_range) / 300)
        if not (isinstance(cell, (int, float, np.number)) and math.isfinite(cell) and cell > 0):
            raise ValueError(f"cell must be a positive number of metres or None, got {cell!r}")
        self.cell = float(cell)
        for arr in (segs, circs, self.segment_kind, self.circle_kind):
            arr.setflags(write=False)
        self.segments, self.circles = segs, circs

        # --- the grid: the bounding box of the shapes grown by max_range + cell ----
        self._pad = self.max_range + self.cell
        self._lo = lo - self._pad
        self._shape = tuple(int(n) for n in np.ceil((hi - lo + 2 * self._pad) / self.cell))
        nx, ny = self._shape
        if nx * ny > _MAX_CELLS:
            raise ValueError(f"cell={self.cell!r} m gives a grid of {nx} x {ny} cells for this "
                             f"scene; pass a larger cell (at most {_MAX_CELLS:,} cells)")
        self._inv_cell = 1.0 / self.cell
        self._clip_hi = np.array([nx - 0.5, ny - 0.5])
        ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        self._centres = self._lo + (np.stack([ix.ravel(), iy.ravel()], axis=1) + 0.5) * self.cell
        self._half_diag = self.cell * math.sqrt(0.5)

        # --- ray candidates per cell --------------------------------------------------
        reach = (self.max_range + self._half_diag) * (1 + 1e-9) + 1e-9
        (self._ray_seg, self._ray_seg_n,
         self._ray_circ, self._ray_circ_n) = _near_lists(self._centres, segs, circs, reach)
        self._q_seg, self._q_circ = self._ray_coefficients(segs, circs)
        listed = np.arange(self._ray_seg.shape[1]) < self._ray_seg_n[:, None]
        self._ray_seg_flat = self._ray_seg[listed]           # the lists end to end
        self._ray_seg_first = np.cumsum(self._ray_seg_n) - self._ray_seg_n
        self._seg_x1, self._seg_y1, self._seg_x2, self._seg_y2 = (
            np.ascontiguousarray(col) for col in segs.T)
        self._seg_ex, self._seg_ey = self._seg_x2 - self._seg_x1, self._seg_y2 - self._seg_y1
        self._extent = float(np.abs(corners).max(initial=0.0))
        self._ray_blocks = {}
        self._v_rows = {}
        self._fan_tables = {}
        self._box_cache = {}

    @staticmethod
    def _ray_coefficients(segs, circs):
        """Per shape, the matrices Q with value = V^T Q P: (S, 4, 3, 4) and (C, 2, 3, 4).

        Axis 1 picks the quantity (segments: d x e, w x e, w x d, d x e - w x d;
        circles: b, g), axis 2 is V = (cos, sin, 1), axis 3 is P = (1, px, py, px^2+py^2).
        """
        ax, ay, bx, by = segs.T
        ex, ey = bx - ax, by - ay
        q = np.zeros((len(segs), 4, 3, 4))
        q[:, 0, 0, 0], q[:, 0, 1, 0] = ey, -ex                 # d x e = cos ey - sin ex
        q[:, 1, 2, 0] = ax * ey - ay * ex                      # w x e = A x e - ey px + ex py
        q[:, 1, 2, 1], q[:, 1, 2, 2] = -ey, ex
        q[:, 2, 1, 0], q[:, 2, 1, 1] = ax, -1.0                # w x d = (Ax - px) sin
        q[:, 2, 0, 0], q[:, 2, 0, 2] = -ay, 1.0                #         - (Ay - py) cos
        q[:, 3] = q[:, 0] - q[:, 2]
        cx, cy, r = circs.T
        qc = np.zeros((len(circs), 2, 3, 4))
        qc[:, 0, 0, 0], qc[:, 0, 0, 1] = cx, -1.0              # b = (cx - px) cos
        qc[:, 0, 1, 0], qc[:, 0, 1, 2] = cy, -1.0              #   + (cy - py) sin
        qc[:, 1, 2, 0] = cx * cx + cy * cy - r * r             # g = |c - p|^2 - r^2
        qc[:, 1, 2, 1], qc[:, 1, 2, 2], qc[:, 1, 2, 3] = -2 * cx, -2 * cy, 1.0
        return q, qc

    # --- grid lookup --------------------------------------------------------------
    def _cells(self, points):
        """Flat grid cell of each point (N, 2) float64 -> (N,) intp, clipped to the grid."""
        q = (points - self._lo) * self._inv_cell
        if not np.isfinite(q).all():
            raise ValueError("origins/centers must be finite, got non-finite values")
        np.maximum(q, 0.0, out=q)
        np.minimum(q, self._clip_hi, out=q)
        ij = q.astype(np.intp)
        return ij[:, 0] * self._shape[1] + ij[:, 1]

    def _cell_of_point(self, x, y):
        """Flat grid cell of one point given as Python floats (the one-car fast path)."""
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"origins/centers must be finite, got ({x}, {y})")
        nx, ny = self._shape
        i = min(max(int((x - self._lo[0]) * self._inv_cell), 0), nx - 1)
        j = min(max(int((y - self._lo[1]) * self._inv_cell), 0), ny - 1)
        return i * ny + j

    def _ray_block(self, cell):
        """(Ws, Wc, segment ids (1, Ws), Q block ((4 Ws + 2 Wc) 3, 4)) of one cell, cached."""
        block = self._ray_blocks.get(cell)
        if block is None:
            ws, wc = int(self._ray_seg_n[cell]), int(self._ray_circ_n[cell])
            sid, cid = self._ray_seg[cell, :ws], self._ray_circ[cell, :wc]
            q = np.concatenate([self._q_seg[sid].transpose(1, 0, 2, 3).reshape(4 * ws, 12),
                                self._q_circ[cid].transpose(1, 0, 2, 3).reshape(2 * wc, 12)])
            block = (ws, wc, sid[None], np.ascontiguousarray(q).reshape(-1, 4))
            if len(self._ray_blocks) >= _CACHED_CELLS:
                self._ray_blocks.clear()
            self._ray_blocks[cell] = block
        return block

    # --- rays -------------------------------------------------------------------------
    def cast(self, origins, angles):
        """Distance along each ray to the first shape, ``max_range`` if none in range.

        Args:
            origins: (N, 2) ray start points (metres), one per car.
            angles: (N, R) ray directions in the world frame (radians).

        Returns:
            (N, R) distances; float64 for float64 inputs (in general the result type of
            the inputs and the scene's arrays, at least float32). Equal to
            :func:`cast_rays_allpairs` on this scene up to rounding (~1e-12 relative).
        """
        o, a = _rays_arrays(origins, angles)
        N, R = a.shape
        if N == 0 or R == 0:
            return np.full((N, R), self.max_range, dtype=_out_dtype(o.dtype, a.dtype, self._dtype))
        if N == 1:                 # the World's per-step call: a cached block, two products
            ((x, y),) = o.tolist()
            cell = self._cell_of_point(x, y)
            ws, wc, seg_ids, q = self._ray_block(cell)
            v = self._v_rows.get(R)
            if v is None:
                v = self._v_rows[R] = np.ones((3, R))   # rows cos, sin, 1 (reused)
            np.cos(a[0], out=v[0])
            np.sin(a[0], out=v[1])
            qp = q @ np.array([1.0, x, y, x * x + y * y])          # Q P per column
            values = (qp.reshape(-1, 3) @ v)[:, None]
            if wc:
                # g = |c - p|^2 - r^2 does not depend on the ray, and the folded form
                # (|p|^2 - 2 c.p + |c|^2 - r^2) cancels badly for an origin on a circle:
                # compute it from c - p, as cast_rays_allpairs does
                cx, cy, r = self.circles[self._ray_circ[cell, :wc]].T
                values[4 * ws + wc:, 0, :] = ((cx - x) ** 2 + (cy - y) ** 2 - r * r)[:, None]
            best = self._nearest(values, seg_ids, ws, wc, o, a)
        else:
            a64 = a.astype(np.float64, copy=False)
            with np.errstate(invalid="ignore"):  # non-finite angles: NaN, they read max_range
                cs, sn = np.cos(a64), np.sin(a64)
            best = self._cast_blocks(o.astype(np.float64, copy=False), cs, sn)
        if o.dtype != np.float64 or a.dtype != np.float64 or self._dtype != np.float64:
            return best.astype(_out_dtype(o.dtype, a.dtype, self._dtype))
        return best

    def cast_fan(self, origins, headings, offsets):
        """:meth:`cast` for fans of rays: car ``i``'s ray ``k`` points at ``headings[i] + offsets[k]``.

        Args:
            origins: (N, 2) ray start points (metres), one per car.
            headings: (N,) the cars' headings (radians).
            offsets: (R,) the rays' directions relative to the heading (radians), the
                same for every car (a car's sensors).

        Returns:
            (N, R) distances, as :meth:`cast` returns for the angles
            ``headings[:, None] + offsets[None, :]``. The ray directions come from the
            angle-addition formula (``cos(h + f) = cos h cos f - sin h sin f``), so
            they differ from ``cos(h + f)`` in the last bit or two, and with them the
            readings, by about 1e-15 relative.

        Faster than :meth:`cast` for many cars: the directions need no trig per ray,
        and the offsets' sorted table and its lookup grid are built once per fan.
        """
        o, h = _poses_arrays("origins", origins, headings)
        f = np.asarray(offsets)
        if f.ndim != 1:
            raise ValueError(f"offsets must have shape (R,), got shape {f.shape}")
        out_dtype = _out_dtype(o.dtype, h.dtype, f.dtype, self._dtype)
        for name, value in (("headings", h), ("offsets", f)):
            if value.dtype.kind not in "iuf":
                raise TypeError(f"{name} must hold real numbers, got dtype {value.dtype}")
            if not np.isfinite(value).all():
                raise ValueError(f"{name} must be finite, got non-finite values")
        N, R = len(h), len(f)
        if N == 0 or R == 0:
            return np.full((N, R), self.max_range, dtype=out_dtype)
        h = h.astype(np.float64, copy=False)
        fan = self._fan_table(f.astype(np.float64, copy=False))
        ch, sh = np.cos(h)[:, None], np.sin(h)[:, None]
        cs, sn = ch * fan["cos"] - sh * fan["sin"], sh * fan["cos"] + ch * fan["sin"]
        # the headings in [-pi, pi], from the very cos and sin the rays' directions use
        best = self._cast_blocks(o.astype(np.float64, copy=False), cs, sn,
                                 heading=np.arctan2(sh[:, 0], ch[:, 0]), fan=fan)
        return best if out_dtype == np.float64 else best.astype(out_dtype)

    def _fan_table(self, f):
        """The sorted table of a fan's offsets ``f`` (R,) and a lookup grid into it (cached).

        The offsets, wrapped to [-pi, pi] (by ``arctan2`` of their sine and cosine, so
        that even huge values wrap exactly as their directions do), appear five times (shifted by -4 pi ... 4 pi),
        so any interval within [-5 pi, 5 pi] finds every ray it covers; ``ray_of`` is
        each entry's ray. Instead of a binary search, an interval's ends are looked up
        in a grid of ``_FAN_BIN`` wide bins over [-2 pi, 4 pi]: ``first[b]`` counts the
        entries below bin ``b - 1``, ``last[b]`` those up to bin ``b + 2``. That takes in
        a few entries just outside the interval (the exact test rejects them), never
        drops one, and is immune to rounding in the bin number.
        """
        key = f.tobytes()
        fan = self._fan_tables.get(key)
        if fan is None:
            wrapped = np.arctan2(np.sin(f), np.cos(f))
            order = np.argsort(wrapped)
            table = np.concatenate([wrapped[order] + j * _TWO_PI for j in (-2, -1, 0, 1, 2)])
            base = -_TWO_PI - 16 * _FAN_BIN
            bins = np.arange(int(3 * _TWO_PI / _FAN_BIN) + 32)
            fan = {"cos": np.cos(f), "sin": np.sin(f), "ray_of": np.tile(order, 5),
                   "base": base, "last_bin": len(bins) - 1,
                   "first": np.searchsorted(table, base + (bins - 1) * _FAN_BIN, side="left"),
                   "last": np.searchsorted(table, base + (bins + 2) * _FAN_BIN, side="right")}
            if len(self._fan_tables) >= 8:
                self._fan_tables.clear()
            self._fan_tables[key] = fan
        return fan

    def _cast_blocks(self, o, cs, sn, heading=None, fan=None):
        """Nearest hits (N, R) float64 of N origins' rays ``cs, sn`` (N, R), in blocks of cars.

        To find which rays point at a shape, the rays' angles are sorted: per car from
        ``cs, sn``, or for a fan given as the cars' ``heading`` (N,) in [-pi, pi] and the
        ``fan`` table of :meth:`_fan_table`.
        """
        N, R = cs.shape
        cells = self._cells(o)
        best = np.empty((N, R))
        widest = int(self._ray_seg_n[cells].max()) + int(self._ray_circ_n[cells].max())
        span = max(1, _CHUNK // (R * widest + 1))       # bounds the (car, shape, ray) triples
        for first in range(0, N, span):
            b = slice(first, first + span)
            rays = self._angle_table(cs[b], sn[b]) if fan is None else (heading[b], fan)
            best[b] = self._cast_sparse(o[b], cells[b], cs[b], sn[b], *rays)
        return best

    @staticmethod
    def _angle_table(cs, sn):
        """Every car's ray angles sorted, in one sorted table: (None, {table, ray_of}).

        Car ``i``'s angles, ``arctan2`` of its rays' directions ``sn, cs`` (N, R) (so in
        [-pi, pi], and exactly where those directions point, however large the angles
        given), appear three times (minus 2 pi, as they are, plus 2 pi), shifted by
        ``_ROW_STRIDE * i`` so that the cars' stretches do not overlap; ``ray_of`` holds
        the flat index ``i * R + r`` of each entry. The ray of a non-finite angle is
        filed at 0: its NaN direction never hits anything.
        """
        N, R = cs.shape
        w = np.arctan2(sn, cs)
        w[np.isnan(w)] = 0.0
        order = np.argsort(w, axis=1)
        s = np.take_along_axis(w, order, axis=1)
        table = np.concatenate([s - _TWO_PI, s, s + _TWO_PI], axis=1)
        table += _ROW_STRIDE * np.arange(N)[:, None]
        ray_of = np.tile(order + R * np.arange(N)[:, None], 3)
        return None, {"table": table.ravel(), "ray_of": ray_of.ravel()}

    def _cast_sparse(self, o, cells, cs, sn, heading, rays):
        """Nearest hits (N, R) float64, testing each segment only against the rays aimed at it.

        Args: origins ``o`` (N, 2), grid ``cells`` (N,), ray directions ``cs, sn`` (N, R);
        ``heading`` and ``rays`` say where the rays point (see :meth:`_aimed`).

        The exact test of ``_nearest`` runs on the (origin, segment, ray) triples of
        :meth:`_aimed` only: ``1 / t = (d x e) / (w x e)``, and ``0 <= u <= 1`` iff
        ``w x d`` and ``d x e - w x d`` share a sign; the largest ``1 / t >= 0`` per ray
        is the nearest hit. Pairs whose origin lies on the segment's line (``w x e`` ~ 0)
        and zero-length segments take the all-pairs formula on all the car's rays;
        circles, few, take it too.
        """
        N, R = cs.shape
        best = np.full((N, R), self.max_range)
        ox, oy = o[:, 0].copy(), o[:, 1].copy()
        car, sid, ax, ay, on_line, pair, ray = self._aimed(ox, oy, cells, heading, rays, R)
        if len(ray):
            ex, ey = self._seg_ex[sid], self._seg_ey[sid]
            inv = 1.0 / np.where(on_line, 1.0, ax * ey - ay * ex)      # 1 / (w x e)
            dx, dy = cs.ravel()[ray], sn.ravel()[ray]
            ex, ey, ax, ay = ex[pair], ey[pair], ax[pair], ay[pair]
            d_x_e = dx * ey - dy * ex
            w_x_d = ax * dy - ay * dx
            hit = w_x_d * (d_x_e - w_x_d) >= 0
            inv_t = np.where(hit, d_x_e * inv[pair], 0.0)
            inv_max = np.zeros(N * R)
            np.maximum.at(inv_max, ray, inv_t)
            with np.errstate(divide="ignore"):
                np.minimum(1.0 / inv_max.reshape(N, R), best, out=best)
        if on_line.any():
            j = np.flatnonzero(on_line)
            c = car[j]
            x1, y1, x2, y2 = (col[:, None] for col in self.segments[sid[j]].T)
            _minimum_rows_at(best, c, _pair_segment_distances(o[c, :1], o[c, 1:], cs[c], sn[c],
                                                              x1, y1, x2, y2))
        car, cid = self._pairs(self._ray_circ, self._ray_circ_n, cells)
        if len(cid):
            cx, cy, r = self.circles[cid].T
            far = np.hypot(cx - ox[car], cy - oy[car]) - r > self.max_range * (1 + 1e-9) + 1e-9
            car, cid = car[~far], cid[~far]
            # circles of shape (1, K, 3): _circle_distances' circles.T gives cx of shape (K, 1)
            near = _circle_distances(o[car, :1], o[car, 1:], cs[car], sn[car],
                                     self.circles[cid][None])
            _minimum_rows_at(best, car, near)
        return best

    def _aimed(self, ox, oy, cells, heading, rays, R):
        """The (origin, segment) pairs of the origins' cells, and which rays aim at each.

        Args: origins ``ox, oy`` (N,), grid ``cells`` (N,); for a fan, the cars'
        ``heading`` (N,) in [-pi, pi] and the ``rays`` of :meth:`_fan_table`, shared by
        all cars; otherwise ``heading`` None and the per-car ``rays`` of
        :meth:`_angle_table`; R rays per car.

        Returns ``(car, sid, ax, ay, on_line, pair, ray)``: per pair its origin, its
        segment, ``A - p`` and whether ``p`` lies on the segment's line (``w x e`` ~ 0;
        such pairs get no triples); per triple its pair and its flat ray ``car * R + r``.

        Seen from ``p``, a segment covers the angles between those of ``A - p`` and
        ``B - p`` (the shorter way round); only rays inside that interval can hit it.
        Two ``arctan2`` and a search of the sorted ray angles give the rays inside the
        interval widened by ``_ANGLE_MARGIN`` on each side, so rounding cannot drop a
        hit. Pairs whose angles are ill-conditioned (``p`` within ~1e-9 relative of the
        segment's line, or within 1e-7 of the scene's size from an end) take every ray.
        In the World that is about 30 triples per car instead of 17 rays x ~16 segments.
        """
        N = len(ox)
        n = self._ray_seg_n[cells]
        car = np.repeat(np.arange(N), n)
        sid = self._ray_seg_flat[np.arange(len(car)) + np.repeat(self._ray_seg_first[cells]
                                                                 - (np.cumsum(n) - n), n)]
        px, py = ox[car], oy[car]
        ax, ay = self._seg_x1[sid] - px, self._seg_y1[sid] - py     # A - p
        bx, by = self._seg_x2[sid] - px, self._seg_y2[sid] - py     # B - p
        # the interval [lo, lo + arc] of angles (arc <= pi) the segment covers
        angle_a, angle_b = np.arctan2(ay, ax), np.arctan2(by, bx)
        cross = ax * by - ay * bx
        ccw = cross >= 0
        lo = np.where(ccw, angle_a, angle_b)
        arc = np.where(ccw, angle_b, angle_a) - lo                  # in [-2 pi, 2 pi]
        arc += np.where(arc < 0, _TWO_PI, 0.0)
        np.minimum(arc, math.pi, out=arc)             # only the ill-conditioned exceed pi
        if heading is not None:
            lo -= heading[car]                        # in [-2 pi, 2 pi]
        na2, nb2 = ax * ax + ay * ay, bx * bx + by * by
        size = 1e-7 * (np.abs(ox) + np.abs(oy) + self._extent + 1.0)
        size2 = (size * size)[car]
        every = (cross * cross <= 1e-18 * na2 * nb2) | (na2 <= size2) | (nb2 <= size2)
        margin = _ANGLE_MARGIN + 1e-15 * _ROW_STRIDE * N
        first = np.where(every, -math.pi, lo) - margin
        last = np.where(every, math.pi, lo + arc) + margin
        if heading is None:                           # one table, each car's stretch apart
            first += _ROW_STRIDE * car
            last += _ROW_STRIDE * car
            k0 = np.searchsorted(rays["table"], first, side="left")
            count = np.searchsorted(rays["table"], last, side="right") - k0
        else:                                         # the fan's lookup grid
            b0 = ((first - rays["base"]) * (1.0 / _FAN_BIN)).astype(np.intp)
            b1 = ((last - rays["base"]) * (1.0 / _FAN_BIN)).astype(np.intp)
            k0 = rays["first"][b0]
            count = rays["last"][np.minimum(b1, rays["last_bin"])] - k0
        ex, ey = self._seg_ex[sid], self._seg_ey[sid]
        on_line = np.abs(ax * ey - ay * ex) <= 1e-150 * (np.abs(ex) + np.abs(ey))
        count[on_line] = 0
        pair = np.repeat(np.arange(len(sid)), count)
        ray = rays["ray_of"][np.arange(len(pair)) + np.repeat(k0 - (np.cumsum(count) - count),
                                                              count)]
        if heading is not None:
            ray += R * car[pair]
        return car, sid, ax, ay, on_line, pair, ray

    def _nearest(self, values, seg_ids, ws, wc, o, a):
        """Nearest hit per ray from the (4 Ws + 2 Wc, N, R) quantities: (N, R) float64.

        Candidate columns run along axis 0, so each quantity below is one contiguous
        (Ws, N, R) block and every elementwise step is a single long loop.
        """
        N, R = values.shape[1], values.shape[2]
        if ws:
            seg = values[:4 * ws].reshape(4, ws, N, R)
            denom, num_t, num_u, rest = seg
            if N == 1:                                # cheap check on a small array
                parallel = np.count_nonzero(denom) < denom.size
                if parallel:
                    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                        t = num_t / denom           # nan/inf where parallel: no hit below
                else:
                    t = num_t / denom
            else:                                     # let the FPU flag a zero denominator
                flags = []
                with np.errstate(divide="call", invalid="call", over="ignore", call=lambda *_: flags.append(1)):
                    t = num_t / denom
                parallel = bool(flags)
            # 0 <= u <= 1 iff w x d and d x e - w x d share a sign (then d x e, their sum,
            # does too): one product instead of two divisions
            ok = np.minimum(num_u * rest, t) >= 0
            best = np.minimum.reduce(np.where(ok, t, np.inf), axis=0, initial=self.max_range)
            if parallel:
                self._add_collinear(best, seg, seg_ids, o, a)
        else:
            best = np.full((N, R), self.max_range)
        if wc:
            b = values[4 * ws:4 * ws + wc]
            g = values[4 * ws + wc:]
            disc = b * b - g
            root = np.sqrt(np.maximum(disc, 0.0))
            ok = np.minimum(disc, b + root) >= 0     # real roots, the far one ahead
            near = np.minimum.reduce(np.where(ok, b - root, np.inf), axis=0,
                                     initial=self.max_range)
            np.minimum(best, near, out=best)
            np.maximum(best, 0.0, out=best)          # a ray starting inside a circle reads 0
        return best

    def _add_collinear(self, best, seg, seg_ids, o, a):
        """Fold in the segments lying on a ray's own line (rare: exact zeros only)."""
        j, n, r = np.nonzero((seg[0] == 0) & (seg[1] == 0) & (seg[2] == 0))
        if len(n):
            ax, ay, bx, by = self.segments[seg_ids[n, j]].T
            o64 = np.asarray(o, dtype=np.float64)
            ang = np.asarray(a, dtype=np.float64)[n, r]
            dist = _collinear_distance(o64[n, 0], o64[n, 1], np.cos(ang), np.sin(ang),
                                       ax, ay, bx, by)
            np.minimum.at(best, (n, r), dist)

    # --- boxes --------------------------------------------------------------------
    def collide_boxes(self, centers, headings, length, width):
        """The largest ``kind`` among the shapes each oriented rectangle overlaps.

        Args:
            centers: (N, 2) rectangle centres, metres.
            headings: (N,) directions of the long side, radians.
            length: extent along the heading; width: extent across it (metres).

        Returns:
            int64 (N,): the largest kind of a touched shape, -1 where none. A segment
            touches when it crosses the rectangle or lies inside it; a circle when its
            disc overlaps the rectangle (touching boundaries count).

        In the box frame (x along the heading), with a segment's midpoint ``m`` and
        vector ``d`` there, the separating-axis theorem says they overlap iff
        ``|mx| <= L/2 + |dx|/2``, ``|my| <= W/2 + |dy|/2`` and
        ``|d x m| <= L/2 |dy| + W/2 |dx|`` (the segment's normal axis). A circle
        overlaps iff its centre is within ``r`` of the box:
        ``|max(|c| - (L/2, W/2), 0)| <= r``. Box-frame coordinates are linear in the
        per-box basis ``(cos h, sin h, X . u, X x u, Xx, Xy, 1)`` (X the centre,
        u = (cos h, sin h)), so one matrix product gives them for all candidates.
        """
        c, h = _poses_arrays("centers", centers, headings)
        table = self._box_cache.get((length, width)) or self._box_table(length, width)
        if c.shape[0] == 0:
            return np.zeros(0, dtype=np.int64)
        if c.shape[0] == 1:
            ((x, y),), hh = c.tolist(), float(h[0])
            if not math.isfinite(hh):
                raise ValueError(f"headings must be finite, got {hh}")
            cell = 0 if table["one_list"] else self._cell_of_point(x, y)
            block = table["blocks"].get(cell) or self._box_block(table, cell)
            ws, wc, seg_kind, circ_kind, k, r2 = block
            cs, sn = math.cos(hh), math.sin(hh)
            local = np.array([cs, sn, x * cs + y * sn, x * sn - y * cs, x, y, 1.0]) @ k
            result = -1
            if ws:
                feats = np.abs(local[:5 * ws].reshape(ws, 5))
                hit = ((feats @ table["test"]) <= table["limit"]).all(axis=1)
                result = int(np.maximum.reduce(seg_kind, where=hit, initial=-1))
            if wc:
                gap = np.maximum(np.abs(local[5 * ws:].reshape(wc, 2)) - table["half"], 0.0)
                hit = (gap * gap).sum(axis=1) <= r2
                result = max(result, int(np.maximum.reduce(circ_kind, where=hit, initial=-1)))
            return np.array([result], dtype=np.int64)
        return self._collide_batched(table, c.astype(np.float64, copy=False),
                                     h.astype(np.float64, copy=False))

    def _collide_batched(self, table, c, h):
        """collide_boxes for N > 1 boxes: centres (N, 2), headings (N,) float64."""
        if not np.isfinite(h).all():
            raise ValueError("headings must be finite, got non-finite values")
        N = c.shape[0]
        cells = np.zeros(N, np.intp) if table["one_list"] else self._cells(c)
        cs, sn = np.cos(h), np.sin(h)
        basis = np.empty((N, 7, 1))
        basis[:, 0, 0], basis[:, 1, 0] = cs, sn
        basis[:, 2, 0] = c[:, 0] * cs + c[:, 1] * sn
        basis[:, 3, 0] = c[:, 0] * sn - c[:, 1] * cs
        basis[:, 4:6, 0] = c
        basis[:, 6, 0] = 1.0
        result = np.full(N, -1, dtype=np.int64)
        # most boxes touch few or no candidates: test a flat list of (box, shape) pairs
        box, sid = self._pairs(table["seg"], table["seg_n"], cells)
        if len(sid):
            # (|mx|, |my|, |dx|, |dy|, |d x m|) @ test <= limit on all three axes
            feats = np.abs(self._box_q_seg[sid] @ basis[box])[..., 0]
            hit = ((feats @ table["test"]) <= table["limit"]).all(axis=1)
            np.maximum.at(result, box[hit], self.segment_kind[sid[hit]])
        box, cid = self._pairs(table["circ"], table["circ_n"], cells)
        if len(cid):
            local = (self._box_q_circ[cid] @ basis[box])[..., 0]
            gap = np.maximum(np.abs(local) - table["half"], 0.0)   # centre to box, per axis
            hit = (gap * gap).sum(axis=1) <= self._box_r2[cid]
            np.maximum.at(result, box[hit], self.circle_kind[cid[hit]])
        return result

    @staticmethod
    def _pairs(lists, counts, cells):
        """Flat (query, shape) index pairs for the padded per-cell ``lists`` of ``cells``."""
        n = counts[cells]
        w = int(n.max())
        if w == 0:
            return n[:0], n[:0]
        real = np.arange(w) < n[:, None]              # rows list their shapes first
        return np.nonzero(real)[0], lists[cells, :w][real]

    def _box_table(self, length, width):
        """Candidate tables and test matrices for one box size (cached by size)."""
        hl, hw = float(length) / 2, float(width) / 2
        if not (math.isfinite(hl) and math.isfinite(hw) and hl >= 0 and hw >= 0):
            raise ValueError(f"length and width must be finite and >= 0, got {length!r}, {width!r}")
        if not hasattr(self, "_box_q_seg"):
            self._box_q_seg, self._box_q_circ, self._box_r2 = self._box_coefficients()
        radius = math.hypot(hl, hw)
        S, C = len(self.segments), len(self.circles)
        if radius <= self._pad - self._half_diag:
            # then a box outside the grid is > its radius from every shape: clipping is safe
            reach = (radius + self._half_diag) * (1 + 1e-9) + 1e-9
            seg, seg_n, circ, circ_n = _near_lists(self._centres, self.segments, self.circles,
                                                   reach)
            one_list = False
        else:                                     # huge box: one list holding every shape
            seg, seg_n = np.arange(S, dtype=np.intp)[None], np.array([S])
            circ, circ_n = np.arange(C, dtype=np.intp)[None], np.array([C])
            one_list = True
        table = {
            "seg": seg, "seg_n": seg_n, "circ": circ, "circ_n": circ_n, "one_list": one_list,
            "test": np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-0.5, 0.0, -hw],
                              [0.0, -0.5, -hl], [0.0, 0.0, 1.0]]),
            "limit": np.array([hl, hw, 0.0]), "half": np.array([hl, hw]), "blocks": {},
        }
        if len(self._box_cache) < 8:              # the World uses one or two car sizes
            self._box_cache[(length, width)] = table
        return table

    def _box_block(self, table, cell):
        """One cell's exact lists for a one-box query: (Ws, Wc, kinds, kinds, K, r^2)."""
        ws, wc = int(table["seg_n"][cell]), int(table["circ_n"][cell])
        sid, cid = table["seg"][cell, :ws], table["circ"][cell, :wc]
        k = np.concatenate([self._box_q_seg[sid].reshape(5 * ws, 7),
                            self._box_q_circ[cid].reshape(2 * wc, 7)]).T
        block = (ws, wc, self.segment_kind[sid], self.circle_kind[cid],
                 np.ascontiguousarray(k), self._box_r2[cid])
        if len(table["blocks"]) >= _CACHED_CELLS:
            table["blocks"].clear()
        table["blocks"][cell] = block
        return block

    def _box_coefficients(self):
        """Box-frame coordinate coefficients per segment (S, 5, 7), circle (C, 2, 7); r^2.

        Basis (cos h, sin h, X . u, X x u, Xx, Xy, 1) with u = (cos h, sin h), X the box
        centre: e.g. the box-frame x of point m is (m - X) . u = mx cos h + my sin h - X . u.
        """
        ax, ay, bx, by = self.segments.T
        mx, my, dx, dy = (ax + bx) / 2, (ay + by) / 2, bx - ax, by - ay
        S = len(mx)
        q = np.zeros((S, 5, 7))
        q[:, 0, 0], q[:, 0, 1], q[:, 0, 2] = mx, my, -1.0         # box-frame midpoint x
        q[:, 1, 0], q[:, 1, 1], q[:, 1, 3] = my, -mx, 1.0         # box-frame midpoint y
        q[:, 2, 0], q[:, 2, 1] = dx, dy                           # box-frame d
        q[:, 3, 0], q[:, 3, 1] = dy, -dx
        q[:, 4, 4], q[:, 4, 5], q[:, 4, 6] = dy, -dx, dx * my - dy * mx      # d x (m - X)
        cx, cy, r = self.circles.T
        qc = np.zeros((len(cx), 2, 7))
        qc[:, 0, 0], qc[:, 0, 1], qc[:, 0, 2] = cx, cy, -1.0      # box-frame centre x
        qc[:, 1, 0], qc[:, 1, 1], qc[:, 1, 3] = cy, -cx, 1.0      # box-frame centre y
        return q, qc, r * r
