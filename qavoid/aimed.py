"""Aimed rays: the Scene's ray cast for many origins at once, testing each segment only against
the rays that point at it.

Seen from an origin, a segment covers an interval of angles, and only the rays inside it can
hit it. Two ``arctan2`` per (origin, listed segment) pair and a search of the sorted ray
angles find those rays (the interval widened by 1e-7 rad, so rounding never drops a hit), and
the exact test runs on those (origin, segment, ray) triples only: about 30 per car in the
World's town instead of 17 rays x ~16 listed segments. :class:`qavoid.scene.Scene` uses an
:class:`AimedRays` for :meth:`~qavoid.scene.Scene.cast` with N > 1 origins and for
:meth:`~qavoid.scene.Scene.cast_fan`. numpy only.
"""

import math
from typing import NamedTuple

import numpy as np

from qavoid.geometry import circle_distances, segment_distances
from qavoid.grid import REACH_SLOP, pairs

__all__ = ["AimedRays", "Aimed"]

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
# AimedRays.aimed_pairs adds to the margin.)
_ROW_STRIDE = 20.0
# Radians: the width of a fan's lookup-grid bins (see AimedRays.fan_table). Smaller bins take
# in fewer rays just outside an interval, at 6 pi / _FAN_BIN (~19,000) table entries per fan.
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


class Aimed(NamedTuple):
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


class AimedRays:
    """The many-origin ray cast of a :class:`~qavoid.scene.Scene` (see the module docstring).

    Args:
        grid: the Scene's :class:`~qavoid.grid.Grid`; lists: its per-cell ray candidates
            (a :class:`~qavoid.grid.NearLists`); segments (S, 4), circles (C, 3) float64;
        max_range: metres; extent: the largest absolute coordinate of the shapes (metres).
    """

    def __init__(self, grid, lists, segments, circles, max_range, extent):
        self.grid, self.segments, self.circles, self.max_range = grid, segments, circles, max_range
        self._seg_n, self._circ, self._circ_n = lists.seg_n, lists.circ, lists.circ_n
        listed = np.arange(lists.seg.shape[1]) < lists.seg_n[:, None]
        self._seg_flat = lists.seg[listed]                   # the lists end to end
        self._seg_first = np.cumsum(lists.seg_n) - lists.seg_n
        self._seg_x1, self._seg_y1, self._seg_x2, self._seg_y2 = (
            np.ascontiguousarray(col) for col in segments.T)
        self._seg_ex, self._seg_ey = self._seg_x2 - self._seg_x1, self._seg_y2 - self._seg_y1
        self._extent = extent
        self._fan_tables = {}

    def cast(self, o, cs, sn):
        """Nearest hits (N, R) float64 of origins ``o`` (N, 2) float64 along directions ``cs, sn`` (N, R)."""
        return self._cast_blocks(o, cs, sn)

    def cast_fan(self, o, h, f):
        """Nearest hits (N, R) float64 of origins ``o`` (N, 2), headings ``h`` (N,), offsets ``f`` (R,), float64.

        The rays' directions come from the angle-addition formula on the fan's cached cos and
        sin; the headings are filed in [-pi, pi] from the very cos and sin they use.
        """
        fan = self.fan_table(f)
        ch, sh = np.cos(h)[:, None], np.sin(h)[:, None]
        cs, sn = ch * fan["cos"] - sh * fan["sin"], sh * fan["cos"] + ch * fan["sin"]
        return self._cast_blocks(o, cs, sn, heading=np.arctan2(sh[:, 0], ch[:, 0]), fan=fan)

    def fan_table(self, f):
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
        ``fan`` table of :meth:`fan_table`.
        """
        N, R = cs.shape
        cells = self.grid.cells(o)
        best = np.empty((N, R))
        widest = int(self._seg_n[cells].max()) + int(self._circ_n[cells].max())
        span = max(1, _CHUNK // (R * widest + 1))       # bounds the (car, shape, ray) triples
        for first in range(0, N, span):
            b = slice(first, first + span)
            rays = self.angle_table(cs[b], sn[b]) if fan is None else (heading[b], fan)
            best[b] = self._cast_sparse(o[b], cells[b], cs[b], sn[b], *rays)
        return best

    @staticmethod
    def angle_table(cs, sn):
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
        ``heading`` and ``rays`` say where the rays point (see :meth:`aimed_pairs`).

        The exact test runs on the (origin, segment, ray) triples of :meth:`aimed_pairs`
        only: ``1 / t = (d x e) / (w x e)``, and ``0 <= u <= 1`` iff
        ``w x d`` and ``d x e - w x d`` share a sign; the largest ``1 / t >= 0`` per ray
        is the nearest hit. Pairs whose origin lies on the segment's line (``w x e`` ~ 0)
        and zero-length segments take the all-pairs formula on all the car's rays;
        circles, few, take it too.
        """
        N, R = cs.shape
        best = np.full((N, R), self.max_range)
        ox, oy = o[:, 0].copy(), o[:, 1].copy()
        aimed = self.aimed_pairs(ox, oy, cells, heading, rays, R)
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
            _minimum_rows_at(best, c, segment_distances(o[c, :1], o[c, 1:], cs[c], sn[c],
                                                        x1, y1, x2, y2))
        car, cid = pairs(self._circ, self._circ_n, cells)
        if len(cid):
            cx, cy, r = self.circles[cid].T
            far = np.hypot(cx - ox[car], cy - oy[car]) - r > self.max_range * (1 + REACH_SLOP) + REACH_SLOP
            car, cid = car[~far], cid[~far]
            # circles of shape (1, K, 3): circle_distances' circles.T gives cx of shape (K, 1)
            near = circle_distances(o[car, :1], o[car, 1:], cs[car], sn[car],
                                    self.circles[cid][None])
            _minimum_rows_at(best, car, near)
        return best

    def aimed_pairs(self, ox, oy, cells, heading, rays, R):
        """The (origin, segment) pairs of the origins' cells, and which rays aim at each.

        Args: origins ``ox, oy`` (N,), grid ``cells`` (N,); for a fan, the cars'
        ``heading`` (N,) in [-pi, pi] and the ``rays`` of :meth:`fan_table`, shared by
        all cars; otherwise ``heading`` None and the per-car ``rays`` of
        :meth:`angle_table`; R rays per car.

        Returns an :class:`Aimed`: the pairs and, per triple, its pair and flat ray.

        Seen from ``p``, a segment covers the angles between those of ``A - p`` and
        ``B - p`` (the shorter way round); only rays inside that interval can hit it.
        Two ``arctan2`` and a search of the sorted ray angles give the rays inside the
        interval widened by ``_ANGLE_MARGIN`` on each side, so rounding cannot drop a
        hit. Pairs whose angles are ill-conditioned (``p`` within ~1e-9 relative of the
        segment's line, or within 1e-7 of the scene's size from an end) take every ray.
        In the World that is about 30 triples per car instead of 17 rays x ~16 segments.
        """
        N = len(ox)
        n = self._seg_n[cells]
        car = np.repeat(np.arange(N), n)
        sid = self._seg_flat[np.arange(len(car)) + np.repeat(self._seg_first[cells]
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
        return Aimed(car, sid, ax, ay, ex, ey, w_x_e, on_line, pair, ray)
