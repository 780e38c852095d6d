"""Box collisions on a grid-indexed scene: which shapes an oriented rectangle touches.

The car's body is a rectangle; :meth:`qavoid.scene.Scene.collide_boxes` asks the Scene's
:class:`BoxCollider` what it hit. The collider lists, per cell of the Scene's
:class:`~qavoid.grid.Grid` and per box size, the shapes a box centred in that cell can
touch, then tests those exactly. numpy only.
"""

import math

import numpy as np

from qavoid.castchecks import poses_arrays
from qavoid.grid import CACHED_CELLS, REACH_SLOP, pairs

__all__ = ["BoxCollider"]


class BoxCollider:
    """The box queries of a :class:`~qavoid.scene.Scene`.

    Args:
        grid: the Scene's :class:`~qavoid.grid.Grid`.
        segments: (S, 4), circles: (C, 3) float64; segment_kind (S,), circle_kind (C,) int64.

    Per box size, a second set of cell lists is built on first use: the shapes within
    ``box half-diagonal + cell half-diagonal`` of each cell centre.
    """

    def __init__(self, grid, segments, circles, segment_kind, circle_kind):
        self.grid = grid
        self.segments, self.circles = segments, circles
        self.segment_kind, self.circle_kind = segment_kind, circle_kind
        self._box_cache = {}

    def collide(self, centers, headings, length, width):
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
        c, h = poses_arrays("centers", centers, headings)
        table = self._box_cache.get((length, width)) or self._box_table(length, width)
        if c.shape[0] == 0:
            return np.zeros(0, dtype=np.int64)
        if c.shape[0] == 1:
            ((x, y),), hh = c.tolist(), float(h[0])
            if not math.isfinite(hh):
                raise ValueError(f"headings must be finite, got {hh}")
            cell = 0 if table["one_list"] else self.grid.cell_of_point(x, y)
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
        """collide for N > 1 boxes: centres (N, 2), headings (N,) float64."""
        if not np.isfinite(h).all():
            raise ValueError("headings must be finite, got non-finite values")
        N = c.shape[0]
        cells = np.zeros(N, np.intp) if table["one_list"] else self.grid.cells(c)
        cs, sn = np.cos(h), np.sin(h)
        basis = np.empty((N, 7, 1))
        basis[:, 0, 0], basis[:, 1, 0] = cs, sn
        basis[:, 2, 0] = c[:, 0] * cs + c[:, 1] * sn
        basis[:, 3, 0] = c[:, 0] * sn - c[:, 1] * cs
        basis[:, 4:6, 0] = c
        basis[:, 6, 0] = 1.0
        result = np.full(N, -1, dtype=np.int64)
        # most boxes touch few or no candidates: test a flat list of (box, shape) pairs
        box, sid = pairs(table["seg"], table["seg_n"], cells)
        if len(sid):
            # (|mx|, |my|, |dx|, |dy|, |d x m|) @ test <= limit on all three axes
            feats = np.abs(self._box_q_seg[sid] @ basis[box])[..., 0]
            hit = ((feats @ table["test"]) <= table["limit"]).all(axis=1)
            np.maximum.at(result, box[hit], self.segment_kind[sid[hit]])
        box, cid = pairs(table["circ"], table["circ_n"], cells)
        if len(cid):
            local = (self._box_q_circ[cid] @ basis[box])[..., 0]
            gap = np.maximum(np.abs(local) - table["half"], 0.0)   # centre to box, per axis
            hit = (gap * gap).sum(axis=1) <= self._box_r2[cid]
            np.maximum.at(result, box[hit], self.circle_kind[cid[hit]])
        return result

    def _box_table(self, length, width):
        """Candidate tables and test matrices for one box size (cached by size)."""
        hl, hw = float(length) / 2, float(width) / 2
        if not (math.isfinite(hl) and math.isfinite(hw) and hl >= 0 and hw >= 0):
            raise ValueError(f"length and width must be finite and >= 0, got {length!r}, {width!r}")
        if not hasattr(self, "_box_q_seg"):
            self._box_q_seg, self._box_q_circ, self._box_r2 = self._box_coefficients()
        radius = math.hypot(hl, hw)
        S, C = len(self.segments), len(self.circles)
        if radius <= self.grid.pad - self.grid.half_diag:
            # then a box outside the grid is > its radius from every shape: clipping is safe
            reach = (radius + self.grid.half_diag) * (1 + REACH_SLOP) + REACH_SLOP
            seg, seg_n, circ, circ_n = self.grid.near(reach)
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
        if len(table["blocks"]) >= CACHED_CELLS:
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
