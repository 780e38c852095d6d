"""Moving obstacles: other cars and pedestrians, one independent set per learning car.

Every learning car's episode has its own movers: ``Movers`` holds (N, M) arrays, row ``i``
the movers of car ``i`` (so a batch of N cars is N independent towns sharing one static
index, and row ``i`` of a batch is exactly a one-car World with the same draws). A row is
drawn anew, from the caller's seeded generator, whenever its car's episode starts.

**Other cars** (4.2 m x 1.7 m boxes) drive the :class:`~qavoid.roads.RoadNetwork` (right-hand
traffic, counter-clockwise round the roundabout) at their own speed, drawn uniformly in
3-8 m/s, choosing among a junction's ways out with seeded draws. They do **not** yield to the
learning car (avoiding them is its job). They keep a gap to the car ahead on their own path
(the same piece or the next one): speed ``min(own, (gap - 2 m) / 1 s)``, with no limit on
braking, so they never close below 2 m; and they stop 1.5 m before a crossing while a
pedestrian is on it. Movers do not collide with each other: where paths merge or cross (in
junctions, joining the ring) they may overlap for a moment.

**Pedestrians** (circles of 0.3 m radius) walk across their road at its crossing, at their
own speed drawn in 1.0-1.8 m/s, wait on the pavement a seeded 2-12 s (0-10 s before the
first crossing) and cross back. While waiting they stand behind the kerb, where nothing on the
road can see or touch them.

This module moves the movers, draws them anew and saves their state; what rays read of them
and what a car's body touches (brute force over a row's few movers: the static town keeps its
grid index in :mod:`qavoid.scene`) is :mod:`qavoid.traffic_sensing`.
"""

import numpy as np

from qavoid.roads import CAR_LENGTH_M, CAR_WIDTH_M, KERB_M, build_network
from qavoid.traffic_sensing import MoverBodies, flat_where

PEDESTRIAN_RADIUS_M = 0.3
SPEED_RANGE_MPS = (3.0, 8.0)        # other cars
WALK_RANGE_MPS = (1.0, 1.8)         # pedestrians
MIN_GAP_M, HEADWAY_S = 2.0, 1.0     # car following: v <= (gap - MIN_GAP_M) / HEADWAY_S
STOP_BEFORE_CROSSING_M = 1.5
WAIT_RANGE_S = (2.0, 12.0)
SLOT_M = 12.0                       # start positions: at most one car per 12 m of lane
WALK_EDGE_M = KERB_M + PEDESTRIAN_RADIUS_M + 0.2   # where a pedestrian waits, off the road
CHOICES = 16                        # seeded junction choices / waits per mover, used in turn


