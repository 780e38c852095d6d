"""The uniform grid that indexes a static scene: per cell, the shapes within reach of it.

A :class:`Grid` covers the bounding box of a scene's segments and circles grown by
``max_range + cell`` on every side. :meth:`Grid.near` lists, per cell, the shapes within a
given reach of its centre; the Scene's ray queries (:mod:`qavoid.scene`, :mod:`qavoid.aimed`)
and box queries (:mod:`qavoid.boxes`) then test a query point only against its cell's list.
numpy only.
"""

import math
from typing import NamedTuple

import numpy as np

__all__ = ["Grid", "NearLists", "near_lists", "point_segment_distance", "pairs", "check_groups",
           "CACHED_CELLS", "REACH_SLOP", "MAX_CELLS"]

# Per-cell blocks of coefficients kept for one-point queries (a cache cleared when full).
CACHED_CELLS = 4096
# Relative slop on reach distances: the cell lists are built a hair wider than the exact
# reach, so that rounding in the distance computations never leaves a reachable shape out.
REACH_SLOP = 1e-9
# The grid's size limit: a cell list is (cells x widest list) ints, so ~2 million cells keep
# a scene's index within some tens of MB and its build under a second.
MAX_CELLS = 2_000_000


class NearLists(NamedTuple):
    """Per query point (or grid cell), the shapes near it.

    ``seg`` (M, Ws) and ``circ`` (M, Wc) intp: each row lists its segment (circle) indices
    first, then is padded with the sentinel S (C), the number of segments (circles);
    ``seg_n``, ``circ_n`` (M,): how many each row lists. Ws, Wc are the largest counts.
    """

    seg: np.ndarray
    seg_n: np.ndarray
    circ: np.ndarray
    circ_n: np.ndarray


def point_segment_distance(points, segments):
    """Euclidean distance from each point (M, 2) to each segment (S, 4) ``x1, y1, x2, y2``: (M, S)."""
    ax, ay, bx, by = segments.T
    ex, ey = bx - ax, by - ay
    length2 = np.maximum(ex * ex + ey * ey, 1e-300)       # zero-length segment: a point
    wx, wy = points[:, 0, None] - ax, points[:, 1, None] - ay
    u = np.clip((wx * ex + wy * ey) / length2, 0.0, 1.0)  # nearest point A + u e
    return np.hypot(wx - u * ex, wy - u * ey)


