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
  path; see its docstring for the culling and the matmul trick that keeps it fast.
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


_SENTINEL_DIRECTION = (1.0, 0.7390851332151607)  # any direction; its NaN start makes it miss
_CACHED_CELLS = 4096                              # per-cell blocks kept for one-car queries
_GROUP_MIN = 16                                   # batched casts: groups of >= 16 cars
_MIN_SPREAD_COS = 1e-3                            # cull behind only if all rays within ~89.9 deg
_MAX_CELLS = 2_000_000                            # grid size limit (memory, build time)
_CHUNK = 4_000_000                                # values per batched step (~32 MB float64)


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
    cell's list; batched queries pad the lists to one width with *sentinel* shapes
    (NaN start points, so every comparison fails: they never hit).

    Folding the maths into matrix products. Each quantity of the ray tests is
    bilinear in ``V = (cos a, sin a, 1)`` (per ray) and, for a fixed shape, in
    ``P = (1, px, py, px^2 + py^2)`` (per origin); for example
    ``w x e = (Ax - px) ey - (Ay - py) ex = (A x e) - ey px + ex py``. So the scene
    stores, per shape, the 3x4 matrices ``Q`` with ``value = V^T Q P`` of
    ``d x e``, ``w x e``, ``w x d``, ``d x e - w x d`` (segments) and ``b``, ``g``
    (circles). A one-origin query is then two matrix products, ``(Q_cell P) V``, over
    the cell's cached block; a batched query computes ``Q P`` per origin from the
    shapes' coordinates and does one batched product with ``V``. The ray hits
    where ``t = (w x e) / (d x e) >= 0`` and ``(w x d) (d x e - w x d) >= 0``, which
    says ``0 <= u <= 1`` without a division.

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
        # segment coordinates (A, B - A) for the batched path; the last row is the sentinel
        ax, ay, bx, by = segs.T
        self._seg_raw = np.vstack([np.stack([ax, ay, bx - ax, by - ay], axis=1),
                                   [(np.nan, np.nan) + _SENTINEL_DIRECTION]])
        self._q_seg, self._q_circ = self._ray_coefficients(segs, circs)
        listed = np.arange(self._ray_seg.shape[1]) < self._ray_seg_n[:, None]
        self._ray_seg_flat = self._ray_seg[listed]           # the lists end to end
        self._ray_seg_first = np.cumsum(self._ray_seg_n) - self._ray_seg_n
        self._seg_x1, self._seg_y1, self._seg_x2, self._seg_y2 = (
            np.ascontiguousarray(col) for col in segs.T)
        self._extent = float(np.abs(corners).max(initial=0.0))
        self._ray_blocks = {}
        self._v_rows = {}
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
            o64 = o.astype(np.float64, copy=False)
            a64 = a.astype(np.float64, copy=False)
            cells = self._cells(o64)
            best = np.empty((N, R))
            widest = int(self._ray_seg_n[cells].max()) + int(self._ray_circ_n[cells].max())
            span = max(1, _CHUNK // (16 * widest + 1))     # origins per culling pass
            for first in range(0, N, span):
                block = slice(first, first + span)
                self._cast_many(o64[block], a64[block], cells[block], best[block])
        if o.dtype != np.float64 or a.dtype != np.float64 or self._dtype != np.float64:
            return best.astype(_out_dtype(o.dtype, a.dtype, self._dtype))
        return best

    @staticmethod
    def _groups(counts):
        """Split queries into groups of similar candidate counts (a list of index arrays).

        Group edges sit where the sorted count passes 8, 16, 32, ... (x2 steps),
        moved so that no group has fewer than ``_GROUP_MIN`` queries.
        """
        order = np.argsort(counts, kind="stable")
        steps = 8.0 * 2.0 ** np.arange(16)
        edges, last = [], 0
        for edge in np.searchsorted(counts[order], steps, side="right").tolist():
            if edge - last >= _GROUP_MIN and len(order) - edge >= _GROUP_MIN:
                edges.append(edge)
                last = edge
        return np.split(order, edges)

    def _cast_many(self, o, a, cells, out):
        """Write into ``out`` (N, R) the nearest hits of the rays from N origins (float64)."""
        N, R = a.shape
        with np.errstate(invalid="ignore"):      # non-finite angles: NaN, they read max_range
            cs, sn = np.cos(a), np.sin(a)
        if N >= 2 * _GROUP_MIN:
            seg_ids, seg_n, circ_car, circ_id = self._reachable(o, cs, sn, cells)
        else:                     # a few cars: culling would cost more than it saves
            seg_n = self._ray_seg_n[cells]
            seg_ids = self._ray_seg[cells, :seg_n.max()]
            circ_car, circ_id = self._pairs(self._ray_circ, self._ray_circ_n, cells)
        # cars near many shapes need wide candidate rows, the others do not: sort by
        # candidate count and pad each group only to its own widest row; split big
        # groups so that the temporaries stay near _CHUNK values
        parts = self._groups(seg_n) if N >= 2 * _GROUP_MIN else [np.arange(N)]
        for part in parts:
            step = max(1, _CHUNK // int(3 * seg_n[part].max() * R + 1))
            for start in range(0, len(part), step):
                rows = part[start:start + step]
                out[rows] = self._cast_batched(o[rows], cs[rows], sn[rows],
                                               seg_ids[rows, :seg_n[rows].max()])
        if len(circ_id):          # few (origin, circle) pairs: the all-pairs formula on each
            # circles of shape (1, K, 3): _circle_distances' circles.T gives cx of shape (K, 1)
            near = _circle_distances(o[circ_car, :1], o[circ_car, 1:], cs[circ_car], sn[circ_car],
                                     self.circles[circ_id][None])
            np.minimum.at(out, circ_car, near)

    def _reachable(self, o, cs, sn, cells):
        """Per origin, the candidates of its cell that its own rays can reach.

        Args: origins ``o`` (N, 2), ray directions ``cs, sn`` (N, R) = cos, sin of the
        angles, grid ``cells`` (N,). Returns ``(seg_ids (N, Ws), seg_n (N,), circ_car
        (K,), circ_id (K,))``: per origin its segments, listed first and padded with the
        sentinel S, and the (origin, circle) pairs.

        A cell's list holds every shape within ``max_range + half-diagonal`` of the cell
        centre, all around it. With ``u`` the mean of the rays' unit vectors, when every
        ray is within 90 degrees of ``u`` (``d . u > 0``), no point ``o + t d`` of a ray
        has ``(q - o) . u < 0``; that open half-plane is convex, so a segment with both
        ends in it, or a circle with ``(c - o) . u < -r``, is missed by every ray. The
        test keeps a 1e-9 relative margin and culls nothing for an origin whose rays
        spread over ~90 degrees or more (or are not finite). Circles farther than
        ``max_range`` from the origin itself are dropped too.
        """
        ux, uy = cs.sum(axis=1), sn.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            norm = np.hypot(ux, uy)
            ux, uy = ux / norm, uy / norm
            spread = (cs * ux[:, None] + sn * uy[:, None]).min(axis=1)   # cos of widest angle
        cull = spread > _MIN_SPREAD_COS                                   # False for NaN
        ux, uy = np.where(cull, ux, 0.0), np.where(cull, uy, 0.0)      # u = 0: culls nothing
        N = len(o)

        # flat (origin, segment) pairs from the cells' lists, stored end to end
        n = self._ray_seg_n[cells]
        car = np.repeat(np.arange(N), n)
        sid = self._ray_seg_flat[np.arange(len(car)) + np.repeat(self._ray_seg_first[cells]
                                                                 - (np.cumsum(n) - n), n)]
        if len(sid):
            # behind: max(A . u, B . u) < o . u by more than 1e-9 of the coordinates' size
            slack = 1e-9 * (np.abs(o[:, 0]) + np.abs(o[:, 1]) + self._extent + 4 * self._pad)
            limit = (o[:, 0] * ux + o[:, 1] * uy - slack)[car]
            cux, cuy = ux[car], uy[car]
            ends = np.maximum(self._seg_x1[sid] * cux + self._seg_y1[sid] * cuy,
                              self._seg_x2[sid] * cux + self._seg_y2[sid] * cuy)
            keep = ~(ends < limit)
            car, sid = car[keep], sid[keep]
        counts = np.bincount(car, minlength=N)
        seg_ids = np.full((N, int(counts.max(initial=0))), len(self.segments), dtype=np.intp)
        if len(sid):                  # each origin's survivors to the front of its row
            seg_ids[car, np.arange(len(car)) - (np.cumsum(counts) - counts)[car]] = sid

        car, cid = self._pairs(self._ray_circ, self._ray_circ_n, cells)
        if len(cid):
            cx, cy, r = self.circles[cid].T
            fx, fy = cx - o[car, 0], cy - o[car, 1]              # c - o
            behind = fx * ux[car] + fy * uy[car] < -r - 1e-9 * (np.abs(fx) + np.abs(fy) + r)
            far = np.hypot(fx, fy) - r > self.max_range * (1 + 1e-9) + 1e-9
            keep = ~(behind | far)
            car, cid = car[keep], cid[keep]
        return seg_ids, counts, car, cid

    def _cast_batched(self, o, cs, sn, seg_ids):
        """Nearest segment hits (N, R) of the rays from N origins (float64).

        ``cs, sn`` (N, R) are cos and sin of the ray angles; ``seg_ids`` (N, Ws) lists
        each origin's candidate segments, padded with the sentinel.

        As in ``_nearest``, but dividing ``d x e`` by ``w x e`` (per origin and
        segment, before the product) gives ``1 / t`` directly: the nearest hit ahead is
        the largest ``1 / t >= 0``, with no division per ray and candidate. Pairs whose
        origin lies on the segment's line (``w x e`` ~ 0: the reading is 0, or the
        collinear case) and zero-length segments take the all-pairs formula instead.
        """
        N, R = cs.shape
        ws = seg_ids.shape[1]
        if ws == 0:
            return np.full((N, R), self.max_range)
        px, py = o[:, 0, None], o[:, 1, None]
        ax, ay, ex, ey = self._seg_raw[seg_ids].transpose(2, 0, 1)
        wx, wy = ax - px, ay - py                     # w = A - p, (N, Ws)
        num_t = wx * ey - wy * ex                     # w x e
        on_line = np.abs(num_t) <= 1e-150 * (np.abs(ex) + np.abs(ey))
        inv = 1.0 / np.where(on_line, 1.0, num_t)
        m = np.empty((N, 2, 3, ws))                   # Q P per origin: what (cos, sin) multiplies
        m[:, 0, 0], m[:, 1, 0] = ey * inv, -ex * inv  # (d x e) / (w x e) = 1 / t
        m[:, 0, 1], m[:, 1, 1] = -wy, wx              # w x d
        m[:, 0, 2], m[:, 1, 2] = ey + wy, -ex - wx    # d x e - w x d
        on_line_any = bool(on_line.any())
        if on_line_any:
            m[:, 0, 2][on_line] = np.nan              # NaN: never a hit here
        v = np.empty((N, 2, R))
        v[:, 0], v[:, 1] = cs, sn
        # the products land in a (columns, N, R) array: every later step then runs over
        # one long contiguous block instead of N short runs
        values = np.empty((3 * ws, N, R))
        np.matmul(m.reshape(N, 2, 3 * ws).transpose(0, 2, 1), v, out=values.transpose(1, 0, 2))
        inv_t, num_u, rest = values.reshape(3, ws, N, R)
        # 0 <= u <= 1 iff w x d and d x e - w x d share a sign (the sentinel's NaN fails)
        np.multiply(num_u, rest, out=num_u)
        inv_max = np.maximum.reduce(np.where(num_u >= 0, inv_t, 0.0), axis=0, initial=0.0)
        with np.errstate(divide="ignore"):
            best = np.minimum(1.0 / inv_max, self.max_range)
        if on_line_any:
            n, j = np.nonzero(on_line)
            x1, y1, x2, y2 = (col[:, None] for col in self.segments[seg_ids[n, j]].T)
            np.minimum.at(best, n, _pair_segment_distances(px[n], py[n], cs[n], sn[n],
                                                           x1, y1, x2, y2))
        return best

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
        c = np.asarray(centers)
        h = np.asarray(headings)
        if c.ndim != 2 or c.shape[1] != 2:
            raise ValueError(f"centers must have shape (N, 2), got shape {c.shape}")
        if h.shape != (c.shape[0],):
            raise ValueError(f"headings must have shape (N,) = ({c.shape[0]},) to match "
                             f"centers, got shape {h.shape}")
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
