"""The grid-indexed Scene: fast repeated ray casts (and box collisions) on a static scene.

:func:`qavoid.geometry.cast_rays_allpairs` tests every ray against every shape; a
:class:`Scene` indexes its shapes once on a uniform grid (:class:`qavoid.grid.Grid`) so that
each query tests only what a ray from there can reach, and answers the same (to rounding).
One origin takes the matrix-product path written here; many origins take the aimed rays of
:mod:`qavoid.aimed`; box collisions are in :mod:`qavoid.boxes`. The World builds one Scene
per town pool and queries it every step. numpy only.
"""

import math

import numpy as np

from qavoid.aimed import AimedRays
from qavoid.boxes import BoxCollider
from qavoid.castchecks import (check_max_range, poses_arrays, rays_arrays, result_dtype,
                               shapes_array)
from qavoid.geometry import collinear_distance
from qavoid.grid import CACHED_CELLS, REACH_SLOP, Grid

__all__ = ["Scene"]


def _kinds_array(name, value, count):
    """``value`` as (count,) int64 kinds >= 0 (None: all 0), or a ValueError/TypeError naming ``name``."""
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
        groups: None, or a list of ``(segment_count, circle_count)``: the shapes come in
            groups in that order (the towns of a World's pool), and the groups lie so far
            apart that no query reaches from one group's shapes to another's (the World puts
            towns ``2 * (max_range + cell)`` apart). The index is then built group by group,
            in time proportional to the shapes of each, and is the same as without groups.

    Attributes (read-only): ``segments`` (S, 4), ``circles`` (C, 3) float64,
    ``segment_kind`` (S,), ``circle_kind`` (C,) int64, ``max_range``, ``cell``; the index:
    ``grid`` (a :class:`~qavoid.grid.Grid`) and ``ray_lists`` (a
    :class:`~qavoid.grid.NearLists`, per grid cell the shapes its rays can reach).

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
    about 30 per car in the World's town instead of 17 rays x ~16 listed segments
    (:class:`qavoid.aimed.AimedRays`).

    :meth:`collide_boxes` (:class:`qavoid.boxes.BoxCollider`) uses second cell lists, built
    lazily per box size, of the shapes within ``box half-diagonal + cell half-diagonal``
    of each cell centre.

    Building costs O(cells x shapes) time (about 0.1 s for the 700-segment benchmark
    town) and O(cells x widest list) memory. Queries reuse small internal buffers, so
    one Scene should not be queried from several threads at once.
    """

    def __init__(self, segments, circles, max_range, segment_kind=None, circle_kind=None,
                 cell=None, groups=None):
        self._dtype = result_dtype(np.asarray(segments).dtype, np.asarray(circles).dtype)
        segs = shapes_array("segments", segments, 4).copy()
        circs = shapes_array("circles", circles, 3).copy()
        if len(circs) and circs[:, 2].min() < 0:
            raise ValueError(f"circles radii must be >= 0, got minimum {circs[:, 2].min()}")
        self.max_range = check_max_range(max_range)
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
        self.grid = Grid(segs, circs, lo, hi, self.max_range, self.cell, groups)

        # --- ray candidates per cell --------------------------------------------------
        reach = (self.max_range + self.grid.half_diag) * (1 + REACH_SLOP) + REACH_SLOP
        self.ray_lists = self.grid.near(reach)
        self._q_seg, self._q_circ = self._ray_coefficients(segs, circs)
        self._aimed = AimedRays(self.grid, self.ray_lists, segs, circs, self.max_range,
                                float(np.abs(corners).max(initial=0.0)))
        self._boxes = BoxCollider(self.grid, segs, circs, self.segment_kind, self.circle_kind)
        self._ray_blocks = {}
        self._v_rows = {}
        self._checked_fans = set()                # offsets (as bytes) known finite, 1-D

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

    def _ray_block(self, cell):
        """(Ws, Wc, segment ids (1, Ws), Q block ((4 Ws + 2 Wc) 3, 4)) of one cell, cached."""
        block = self._ray_blocks.get(cell)
        if block is None:
            lists = self.ray_lists
            ws, wc = int(lists.seg_n[cell]), int(lists.circ_n[cell])
            sid, cid = lists.seg[cell, :ws], lists.circ[cell, :wc]
            q = np.concatenate([self._q_seg[sid].transpose(1, 0, 2, 3).reshape(4 * ws, 12),
                                self._q_circ[cid].transpose(1, 0, 2, 3).reshape(2 * wc, 12)])
            block = (ws, wc, sid[None], np.ascontiguousarray(q).reshape(-1, 4))
            if len(self._ray_blocks) >= CACHED_CELLS:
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
        o, a = rays_arrays(origins, angles)
        N, R = a.shape
        if N == 0 or R == 0:
            return np.full((N, R), self.max_range, dtype=result_dtype(o.dtype, a.dtype, self._dtype))
        if N == 1:                 # one car: a cached block, two matrix products
            best = self._cast_one(o, a)
        else:
            a64 = a.astype(np.float64, copy=False)
            with np.errstate(invalid="ignore"):  # non-finite angles: NaN, they read max_range
                cs, sn = np.cos(a64), np.sin(a64)
            best = self._aimed.cast(o.astype(np.float64, copy=False), cs, sn)
        if o.dtype != np.float64 or a.dtype != np.float64 or self._dtype != np.float64:
            return best.astype(result_dtype(o.dtype, a.dtype, self._dtype))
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
        o, h = poses_arrays("origins", origins, headings)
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
        out_dtype = result_dtype(o.dtype, h.dtype, f.dtype, self._dtype)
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
        best = self._aimed.cast_fan(o.astype(np.float64, copy=False), h,
                                    f.astype(np.float64, copy=False))
        return best if out_dtype == np.float64 else best.astype(out_dtype)

    def _cast_one(self, o, a):
        """Nearest hits (1, R) float64 of one origin ``o`` (1, 2) along angles ``a`` (1, R).

        The one-car fast path of :meth:`cast` and :meth:`cast_fan`: the cell's cached
        block of ``Q`` matrices, two matrix products (see the class docstring).
        """
        R = a.shape[1]
        ((x, y),) = o.tolist()
        cell = self.grid.cell_of_point(x, y)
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
            cx, cy, r = self.circles[self.ray_lists.circ[cell, :wc]].T
            values[4 * ws + wc:, 0, :] = ((cx - x) ** 2 + (cy - y) ** 2 - r * r)[:, None]
        return self._nearest(values, seg_ids, ws, wc, o, a)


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
            best = np.minimum.reduce(t, axis=0, where=ok, initial=self.max_range)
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
            near = np.minimum.reduce(b - root, axis=0, where=ok, initial=self.max_range)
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
            dist = collinear_distance(o64[n, 0], o64[n, 1], np.cos(ang), np.sin(ang),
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
            disc overlaps the rectangle (touching boundaries count). See
            :meth:`qavoid.boxes.BoxCollider.collide` for the tests.
        """
        return self._boxes.collide(centers, headings, length, width)