def near_lists(points, segments, circles, reach):
    """Per point (M, 2), the segments (S, 4) and circles (C, 3) within ``reach`` of it: a :class:`NearLists`."""
    def padded(mask, sentinel):
        width = int(mask.sum(axis=1).max(initial=0))
        order = np.argsort(~mask, axis=1, kind="stable")[:, :width]
        return np.where(np.take_along_axis(mask, order, axis=1), order, sentinel)

    seg_rows, circ_rows = [], []
    chunk = max(1, 2_000_000 // max(1, len(segments) + len(circles)))
    for start in range(0, len(points), chunk):      # chunks bound the memory, not a hot loop
        p = points[start:start + chunk]
        seg_rows.append(padded(point_segment_distance(p, segments) <= reach, len(segments)))
        gap = np.hypot(p[:, 0, None] - circles[:, 0], p[:, 1, None] - circles[:, 1]) - circles[:, 2]
        circ_rows.append(padded(gap <= reach, len(circles)))

    def stack(rows, sentinel):
        width = max(r.shape[1] for r in rows)
        idx = np.concatenate([np.pad(r, ((0, 0), (0, width - r.shape[1])),
                                     constant_values=sentinel) for r in rows]).astype(np.intp)
        return idx, (idx != sentinel).sum(axis=1)
    return NearLists(*stack(seg_rows, len(segments)), *stack(circ_rows, len(circles)))


def pairs(lists, counts, cells):
    """Flat (query, shape) index pairs (K,), (K,) of the padded per-cell ``lists`` (cells, W) of ``cells`` (N,)."""
    n = counts[cells]
    w = int(n.max())
    if w == 0:
        return n[:0], n[:0]
    real = np.arange(w) < n[:, None]              # rows list their shapes first
    return np.nonzero(real)[0], lists[cells, :w][real]


def check_groups(groups, n_segments, n_circles):
    """``groups`` as (G, 2) int64 counts summing to the shapes (None stays None: one group of all)."""
    if groups is None:
        return None
    g = np.asarray(groups, dtype=np.int64).reshape(-1, 2)
    if g.min(initial=0) < 0 or tuple(g.sum(axis=0)) != (n_segments, n_circles):
        raise ValueError(f"groups must be (segment_count, circle_count) pairs summing to the "
                         f"scene's {n_segments} segments and {n_circles} circles, got {groups!r}")
    return g


class Grid:
    """A uniform grid of square cells over a scene's shapes, grown by ``max_range + cell``.

    Args:
        segments: (S, 4) float64; circles: (C, 3) float64 (checked by the caller).
        lo, hi: (2,) the shapes' bounding box; max_range, cell: metres.
        groups: None or (segment_count, circle_count) pairs, as :class:`qavoid.scene.Scene`.

    Attributes: ``lo`` (2,) the grid's lower corner, ``shape`` (nx, ny), ``cell``, ``pad``
    (``max_range + cell``), ``half_diag`` (a cell's half-diagonal), ``centres`` (nx ny, 2)
    the cells' centres in flat order (``i * ny + j``), ``groups`` ((G, 2) or None).
    """

    def __init__(self, segments, circles, lo, hi, max_range, cell, groups=None):
        self.segments, self.circles, self.cell = segments, circles, cell
        self.pad = max_range + cell
        self.lo = lo - self.pad
        self.shape = tuple(int(n) for n in np.ceil((hi - lo + 2 * self.pad) / cell))
        nx, ny = self.shape
        if nx * ny > MAX_CELLS:
            raise ValueError(f"cell={cell!r} m gives a grid of {nx} x {ny} cells for this "
                             f"scene; pass a larger cell (at most {MAX_CELLS:,} cells)")
        self._inv_cell = 1.0 / float(cell)
        self._lo_xy = tuple(float(v) for v in self.lo)   # Python floats: cell_of_point's arithmetic
        self._clip_hi = np.array([nx - 0.5, ny - 0.5])
        ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        self.centres = self.lo + (np.stack([ix.ravel(), iy.ravel()], axis=1) + 0.5) * cell
        self.half_diag = cell * math.sqrt(0.5)
        self.groups = check_groups(groups, len(segments), len(circles))

    def cells(self, points):
        """Flat grid cell of each point (N, 2) float64 -> (N,) intp, clipped to the grid."""
        q = (points - self.lo) * self._inv_cell
        if not np.isfinite(q).all():
            raise ValueError("origins/centers must be finite, got non-finite values")
        np.maximum(q, 0.0, out=q)
        np.minimum(q, self._clip_hi, out=q)
        ij = q.astype(np.intp)
        return ij[:, 0] * self.shape[1] + ij[:, 1]

    def cell_of_point(self, x, y):
        """Flat grid cell (int) of one point given as Python floats (the one-car fast path)."""
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"origins/centers must be finite, got ({x}, {y})")
        nx, ny = self.shape
        lo_x, lo_y = self._lo_xy
        i = min(max(int((x - lo_x) * self._inv_cell), 0), nx - 1)
        j = min(max(int((y - lo_y) * self._inv_cell), 0), ny - 1)
        return i * ny + j

    def near(self, reach):
        """Per grid cell, the shapes within ``reach`` of its centre: a :class:`NearLists` (nx ny rows).

        With groups, each group's lists are made from its own shapes for the cells within
        ``reach`` of them (no other cell can list them), then joined: the same lists in the
        same order as one pass over every shape, at a fraction of the cost.
        """
        segs, circs, centres = self.segments, self.circles, self.centres
        if self.groups is None:
            return near_lists(centres, segs, circs, reach)
        S, C = len(segs), len(circs)
        parts = []
        s0 = c0 = 0
        for ns, nc in self.groups.tolist():
            gs, gc = segs[s0:s0 + ns], circs[c0:c0 + nc]
            pts = np.concatenate([gs.reshape(-1, 2), gc[:, :2] - gc[:, 2:], gc[:, :2] + gc[:, 2:]])
            if len(pts):
                lo, hi = pts.min(axis=0) - reach, pts.max(axis=0) + reach
                rows = np.flatnonzero(np.all((centres >= lo) & (centres <= hi), axis=1))
                seg, _, circ, _ = near_lists(centres[rows], gs, gc, reach)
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
        return NearLists(seg, (seg != S).sum(axis=1), circ, (circ != C).sum(axis=1))
