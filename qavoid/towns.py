"""The towns a World drives: one town, or a pool of random towns, and their start poses.

A World with option ``towns=T`` (``layout="random"``) holds the towns of layout seeds
``layout_seed ... layout_seed + T - 1``; each episode starts in one of them. The engine keeps
every car's pose in its own town's coordinates (what ``info["pose"]`` shows) and queries one
:class:`~qavoid.scene.Scene` holding every town: town ``k`` is shifted by ``offsets[k]`` and
the towns stand so far apart (``2 (max_range + cell)`` metres and more) that no ray or car body
reaches from one into another, so the merged Scene answers each car exactly as its own town's
would, and a batch of cars in many towns costs one query. numpy only.
"""
import functools
import math

import numpy as np

from qavoid.kinematics import front
from qavoid.layouts import make_layout
from qavoid.geometry import point_in_polygon
from qavoid.scene import Scene

START_POOL = 4096  # valid start poses drawn once per town; a reset picks one at random


def shared_towns(layout, layout_seed, towns, max_range, car_length, car_width):
    """The :class:`Towns` of these settings. One town's is built once per process and shared,
    read-only, by every World on it (up to 32 towns are kept), and so is a pool of up to 16
    towns (the last 4 pools); a larger pool is built for its World.

    Building a town (its Scene's grid index and its start pool) costs as much CPU as 400-850
    steps of one car, and 2-3 MB; a process that makes many Worlds of one town (an
    experiment's training, test and check Worlds, a test suite) makes it once. What a World
    changes is its own (cars, generator, renderers), never its town's: the shared arrays are
    read-only.
    """
    if towns > 16:
        return Towns(layout, layout_seed, towns, max_range, car_length, car_width)
    seed = layout_seed if layout == "random" else None      # the fixed layouts have no seed
    key = (layout, seed, float(max_range), float(car_length), float(car_width))
    return _one_town(*key) if towns == 1 else _small_pool(*key, towns)


def _read_only(town):
    for value in vars(town).values():
        if isinstance(value, np.ndarray):
            value.setflags(write=False)
    return town


@functools.lru_cache(maxsize=32)
def _one_town(layout, layout_seed, max_range, car_length, car_width):
    return _read_only(Towns(layout, layout_seed, 1, max_range, car_length, car_width))


@functools.lru_cache(maxsize=4)      # a pool of 16 towns holds ~33 MB, ~9 MB more a sensor fan
def _small_pool(layout, layout_seed, max_range, car_length, car_width, towns):
    return _read_only(Towns(layout, layout_seed, towns, max_range, car_length, car_width))


