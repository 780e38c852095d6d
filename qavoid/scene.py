"""The grid-indexed Scene: fast repeated ray casts (and box collisions) on a static scene.

:func:`qavoid.geometry.cast_rays_allpairs` tests every ray against every shape; a
:class:`Scene` indexes its shapes once on a uniform grid so that each query tests only
what a ray from there can reach, and answers the same (to rounding). The World builds one
per town and queries it every step. numpy only.
"""

import math
from typing import NamedTuple

import numpy as np

from qavoid.boxes import _BoxCollisions
from qavoid.geometry import (_CACHED_CELLS, _REACH_SLOP, _check_max_range, _circle_distances,
                             _collinear_distance, _minimum_rows_at, _near_lists, _out_dtype,
                             _segment_distances, _pairs, _poses_arrays, _rays_arrays,
                             _shapes_array)

__all__ = ["Scene"]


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

# The grid's size limit: a cell list is (cells x widest list) ints, so ~2 million cells keep
# a scene's index within some tens of MB and its build under a second.
_MAX_CELLS = 2_000_000
# Many-car casts run in blocks of cars of at most this many (car, shape, ray) candidates, so
# the temporary arrays stay ~100 MB whatever the number of cars.
_CHUNK = 1_000_000
_TWO_PI = 2 * math.pi
# Radians added to each side of the angles a segment covers: arctan2 and the sums around
# it are correct to ~1e-15 rad, so 1e-7 is far more than rounding can move an end, and
# costs only a ray or two that the exact test then rejects.
_ANGLE_MARGIN = 1e-7
# Each car's ray angles are filed in one shared sorted table, car i's three copies (angles
# in [-pi, pi] minus 2 pi, as they are, plus 2 pi: together [-3 pi, 3 pi], a span of 6 pi)
# shifted by i * _ROW_STRIDE. Any stride > 6 pi keeps the cars' stretches apart; 20 is a
# round number above 6 pi = 18.85. (Shifted values lose ~1e-15 * 20 i of precision, which
# _aimed adds to the margin.)
_ROW_STRIDE = 20.0
# Radians: the width of a fan's lookup-grid bins (see _fan_table). Smaller bins take in fewer
# rays just outside an interval, at 6 pi / _FAN_BIN (~19,000) table entries per fan.
_FAN_BIN = 1e-3
# A pair (origin, segment) is ill-conditioned for arctan2 when the origin lies on the
# segment's line to within sqrt(1e-18) = 1e-9 of |A - p| |B - p| (the cross product is the
# sine of the angle between them times those lengths), or within 1e-7 of the scene's size
# of an end: then the pair takes every ray instead of the aimed ones.
_LINE_SINE2 = 1e-18
_END_NEAR = 1e-7
# |w x e| <= 1e-150 |e| (|e| measured as |ex| + |ey|): the origin's distance from the
# segment's line is below ~1e-150 m, in practice an exact zero of w x e. Then 1 / (w x e)
# would overflow, so such pairs skip the aimed test and take the all-pairs formula, which
# handles a ray along the segment's own line.
_ON_LINE = 1e-150


class _Aimed(NamedTuple):
    """The (origin, segment) pairs of the origins' cells and the rays aimed at each.

    Per pair (P,): ``car`` its origin, ``sid`` its segment, ``ax, ay`` = ``w = A - p``,
    ``ex, ey`` = ``e = B - A``, ``w_x_e`` and ``on_line`` (``p`` on the segment's line:
    such pairs get no triples). Per (origin, segment, ray) triple (T,): ``pair`` its pair,
    ``ray`` its flat ray ``car * R + r``.
    """

    car: np.ndarray
    sid: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    ex: np.ndarray
    ey: np.ndarray
    w_x_e: np.ndarray
    on_line: np.ndarray
    pair: np.ndarray
    ray: np.ndarray

