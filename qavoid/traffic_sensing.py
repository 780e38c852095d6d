"""Sensing and collisions against moving obstacles: rays and car bodies against boxes and circles.

A :class:`MoverBodies` knows the movers' shapes (the other cars' boxes, the pedestrians'
circles) and answers, for poses given as (k, M) arrays, what rays read and what a car's body
touches. The tests are brute force over a row's few movers (the static town keeps its grid
index in :mod:`qavoid.scene`): a ray is tested only against movers whose bounding circle lies
within its angular reach, then exactly (slab test for a box, the quadratic for a circle); the
car's box against boxes by separating axes, against circles by the nearest point.
:class:`qavoid.traffic.Movers` moves them and calls these. numpy only.
"""

import numpy as np

__all__ = ["MoverBodies", "flat_where"]


def flat_where(mask):
    """Flat indices (K,) of the true entries of ``mask`` (``np.flatnonzero``, a few calls cheaper)."""
    return mask.ravel().nonzero()[0]



class MoverBodies:
    """The bodies of ``n_traffic`` cars and ``n_pedestrians`` pedestrians per row (cars first).

    Args:
        n_traffic, n_pedestrians: movers per row.
        half_length, half_width: a car's half extents, metres (floats).
        pedestrian_radius: metres.

    Attributes: ``nc``, ``npd``, ``m`` (= nc + npd), ``radius`` (M,) each mover's bounding
    circle (a car's half-diagonal, a pedestrian's radius), metres.
    """

    def __init__(self, n_traffic, n_pedestrians, half_length, half_width, pedestrian_radius):
        self.nc, self.npd = int(n_traffic), int(n_pedestrians)
        self.m = self.nc + self.npd
        self._hl, self._hw = float(half_length), float(half_width)
        self._ped_r = float(pedestrian_radius)
        car_radius = float(np.hypot(*np.array([self._hl, self._hw])))
        self.radius = np.concatenate([np.full(self.nc, car_radius), np.full(self.npd, self._ped_r)])
        self._margin = np.concatenate([np.full(self.nc, 10.0), np.full(self.npd, 4.0)])   # see clearance
        self._fans = {}            # cast's sorted table per set of ray offsets
        self._tiles = {}           # see _tiled

    def cast(self, px, py, ph, origins, headings, offsets, max_range):
        """Ray distances to the movers: origins (k, 2), headings (k,), offsets (U,) -> (k, U).

        Ray i leaves ``origins[i]`` at ``headings[i] + offsets`` and meets the movers posed at
        ``px[i], py[i], ph[i]`` (three (k, M) arrays ``x, y, heading``, cars first); a ray that
        meets no mover within ``max_range`` reads ``max_range``, one starting inside a body
        reads 0.
        """
        n, u_count = len(origins), len(offsets)
        out = np.empty(n * u_count)
        out.fill(max_range)
        if self.m == 0:
            return out.reshape(n, u_count)
        m = self.m
        fx, fy = (px - origins[:, :1]).ravel(), (py - origins[:, 1:]).ravel()
        d2 = fx * fx + fy * fy
        far2 = self._tiled(("far2", max_range), n, lambda: (max_range + self.radius) ** 2)
        f = flat_where(d2 < far2)   # near pairs (row, mover)
        if len(f) == 0:
            return out.reshape(n, u_count)
        r = f // m
        j = f - r * m
        fx, fy = fx[f], fy[f]
        dist = np.sqrt(d2[f])
        rad = self.radius[j]
        # angular reach of each near mover's bounding circle, as a range of sorted ray offsets
        # (the table repeats them 2 pi lower and higher, so that reaches across +-pi wrap)
        key = offsets.tobytes()
        if key not in self._fans:
            order = np.argsort(offsets)
            self._fans[key] = order, np.concatenate([offsets[order] - 2 * np.pi, offsets[order],
                                                     offsets[order] + 2 * np.pi])
        order, ext = self._fans[key]
        bearing = np.arctan2(fy, fx) - headings[r]
        bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
        inside = dist <= rad
        # (inside, dist may be 0: its reach is pi whatever the arcsin gives; the maximum only
        # keeps 0 out of the division)
        reach = np.arcsin(np.minimum(rad / np.maximum(dist, 1e-300), 1.0))
        reach[inside] = np.pi
        lo = ext.searchsorted(bearing - reach, side="left")
        hi = ext.searchsorted(bearing + reach, side="right")
        np.add(lo, u_count, out=hi, where=inside)     # every ray, once, from inside the circle
        count = hi - lo
        pair = np.arange(len(r)).repeat(count)
        if len(pair) == 0:
            return out.reshape(n, u_count)
        k = np.arange(len(pair)) + (lo - (count.cumsum() - count))[pair]
        ray = order[k % u_count]
        rr = r[pair]
        angle = headings[rr] + offsets[ray]
        # the mover's centre to the ray's origin: -(fx, fy) (negation is exact)
        t = self._ray_hits(-fx[pair], -fy[pair], angle, ph.ravel()[f[pair]], j[pair])
        np.minimum.at(out, rr * u_count + ray, np.minimum(t, max_range))
        return out.reshape(n, u_count)


    def _ray_hits(self, wx, wy, angle, ph, jj):
        """Distance along each ray to the mover ``jj`` with heading ``ph`` (K,) whose centre
        is ``(wx, wy)`` behind the ray's origin (inf: missed), (K,).

        Both tests run on every candidate and the mover's kind picks one: on a few thousand
        candidates, fewer numpy calls beat less arithmetic.
        """
        dx, dy = np.cos(angle), np.sin(angle)                           # ray directions
        t = None
        if self.nc:         # slab test in the box's frame (origin (lx, ly), direction (ex, ey))
            c, s = np.cos(ph), np.sin(ph)
            lx, ly = wx * c + wy * s, wy * c - wx * s
            ex, ey = dx * c + dy * s, dy * c - dx * s
            hl, hw = self._hl, self._hw
            with np.errstate(divide="ignore", invalid="ignore"):      # rays parallel to a side
                t1x, t2x = (-hl - lx) / ex, (hl - lx) / ex
                t1y, t2y = (-hw - ly) / ey, (hw - ly) / ey
            near = np.maximum(np.minimum(t1x, t2x), np.minimum(t1y, t2y))
            far = np.minimum(np.maximum(t1x, t2x), np.maximum(t1y, t2y))
            t = np.where((far >= near) & (far >= 0), np.maximum(near, 0.0), np.inf)
        if self.npd:        # the quadratic of geometry's ray-circle test
            b = -(wx * dx + wy * dy)
            disc = b * b - (wx * wx + wy * wy) + self._ped_r ** 2
            root = np.sqrt(np.maximum(disc, 0.0))
            tc = np.where((disc >= 0) & (b + root >= 0), np.maximum(b - root, 0.0), np.inf)
            t = tc if t is None else np.where(jj < self.nc, t, tc)
        return t


    def _tiled(self, key, k, per_mover):
        """``per_mover()`` (M,) repeated for k rows, flat (k * M,), made once per ``key`` and k
        (``key`` names every number ``per_mover`` uses besides the movers' fixed radii)."""
        hit = self._tiles.get((key, k))
        if hit is None:
            hit = self._tiles[key, k] = np.tile(per_mover(), k)
        return hit


    def collide(self, px, py, ph, x, y, heading, length, width):
        """Which mover each car body touches: (k,) int8, 0 none, 1 a car, 2 a pedestrian.

        The body is a ``length`` x ``width`` box centred at ``(x, y)`` with ``heading`` (k,),
        meeting the movers posed at ``px[i], py[i], ph[i]`` ((k, M) each); a car counts
        before a pedestrian when it touches both. Box against box by separating axes (ours,
        then theirs), box against circle by the body's nearest point to the centre.
        """
        out = np.zeros(len(x), dtype=np.int8)
        if self.m == 0:
            return out
        fx, fy = (px - x[:, None]).ravel(), (py - y[:, None]).ravel()
        def reach2():
            reach = np.hypot(length, width) / 2 + self.radius
            return reach * reach

        reach2 = self._tiled(("reach2", length, width), len(x), reach2)
        f = flat_where(fx * fx + fy * fy <= reach2)
        if len(f) == 0:
            return out
        r = f // self.m
        j = f - r * self.m
        hr, fx, fy = heading[r], fx[f], fy[f]
        c, s = np.cos(hr), np.sin(hr)
        ax, ay = fx * c + fy * s, -fx * s + fy * c   # mover in car frame
        a, b = length / 2, width / 2
        car = j < self.nc
        # cars: separating axes of the two boxes (our axes, then theirs)
        rel = ph.ravel()[f] - hr
        cos_rel, sin_rel = np.cos(rel), np.sin(rel)
        cr, sr = np.abs(cos_rel), np.abs(sin_rel)
        hl, hw = self._hl, self._hw
        apart = (np.abs(ax) > a + hl * cr + hw * sr) | (np.abs(ay) > b + hl * sr + hw * cr)
        bx, by = ax * cos_rel + ay * sin_rel, -ax * sin_rel + ay * cos_rel
        apart |= (np.abs(bx) > hl + a * cr + b * sr) | (np.abs(by) > hw + a * sr + b * cr)
        # pedestrians: the body's nearest point to the circle's centre (np.clip, cheaper)
        qx = ax - np.minimum(np.maximum(ax, -a), a)
        qy = ay - np.minimum(np.maximum(ay, -b), b)
        touch = np.where(car, ~apart, qx * qx + qy * qy <= self._ped_r ** 2)
        out[r[touch & ~car]] = 2
        out[r[touch & car]] = 1        # written last: a car counts before a pedestrian
        return out

    def clearance(self, px, py, x, y):
        """How clear points (k, C) are of the movers at ``px, py`` (k, M), metres (k, C).

        The least over movers of distance minus a margin (10 m from a car, 4 m from a
        pedestrian); >= 0 means clear.
        """
        px, py = px[:, None, :], py[:, None, :]
        d = np.hypot(px - x[..., None], py - y[..., None]) - self._margin
        return d.min(axis=-1)