class Towns:
    """The town pool: layouts, their offsets in the merged Scene, and start poses.

    Attributes: ``layouts`` (list of :class:`~qavoid.layouts.Layout`), ``seeds`` (their layout
    seeds, None for the fixed layouts), ``offsets`` ((T, 2) metres, or None for one town),
    ``scene`` (the merged :class:`~qavoid.scene.Scene`), ``starts`` ((M, 3) start poses in their
    towns' coordinates), ``start_town`` (M,), ``first`` and ``count`` (T,): town k's starts are
    ``starts[first[k]:first[k] + count[k]]``.
    """

    def __init__(self, layout, layout_seed, towns, max_range, car_length, car_width):
        self.car_length, self.car_width = car_length, car_width
        self._fans = {}   # start_fan's results by the rays' offsets
        if layout == "random":
            self.seeds = [layout_seed + k for k in range(towns)]
            self.layouts = [make_layout("random", s) for s in self.seeds]
        else:
            self.seeds = [None]
            self.layouts = [make_layout(layout)]
        self.n = len(self.layouts)
        if self.n == 1:
            lay = self.layouts[0]
            self.offsets = None
            self.scene = Scene(lay.segments, lay.circles, max_range,
                               segment_kind=lay.segment_kind, circle_kind=lay.circle_kind)
        else:
            self.offsets, cell = _place(self.layouts, max_range)
            shift = [self.offsets[k] for k in range(self.n)]
            segs = np.concatenate([lay.segments + np.tile(o, 2) for lay, o in zip(self.layouts, shift)])
            circs = np.concatenate([lay.circles + np.append(o, 0.0) for lay, o in zip(self.layouts, shift)])
            self.scene = Scene(segs, circs, max_range, cell=cell,
                               segment_kind=np.concatenate([lay.segment_kind for lay in self.layouts]),
                               circle_kind=np.concatenate([lay.circle_kind for lay in self.layouts]),
                               groups=[(len(lay.segments), len(lay.circles)) for lay in self.layouts])
        pools = [self._start_pool(k) for k in range(self.n)]
        self.count = np.array([len(p) for p in pools], dtype=np.int64)
        self.first = np.cumsum(self.count) - self.count
        self.starts = np.concatenate(pools)
        self.start_town = np.repeat(np.arange(self.n), self.count)

    def start_fan(self, offsets):
        """The sensors' origins (M, 2) at every start pose and the noise-free distances (M, R)
        along rays ``offsets`` (R,) relative to the heading: computed once per fan (a reset
        looks a start's readings up instead of casting). Read-only arrays."""
        key = np.asarray(offsets, dtype=np.float64).tobytes()
        fans = self._fans
        if key not in fans:
            st = self.starts
            origins = np.stack(front(st[:, 0], st[:, 1], st[:, 2], self.car_length), axis=1)
            distances = self.scene.cast_fan(self.shift(origins, self.start_town), st[:, 2], offsets)
            for a in (origins, distances):
                a.setflags(write=False)
            fans[key] = origins, distances
        return fans[key]

    def shift(self, xy, town):
        """Points ``xy`` (k, 2) of towns ``town`` (k,) in the merged Scene's coordinates."""
        return xy if self.offsets is None else xy + self.offsets[town]

    def draw_starts(self, rng, k):
        """Indices (k,) into :attr:`starts` of k new episodes' starts, drawn with ``rng``.

        One town: one draw among its starts. A pool: a town, then a start in it.
        """
        if self.n == 1:
            return rng.integers(len(self.starts), size=k)
        town = rng.integers(self.n, size=k)
        return self.first[town] + rng.integers(self.count[town])

    def check_drivable(self, pose, town, static_code):
        """Refuse (ValueError) a start pose off the roads of town ``town``: in a block, an
        obstacle, or out of town. ``static_code`` is the crash code of the pose's body."""
        from qavoid.actions import COLLISION_NAMES, NO_CRASH

        lay = self.layouts[town]
        x, y, _ = pose.tolist()
        x0, y0, x1, y1 = lay.bounds
        inside = [outline for outline in lay.blocks + lay.obstacles if point_in_polygon(x, y, outline)]
        cx, cy, r = lay.circles.T if len(lay.circles) else np.zeros((3, 0))
        if not (x0 < x < x1 and y0 < y < y1):
            where = f"outside the town {lay.bounds}"
        elif inside or np.any(np.hypot(cx - x, cy - y) < r):
            where = "inside a city block or an obstacle"
        elif static_code != NO_CRASH:
            where = f"touching the {COLLISION_NAMES[static_code]}"
        else:
            return
        raise ValueError(f"options['pose'] {tuple(pose.tolist())} is {where}: a start pose "
                         f"must put the car's body on the road, touching nothing")

    def _start_pool(self, town):
        """Valid start poses (M, 3) of one town: on a road centre line, heading along it, clear ahead.

        Drawn once per town from a fixed seed, so every World on this layout shares them: the
        first START_POOL valid poses of :meth:`start_candidates`, in the order drawn (see
        :meth:`valid_starts`).
        """
        poses = self.start_candidates(town)
        # in a town about 70-80% of the candidates are valid, so the first chunk usually suffices
        valid, chunk = [], START_POOL * 3 // 2
        for lo in range(0, len(poses), chunk):
            c = poses[lo:lo + chunk]
            valid.append(c[self.valid_starts(c, town)])
            if sum(map(len, valid)) >= START_POOL:
                break
        pool = np.concatenate(valid)[:START_POOL]
        if len(pool) == 0:
            raise RuntimeError(f"layout {self.layouts[town].name!r} has no valid start position")
        return pool

    def start_candidates(self, town):
        """The (4 START_POOL, 3) poses the start pool of ``town`` is chosen from, in its own coordinates.

        Points on the road centre lines (drawn in proportion to their length), up to 1 m to
        either side, heading along the road either way (with 0.05 rad of noise); from a
        generator of fixed seed, so the same every time.
        """
        lay = self.layouts[town]
        rng = np.random.default_rng(7)
        roads = lay.roads
        lengths = np.hypot(roads[:, 2] - roads[:, 0], roads[:, 3] - roads[:, 1])
        m = 4 * START_POOL
        which = rng.choice(len(roads), size=m, p=lengths / lengths.sum())
        t = rng.random(m)
        r = roads[which]
        along = np.arctan2(r[:, 3] - r[:, 1], r[:, 2] - r[:, 0])
        lateral = rng.uniform(-1.0, 1.0, m)
        x = r[:, 0] + t * (r[:, 2] - r[:, 0]) - lateral * np.sin(along)
        y = r[:, 1] + t * (r[:, 3] - r[:, 1]) + lateral * np.cos(along)
        heading = along + np.where(rng.random(m) < 0.5, 0.0, np.pi) + rng.normal(0, 0.05, m)
        heading = (heading + np.pi) % (2 * np.pi) - np.pi
        return np.stack([x, y, heading], axis=1)

    def valid_starts(self, poses, town):
        """(N,) bool: which of ``poses`` (N, 3) of ``town`` may start an episode.

        A pose is valid when a car 1 m longer and wider than ours touches nothing there and
        its three rays straight ahead and 0.2 rad to either side meet nothing within 8 m. Each
        pose's answer depends on it alone.
        """
        where = np.full(len(poses), town)
        ok = self.scene.collide_boxes(self.shift(poses[:, :2], where), poses[:, 2],
                                      self.car_length + 1.0, self.car_width + 1.0) < 0
        free = poses[ok]
        ahead = self.scene.cast(self.shift(np.stack(front(free[:, 0], free[:, 1], free[:, 2], self.car_length),
                                                    axis=1), where[ok]),
                                free[:, 2:3] + np.array([[-0.2, 0.0, 0.2]]))
        ok[ok] = ahead.min(axis=1) > 8.0
        return ok


def _place(layouts, max_range):
    """Offsets (T, 2) that set the towns on a square grid, far enough apart, and the Scene's cell.

    The Scene lists, per grid cell, the shapes within ``max_range`` plus a cell's half-diagonal
    of its centre; two towns whose bounding boxes are more than twice that apart never share a
    cell's list. The cell grows with the whole scene's size (at most ~300 cells a side), and
    the gap with the cell, so the two are settled together.
    """
    t = len(layouts)
    cols = math.ceil(math.sqrt(t))
    rows = math.ceil(t / cols)
    lo = np.array([lay.bounds[:2] for lay in layouts])
    size = np.array([[lay.bounds[2] - lay.bounds[0], lay.bounds[3] - lay.bounds[1]] for lay in layouts]).max(axis=0)
    cell = max_range / 4
    for _ in range(4):
        gap = 2 * (max_range + cell) + 10.0
        pitch = size + gap
        extent = float(max(cols * pitch[0], rows * pitch[1]))
        cell = max(max_range / 4, (extent + 2 * max_range) / 300)
    gap = 2 * (max_range + cell) + 10.0
    pitch = size + gap
    k = np.arange(t)
    grid = np.stack([k % cols, k // cols], axis=1) * pitch
    return grid - lo, cell