class Scene(_BoxCollisions):
    """A static scene of segments and circles, indexed once for fast repeated queries.

    Args:
        segments: (S, 4) rows ``x1, y1, x2, y2`` (metres); S may be 0.
        circles: (C, 3) rows ``cx, cy, r``; C may be 0.
        max_range: the ray length (sensor range), metres.
        segment_kind, circle_kind: (S,) and (C,) non-negative ints labelling the shapes
            (the World uses 0 = road border, 1 = obstacle); default all 0.
        cell: grid cell size in metres; default ``max_range / 4``, or coarser for a
            scene so big that the grid would pass ~300 cells a side.
        groups: None, or a list of ``(segment_count, circle_count)``: the shapes come in
            groups in that order (the towns of a World's pool), and the groups lie so far
            apart that no query reaches from one group's shapes to another's (the World puts
            towns ``2 * (max_range + cell)`` apart). The index is then built group by group,
            in time proportional to the shapes of each, and is the same as without groups.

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
                 cell=None, groups=None):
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
        reach = (self.max_range + self._half_diag) * (1 + _REACH_SLOP) + _REACH_SLOP
        self._groups = self._check_groups(groups, len(segs), len(circs))
        (self._ray_seg, self._ray_seg_n,
         self._ray_circ, self._ray_circ_n) = self._near(reach)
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
        self._checked_fans = set()                # offsets (as bytes) known finite, 1-D
        self._box_cache = {}

    @staticmethod
    def _check_groups(groups, n_segments, n_circles):
        """``groups`` as (G, 2) int counts summing to the shapes (None: one group of all)."""
        if groups is None:
            return None
        g = np.asarray(groups, dtype=np.int64).reshape(-1, 2)
        if g.min(initial=0) < 0 or tuple(g.sum(axis=0)) != (n_segments, n_circles):
            raise ValueError(f"groups must be (segment_count, circle_count) pairs summing to the "
                             f"scene's {n_segments} segments and {n_circles} circles, got {groups!r}")
        return g

    def _near(self, reach):
        """Per grid cell, the shapes within ``reach`` of its centre (as :func:`_near_lists`).

        With groups, each group's lists are made from its own shapes for the cells within
        ``reach`` of them (no other cell can list them), then joined: the same lists in the
        same order as one pass over every shape, at a fraction of the cost.
        """
        segs, circs, centres = self.segments, self.circles, self._centres
        if self._groups is None:
            return _near_lists(centres, segs, circs, reach)
        S, C = len(segs), len(circs)
        parts = []
        s0 = c0 = 0
        for ns, nc in self._groups.tolist():
            gs, gc = segs[s0:s0 + ns], circs[c0:c0 + nc]
            pts = np.concatenate([gs.reshape(-1, 2), gc[:, :2] - gc[:, 2:], gc[:, :2] + gc[:, 2:]])
            if len(pts):
                lo, hi = pts.min(axis=0) - reach, pts.max(axis=0) + reach
                rows = np.flatnonzero(np.all((centres >= lo) & (centres <= hi), axis=1))
                seg, _, circ, _ = _near_lists(centres[rows], gs, gc, reach)
                parts.append((rows, np.where(seg == ns, S, seg + s0), np.where(circ == nc, C, circ + c0)))
            s0, c0 = s0 + ns, c0 + nc
        listed = np.zeros(len(centres), dtype=np.int64)
        for rows, _, _ in parts:
            listed[rows] += 1
        if listed.max(initial=0) > 1:
            raise ValueError(f"groups must lie more than 2 x {reach:.1f} m apart: a grid cell "
                             f"reaches the shapes of two of them")
        ws = max((p[1].shape[1] for p in parts), default=0)
        wc = max((p[2].shape[1] for p in parts), default=0)
        seg = np.full((len(centres), ws), S, dtype=np.intp)
        circ = np.full((len(centres), wc), C, dtype=np.intp)
        for rows, sg, cg in parts:
            seg[rows, :sg.shape[1]] = sg
            circ[rows, :cg.shape[1]] = cg
        return seg, (seg != S).sum(axis=1), circ, (circ != C).sum(axis=1)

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
        if N == 1:                 # one car: a cached block, two matrix products
            best = self._cast_one(o, a)
        else:
            a64 = a.astype(np.float64, copy=False)
            with np.errstate(invalid="ignore"):  # non-finite angles: NaN, they read max_range
                cs, sn = np.cos(a64), np.sin(a64)
            best = self._cast_blocks(o.astype(np.float64, copy=False), cs, sn)
        if o.dtype != np.float64 or a.dtype != np.float64 or self._dtype != np.float64:
            return best.astype(_out_dtype(o.dtype, a.dtype, self._dtype))
        return best

    def cast_fan(self, origins, headings, offsets):
        """:meth:`cast` for fans: car ``i``'s ray ``k`` points at ``headings[i] + offsets[k]``.

        Args:
            origins: (N, 2) ray start points (metres), one per car.
            headings: (N,) the cars' headings (radians).
            offsets: (R,) the rays' directions relative to the heading (radians), the
                same for every car (a car's sensors).

        Returns:
            (N, R) distances, as :meth:`cast` returns for the angles
            ``headings[:, None] + offsets[None, :]``: exactly so for one car (N = 1,
            which takes cast's one-origin path on those angles). For many cars the ray
            directions come from the angle-addition formula (``cos(h + f) = cos h cos f
            - sin h sin f``), so they differ from ``cos(h + f)`` in the last bit or two,
            and with them the readings, by about 1e-15 relative.

        Faster than :meth:`cast` for many cars: the directions need no trig per ray,
        and the offsets' sorted table and its lookup grid are built once per fan.
        """
        o, h = _poses_arrays("origins", origins, headings)
        f = np.asarray(offsets)
        if len(h) == 1 and f.ndim == 1 and f.dtype == o.dtype == h.dtype == self._dtype == np.float64 \
                and f.tobytes() in self._checked_fans:
            # one car with offsets already checked (a World's sensors, every step)
            heading = h.item()
            if not math.isfinite(heading):
                raise ValueError(f"headings must be finite, got {heading}")
            return self._cast_one(o, (heading + f)[None])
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
        if f.ndim == 1 and len(self._checked_fans) < 8:
            self._checked_fans.add(f.astype(np.float64).tobytes())
        if N == 1:                 # one car: the angles themselves, cast's one-origin path
            best = self._cast_one(o.astype(np.float64, copy=False), h[:, None] + f[None, :])
            return best if out_dtype == np.float64 else best.astype(out_dtype)
        fan = self._fan_table(f.astype(np.float64, copy=False))
        ch, sh = np.cos(h)[:, None], np.sin(h)[:, None]
        cs, sn = ch * fan["cos"] - sh * fan["sin"], sh * fan["cos"] + ch * fan["sin"]
        # the headings in [-pi, pi], from the very cos and sin the rays' directions use
        best = self._cast_blocks(o.astype(np.float64, copy=False), cs, sn,
                                 heading=np.arctan2(sh[:, 0], ch[:, 0]), fan=fan)
        return best if out_dtype == np.float64 else best.astype(out_dtype)

    def _cast_one(self, o, a):
        """Nearest hits (1, R) float64 of one origin ``o`` (1, 2) along angles ``a`` (1, R).

        The one-car fast path of :meth:`cast` and :meth:`cast_fan`: the cell's cached
        block of ``Q`` matrices, two matrix products (see the class docstring).
        """
        R = a.shape[1]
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
        return self._nearest(values, seg_ids, ws, wc, o, a)

    def _fan_table(self, f):
        """The sorted table of a fan's offsets ``f`` (R,) and a lookup grid into it (cached).

        The offsets, wrapped to [-pi, pi] (by ``arctan2`` of their sine and cosine, so
        that even huge values wrap exactly as their directions do), appear five times,
        shifted by -4 pi ... 4 pi, so any interval within [-5 pi, 5 pi] finds every ray it
        covers; ``ray_of`` is each entry's ray. Instead of a binary search, an interval's ends are looked up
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
        aimed = self._aimed(ox, oy, cells, heading, rays, R)
        pair, ray, on_line = aimed.pair, aimed.ray, aimed.on_line
        if len(ray):
            inv = 1.0 / np.where(on_line, 1.0, aimed.w_x_e)
            dx, dy = cs.ravel()[ray], sn.ravel()[ray]
            ex, ey, ax, ay = aimed.ex[pair], aimed.ey[pair], aimed.ax[pair], aimed.ay[pair]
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
            c = aimed.car[j]
            x1, y1, x2, y2 = (col[:, None] for col in self.segments[aimed.sid[j]].T)
            _minimum_rows_at(best, c, _segment_distances(o[c, :1], o[c, 1:], cs[c], sn[c],
                                                              x1, y1, x2, y2))
        car, cid = _pairs(self._ray_circ, self._ray_circ_n, cells)
        if len(cid):
            cx, cy, r = self.circles[cid].T
            far = np.hypot(cx - ox[car], cy - oy[car]) - r > self.max_range * (1 + _REACH_SLOP) + _REACH_SLOP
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

        Returns an :class:`_Aimed`: the pairs and, per triple, its pair and flat ray.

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
        size = _END_NEAR * (np.abs(ox) + np.abs(oy) + self._extent + 1.0)
        size2 = (size * size)[car]
        every = (cross * cross <= _LINE_SINE2 * na2 * nb2) | (na2 <= size2) | (nb2 <= size2)
        # the shifted table loses ~1e-15 of its largest entry, _ROW_STRIDE * N: widen by that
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
        w_x_e = ax * ey - ay * ex
        on_line = np.abs(w_x_e) <= _ON_LINE * (np.abs(ex) + np.abs(ey))
        count[on_line] = 0
        pair = np.repeat(np.arange(len(sid)), count)
        ray = rays["ray_of"][np.arange(len(pair)) + np.repeat(k0 - (np.cumsum(count) - count),
                                                              count)]
        if heading is not None:
            ray += R * car[pair]
        return _Aimed(car, sid, ax, ay, ex, ey, w_x_e, on_line, pair, ray)

    def _nearest(self, values, seg_ids, ws, wc, o, a):
        """One origin's nearest hit per ray from the (4 Ws + 2 Wc, 1, R) quantities: (1, R).

        Candidate columns run along axis 0, so each quantity below is one contiguous
        (Ws, 1, R) block and every elementwise step is a single loop.
        """
        N, R = values.shape[1], values.shape[2]
        if ws:
            seg = values[:4 * ws].reshape(4, ws, N, R)
            denom, num_t, num_u, rest = seg
            parallel = np.count_nonzero(denom) < denom.size
            if parallel:
                with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                    t = num_t / denom                 # nan/inf where parallel: no hit below
            else:
                t = num_t / denom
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