class Movers:
    """The moving obstacles of N learning cars: ``n_traffic`` cars and ``n_pedestrians`` each.

    ``reset(rng, rows)`` draws rows anew, ``step(dt)`` moves every row, ``poses()`` gives
    (N, M, 3) ``x, y, heading`` (cars first), ``cast`` and ``collide`` sense and hit them.
    """

    def __init__(self, layout, n_traffic, n_pedestrians, n_rows):
        for name, v in (("traffic", n_traffic), ("pedestrians", n_pedestrians)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"option {name} must be an integer >= 0, got {v!r}")
        self.net = net = build_network(layout)
        # start slots: every SLOT_M metres of every lane, away from its ends
        slots = [(p, s) for p in np.flatnonzero(net.is_lane)
                 for s in np.arange(SLOT_M / 2, net.length[p] - CAR_LENGTH_M, SLOT_M)]
        if n_traffic > len(slots):
            raise ValueError(f"option traffic must be at most {len(slots)} on layout "
                             f"{layout.name!r} (one car per {SLOT_M:g} m of lane), got {n_traffic}")
        self._slot_piece = np.array([p for p, _ in slots], dtype=np.int64)
        self._slot_s = np.array([s for _, s in slots])
        self._key_span = float(net.length.max() + 1.0)   # sort key (row, piece) * span + s
        self.nc, self.npd, self.n = int(n_traffic), int(n_pedestrians), int(n_rows)
        nc, npd, n = self.nc, self.npd, self.n
        self.piece = np.zeros((n, nc), dtype=np.int64)
        self.s = np.zeros((n, nc))
        self.speed = np.zeros((n, nc))
        self.choice = np.zeros((n, nc, CHOICES))
        self.turns = np.zeros((n, nc), dtype=np.int64)
        # of the piece each car is on (see _enter): the next piece, length, crossing
        self.nxt = np.zeros((n, nc), dtype=np.int64)
        self.plen = np.zeros((n, nc))
        self.cross_id = np.zeros((n, nc), dtype=np.int64)
        self.cross_s = np.zeros((n, nc))
        # derived from those (see _enter; load_state_dict remakes them): flat (row, piece) keys
        # of the piece and the next, the flat (row, crossing) key of the piece's crossing, and
        # the piece's sample spacing, last segment and first sample (for locate)
        self._n_cross = len(net.cx) + 1                    # a last column: no crossing (-1)
        self._bucket, self._next_bucket, self._cross_key, self._last = (
            np.zeros((n, nc), dtype=np.int64) for _ in range(4))
        self._base = np.zeros((n, nc), dtype=np.int64)
        self._spacing = np.ones((n, nc))
        self._rows = np.arange(n)[:, None]
        self.crossing = np.zeros((n, npd), dtype=np.int64)
        self.lateral = np.zeros((n, npd))      # metres along the crossing's normal
        self.direction = np.ones((n, npd))     # +1 / -1 along the normal
        self.wait = np.zeros((n, npd))         # seconds left on the pavement
        self.walk = np.zeros((n, npd))
        self.waits = np.zeros((n, npd, CHOICES))
        self.walks = np.zeros((n, npd), dtype=np.int64)
        # of each pedestrian's crossing (see _refresh_crossings): its flat (row, crossing) key,
        # a point on it and the normal walked along
        self._ped_key = np.zeros((n, npd), dtype=np.int64)
        self._pcx, self._pcy, self._pnx, self._pny = (np.zeros((n, npd)) for _ in range(4))
        self._first = np.full(n * len(net.length), np.inf)    # scratch for _speeds, kept inf
        self._bodies = MoverBodies(nc, npd, CAR_LENGTH_M / 2, CAR_WIDTH_M / 2, PEDESTRIAN_RADIUS_M)
        self.radius = self._bodies.radius           # each mover's bounding circle, metres (M,)
        # poses as three (N, M) arrays, cars then pedestrians (1-D gathers from them are fast)
        self.x, self.y, self.h = (np.zeros((n, nc + npd)) for _ in range(3))
        # the heading of a pedestrian on crossing c walking -normal (c) or +normal (C + c)
        ang = np.arctan2(net.ny, net.nx)
        self._walk_heading = np.concatenate([(ang + 2 * np.pi) % (2 * np.pi) - np.pi, ang])

    @property
    def m(self):
        """Movers per row: cars, then pedestrians."""
        return self.nc + self.npd

    def reset(self, rng, rows):
        """Draw the movers of ``rows`` ((k,) int) anew from ``rng``, always in the same order."""
        rows = np.asarray(rows, dtype=np.int64)
        k, nc, npd, n_slots = len(rows), self.nc, self.npd, len(self._slot_piece)
        # one draw of uniforms per row, cut into the pieces below (one call: resets are frequent)
        u = rng.random((k, n_slots + nc * (1 + CHOICES) + npd * (4 + CHOICES))) if nc or npd else None
        # (what _enter, _face and _update_poses do, on the new values at hand: resets are frequent)
        if nc:
            slot = u[:, :n_slots].argsort(axis=1)[:, :nc]     # distinct slots per row
            piece, s = self._slot_piece[slot], self._slot_s[slot]
            self.piece[rows], self.s[rows] = piece, s
            lo, hi = SPEED_RANGE_MPS
            self.speed[rows] = lo + (hi - lo) * u[:, n_slots:n_slots + nc]
            choice = u[:, n_slots + nc:n_slots + nc * (1 + CHOICES)].reshape(k, nc, CHOICES)
            self.choice[rows] = choice
            self.turns[rows] = 0
            self._enter_rows(rows, piece, choice[..., 0])
            self.x[rows, :nc], self.y[rows, :nc], self.h[rows, :nc] = self._locate(rows, s)
        if npd:
            v = u[:, n_slots + nc * (1 + CHOICES):].reshape(k, npd, 4 + CHOICES)
            crossing = (v[..., 0] * len(self.net.cx)).astype(np.int64)
            direction = np.where(v[..., 1] < 0.5, 1.0, -1.0)
            lateral = -direction * WALK_EDGE_M
            self.crossing[rows], self.direction[rows], self.lateral[rows] = crossing, direction, lateral
            self.wait[rows] = (WAIT_RANGE_S[1] - WAIT_RANGE_S[0]) * v[..., 2]
            self.walk[rows] = WALK_RANGE_MPS[0] + (WALK_RANGE_MPS[1] - WALK_RANGE_MPS[0]) * v[..., 3]
            self.waits[rows] = WAIT_RANGE_S[0] + (WAIT_RANGE_S[1] - WAIT_RANGE_S[0]) * v[..., 4:]
            self.walks[rows] = 0
            self.h[rows, nc:] = self._heading_of(crossing, direction)
            cx, cy, nx, ny = self._refresh_crossings(rows, crossing)
            self.x[rows, nc:] = cx + lateral * nx
            self.y[rows, nc:] = cy + lateral * ny

    def step(self, dt):
        """Move every row's movers by ``dt`` seconds."""
        if self.npd:
            walking = self.wait <= 0.0
            self.wait -= dt
            np.add(self.lateral, self.direction * self.walk * dt, out=self.lateral, where=walking)
            f = flat_where(self.direction * self.lateral >= WALK_EDGE_M)   # arrived
            if len(f):
                direction, lateral, wait = self.direction.ravel(), self.lateral.ravel(), self.wait.ravel()
                walks = self.walks.ravel()
                lateral[f] = direction[f] * WALK_EDGE_M
                direction[f] *= -1.0
                wait[f] = self.waits.reshape(-1, CHOICES)[f, walks[f] % CHOICES]
                walks[f] += 1
                self._face(f)
        if self.nc:
            self.s += self._speeds() * dt
            f = flat_where(self.s >= self.plen)
            while len(f):               # a piece is longer than a step: at most a few passes
                s, plen, piece = self.s.ravel(), self.plen.ravel(), self.piece.ravel()
                s[f] -= plen[f]
                piece[f] = self.nxt.ravel()[f]
                self.turns.ravel()[f] += 1
                self._enter(f)
                f = f[s[f] >= plen[f]]
        self._update_poses()

    def _refresh_crossings(self, rows, crossing):
        """Keep what the pedestrians of ``rows`` need of their crossings ``crossing`` (k,
        n_pedestrians); returns the crossings' points and normals ``cx, cy, nx, ny`` kept."""
        net = self.net
        self._ped_key[rows] = self._rows[rows] * self._n_cross + crossing
        kept = net.cx[crossing], net.cy[crossing], net.nx[crossing], net.ny[crossing]
        self._pcx[rows], self._pcy[rows], self._pnx[rows], self._pny[rows] = kept
        return kept

    def _refresh(self):
        """Remake everything kept of the movers' pieces and crossings from ``piece``, ``choice``,
        ``turns`` and ``crossing`` (after they were loaded or set by hand)."""
        if self.nc:
            self._enter(np.arange(self.n * self.nc))
        if self.npd:
            self._refresh_crossings(slice(None), self.crossing)

    def _enter(self, f):
        """Cache what cars ``f`` (flat indices into (N, n_traffic)) need of their piece and the next."""
        p = self.piece.ravel()[f]
        u = self.choice.reshape(-1, CHOICES)[f, self.turns.ravel()[f] % CHOICES]
        for name, value in zip(self._CACHE, self._of_piece(f // self.nc, p, u)):
            getattr(self, name).ravel()[f] = value

    def _enter_rows(self, rows, piece, u):
        """:meth:`_enter` for every car of ``rows`` (k,): on pieces ``piece`` (k, n_traffic),
        ``u`` the junction choices they use there."""
        for name, value in zip(self._CACHE, self._of_piece(rows[:, None], piece, u)):
            getattr(self, name)[rows] = value

    _CACHE = ("nxt", "plen", "cross_id", "cross_s", "_bucket", "_next_bucket", "_cross_key",
              "_spacing", "_last", "_base")

    def _of_piece(self, row, p, u):
        """What cars on pieces ``p`` of rows ``row`` (broadcasting) keep of them (see _CACHE),
        choosing their next piece with uniforms ``u``."""
        net = self.net
        nxt = net.successors.ravel()[net.successors.shape[1] * p + (u * net.n_successors[p]).astype(np.int64)]
        key = row * len(net.length)
        cross = net.crossing_of[p]
        return (nxt, net.length[p], cross, net.crossing_s[p], key + p, key + nxt,
                row * self._n_cross + cross % self._n_cross, net.spacing[p], net.nseg[p] - 1, net.base[p])

    def _face(self, f):
        """Turn pedestrians ``f`` (flat indices into (N, n_pedestrians)) the way they walk next."""
        r, j = np.divmod(f, self.npd)
        self.h[r, self.nc + j] = self._heading_of(self.crossing.ravel()[f], self.direction.ravel()[f])

    def _heading_of(self, crossing, direction):
        """The heading of pedestrians on ``crossing`` walking ``direction`` (+1 / -1 along its normal)."""
        return self._walk_heading[crossing + len(self.net.cx) * (direction > 0)]

    def _speeds(self):
        """(N, n_traffic) m/s: own speed, held back by the car ahead and occupied crossings."""
        n, nc = self.n, self.nc
        # The car ahead on the same piece or the next: sort all cars by (row, piece, s); the
        # next one in that order is the car ahead if it is on the same piece, and the first
        # of each (row, piece) group is the car a newcomer to that piece meets first.
        bucket = self._bucket.ravel()
        s_flat = self.s.ravel()
        order = (bucket * self._key_span + s_flat).argsort(kind="stable")
        b_sorted, s_sorted = bucket[order], s_flat[order]
        starts = np.empty(n * nc, dtype=bool)   # the first of its (row, piece) group
        starts[0] = True
        np.not_equal(b_sorted[1:], b_sorted[:-1], out=starts[1:])
        ahead = np.empty(n * nc)
        ahead[order[-1]] = np.inf
        gaps = s_sorted[1:] - s_sorted[:-1]
        gaps[starts[1:]] = np.inf
        ahead[order[:-1]] = gaps
        first, firsts = self._first, b_sorted[starts]     # (first is inf but where written here)
        first[firsts] = s_sorted[starts]
        on_next = first[self._next_bucket] + (self.plen - self.s)
        first[firsts] = np.inf
        gap = np.minimum(ahead.reshape(n, nc), on_next)
        v = np.minimum(self.speed, np.maximum((gap - CAR_LENGTH_M - MIN_GAP_M) / HEADWAY_S, 0.0))
        if self.npd:
            n_cross = self._n_cross
            occupied = np.zeros(n * n_cross, dtype=bool)
            on_road = np.abs(self.lateral) < KERB_M + PEDESTRIAN_RADIUS_M
            occupied[self._ped_key[on_road]] = True
            to_line = self.cross_s - self.s - CAR_LENGTH_M / 2 - STOP_BEFORE_CROSSING_M
            stop = occupied[self._cross_key] & (to_line >= 0.0)
            np.minimum(v, to_line / HEADWAY_S, out=v, where=stop)
        return v

    def _update_poses(self):
        """Recompute every row's positions (and cars' headings) after a step."""
        nc = self.nc
        if nc:
            self.x[:, :nc], self.y[:, :nc], self.h[:, :nc] = self._locate(slice(None), self.s)
        if self.npd:
            self.x[:, nc:] = self._pcx + self.lateral * self._pnx
            self.y[:, nc:] = self._pcy + self.lateral * self._pny

    def _locate(self, rows, s):
        """``RoadNetwork.locate`` of the cars of ``rows`` at ``s`` along their pieces, from
        the pieces' numbers kept in _enter."""
        net = self.net
        f = s / self._spacing[rows]
        i = np.minimum(f.astype(np.int64), self._last[rows])
        frac = f - i
        i += self._base[rows]
        return net.px[i] + frac * net.sx[i], net.py[i] + frac * net.sy[i], net.heading[i]

    def poses(self, x=None, y=None, h=None):
        """(N, M, 3) float64 ``x, y, heading`` of every row's movers, cars first (a new array;
        of the arrays ``x, y, h`` (N, M) when given)."""
        out = np.empty(self.x.shape + (3,))
        out[..., 0], out[..., 1], out[..., 2] = (self.x, self.y, self.h) if x is None else (x, y, h)
        return out

    def place(self, poses):
        """Put every row's movers at ``poses`` (N, M, 3) by hand (for tests and examples)."""
        poses = np.broadcast_to(np.asarray(poses, dtype=np.float64), (self.n, self.m, 3))
        self.x[:], self.y[:], self.h[:] = poses[..., 0], poses[..., 1], poses[..., 2]

    # -- sensing and collisions (qavoid.traffic_sensing) ------------------------------------
    def cast(self, origins, headings, offsets, max_range, rows=None, poses=None):
        """Ray distances to the movers: origins (k, 2), headings (k,), offsets (U,) -> (k, U).

        Rays leave the origin of row ``rows[i]`` (default: row i of all N) at ``headings[i] +
        offsets``; a ray that meets no mover within ``max_range`` reads ``max_range``, one
        starting inside a body reads 0. ``poses``, three (k, M) arrays ``x, y, heading``,
        gives the movers ray i meets in place of a row's (the batched step casts, in one
        call, its cars' rays at the movers they drove among and restarted cars' at new ones).
        """
        px, py, ph = self._posed(rows) if poses is None else poses
        return self._bodies.cast(px, py, ph, origins, headings, offsets, max_range)

    def collide(self, x, y, heading, length, width, rows=None):
        """Which mover each car body touches: (k,) int8, 0 none, 1 a car, 2 a pedestrian.

        The body is a ``length`` x ``width`` box centred at ``(x, y)`` with ``heading`` (k,),
        meeting the movers of row ``rows[i]`` (default: row i of all N); a car counts before a
        pedestrian when it touches both.
        """
        return self._bodies.collide(*self._posed(rows), x, y, heading, length, width)

    def clearance(self, rows, x, y):
        """How clear points (k, C) are of the movers of rows ``rows`` (k,), metres (k, C).

        The least over movers of distance minus a margin (10 m from a car, 4 m from a
        pedestrian); >= 0 means clear.
        """
        return self._bodies.clearance(self.x[rows], self.y[rows], x, y)

    def _posed(self, rows):
        """The movers' (x, y, heading) of ``rows`` (each (k, M)), or of every row for None."""
        return (self.x, self.y, self.h) if rows is None else (self.x[rows], self.y[rows], self.h[rows])

    # -- state (World.state_dict) ------------------------------------------------------------
    _STATE = ("piece", "s", "speed", "choice", "turns", "nxt", "plen", "cross_id", "cross_s",
              "crossing", "lateral", "direction", "wait", "walk", "waits", "walks", "x", "y", "h")

    def state_dict(self):
        """Every array that changes as the movers move or are drawn anew, by name (copies)."""
        return {name: getattr(self, name).copy() for name in self._STATE}

    # derived from the others, remade by _refresh on load: any value of the right shape is accepted
    _DERIVED = ("nxt", "plen", "cross_id", "cross_s")

    def check_state(self, state):
        """``state`` (name -> array, as :meth:`state_dict`) checked whole, as arrays to load.

        Shapes and dtypes as this Movers' own; pieces and crossings that exist; speeds,
        positions and times finite, speeds and drawn waits >= 0; choices in [0, 1]; directions +-1.
        The derived arrays (next piece, its length, crossing id and place, inf on a piece with
        no crossing) are remade from the others on load, so only their shapes are checked.
        Raises ValueError naming the entry.
        """
        out = {}
        for name in self._STATE:
            like, value = getattr(self, name), state.get(name)
            if value is None:
                raise ValueError(f"state has no entry 'movers.{name}'")
            value = np.asarray(value)
            kind_ok = value.dtype.kind in ("iu" if like.dtype.kind == "i" else "fiu")
            if value.shape != like.shape or not kind_ok:
                raise ValueError(f"state['movers.{name}'] must be an array of shape {like.shape} and "
                                 f"dtype {like.dtype}, got shape {value.shape} and dtype {value.dtype}")
            value = value.astype(like.dtype)
            if name not in self._DERIVED and value.dtype.kind == "f" and not np.isfinite(value).all():
                raise ValueError(f"state['movers.{name}'] must be finite")
            out[name] = value
        net = self.net
        for name, lo, hi in (("piece", 0, len(net.length) - 1), ("crossing", 0, len(net.cx) - 1),
                             ("speed", 0.0, np.inf),
                             ("turns", 0, np.inf), ("walks", 0, np.inf),
                             ("choice", 0.0, 1.0), ("waits", 0.0, np.inf)):
            v = out[name]
            if v.size and not ((v >= lo) & (v <= hi)).all():
                raise ValueError(f"state['movers.{name}'] must lie in [{lo}, {hi}], got {v!r}")
        if out["direction"].size and not np.isin(out["direction"], (-1.0, 1.0)).all():
            raise ValueError(f"state['movers.direction'] must be +1 or -1, got {out['direction']!r}")
        return out

    def load_state_dict(self, state):
        """Put back what :meth:`state_dict` returned (checked by :meth:`check_state` first)."""
        for name in self._STATE:
            getattr(self, name)[...] = state[name]
        self._refresh()
