"""Town layouts: roads, kerbs, parked cars and roundabouts, as segments and circles.

A layout is a street grid. Roads run along grid lines and are ``road_width_m`` wide (two
3.5 m lanes). Everything that is not road is a city block, whose outline is the black road
border (kerb). Each block corner next to a roundabout is cut back by an arc, so the car can
drive around the green island. Parked cars (red static obstacles) stand parallel to the kerb
in the kerbside lane; the test layout adds more of them, of different sizes, plus round
obstacles (bins, bollards, planters).

All coordinates are metres in the world frame: x east, y north. The layouts are built by
:func:`make_layout` from a fixed seed, so ``"train"`` and ``"test"`` are always the same
towns; ``"random"`` builds a new town from ``layout_seed``.

Shape kinds: ``BORDER = 0`` (kerbs, the outer wall and roundabout islands) and
``OBSTACLE = 1`` (parked cars and other static objects). The World reports a crash into a
border as ``"border"`` and into an obstacle as ``"obstacle"``.
"""

from dataclasses import dataclass, field

import numpy as np

BORDER = 0
OBSTACLE = 1

ROAD_WIDTH_M = 7.0          # two lanes of 3.5 m
LANE_WIDTH_M = 3.5
PARKED_CAR_M = (4.5, 1.8)   # length, width of an ordinary parked car
KERB_GAP_M = 0.3            # parked cars stand this far from the kerb
ISLAND_RADIUS_M = 4.0       # the roundabout's green island
RING_WIDTH_M = 7.0          # the carriageway around the island
JUNCTION_CLEAR_M = 14.0     # no parked car within this distance of a junction centre

LAYOUT_NAMES = ("train", "test", "random")


@dataclass
class Layout:
    """A town: what the car can hit and what is drawn.

    Attributes
    ----------
    name : str
    segments : (S, 4) float64, ``x1, y1, x2, y2`` of every straight edge (kerbs, walls, car sides)
    segment_kind : (S,) int64, BORDER or OBSTACLE
    circles : (C, 3) float64, ``cx, cy, r`` (roundabout islands, round obstacles)
    circle_kind : (C,) int64
    bounds : (xmin, ymin, xmax, ymax) of the whole town, metres
    blocks : list of (K, 2) arrays, city-block outlines (for drawing)
    obstacles : list of (4, 2) arrays, parked-car corners (for drawing)
    roundabouts : list of (cx, cy, island_r, outer_r)
    roads : (M, 4) road centre lines ``x1, y1, x2, y2`` between junctions, with the
        junction areas trimmed off (where start positions are drawn)
    """

    name: str
    segments: np.ndarray
    segment_kind: np.ndarray
    circles: np.ndarray
    circle_kind: np.ndarray
    bounds: tuple
    blocks: list = field(default_factory=list)
    obstacles: list = field(default_factory=list)
    roundabouts: list = field(default_factory=list)
    roads: np.ndarray = None


def _arc(cx, cy, r, a0, a1, n):
    t = np.linspace(a0, a1, n)
    return np.stack([cx + r * np.cos(t), cy + r * np.sin(t)], axis=1)


def _block_outline(x0, y0, x1, y1, roundabouts, n_arc=7):
    """Block rectangle, counter-clockwise, with corners near a roundabout cut by an arc."""
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    points = []
    for cx_, cy_ in corners:
        cut = None
        for rx, ry, _, outer in roundabouts:
            if np.hypot(cx_ - rx, cy_ - ry) < outer:
                cut = (rx, ry, outer)
        if cut is None:
            points.append((cx_, cy_))
            continue
        rx, ry, outer = cut
        # the corner sits inside the ring: replace it by the arc of radius `outer` that joins
        # the two block edges meeting at this corner
        dx, dy = cx_ - rx, cy_ - ry              # both of size about road_width / 2
        sx, sy = np.sign(dx), np.sign(dy)
        # where the arc meets the edge x = cx_ (vertical) and the edge y = cy_ (horizontal)
        on_vertical = np.array([dx, sy * np.sqrt(outer**2 - dx**2)])
        on_horizontal = np.array([sx * np.sqrt(outer**2 - dy**2), dy])
        a_v = np.arctan2(on_vertical[1], on_vertical[0])
        a_h = np.arctan2(on_horizontal[1], on_horizontal[0])
        # walk counter-clockwise around the block: the edge we arrive on comes first
        prev_x, prev_y = corners[(corners.index((cx_, cy_)) - 1) % 4]
        arriving_vertical = np.isclose(prev_x, cx_)
        a0, a1 = (a_v, a_h) if arriving_vertical else (a_h, a_v)
        if a1 - a0 > np.pi:
            a1 -= 2 * np.pi
        elif a0 - a1 > np.pi:
            a1 += 2 * np.pi
        points.extend(map(tuple, _arc(rx, ry, outer, a0, a1, n_arc)))
    return np.array(points, dtype=np.float64)


def _polygon_segments(poly):
    nxt = np.roll(poly, -1, axis=0)
    return np.concatenate([poly, nxt], axis=1)


def _rect_corners(cx, cy, heading, length, width):
    c, s = np.cos(heading), np.sin(heading)
    hl, hw = length / 2, width / 2
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.array([cx, cy])


def _parked_cars(xs, ys, roundabouts, rng, density, sizes, road_width):
    """Parked cars along every kerb of every road segment between junctions.

    Cars alternate sides irregularly; two cars facing each other across the road are kept
    at least ``length + 6 m`` apart along it, so a car can always get past.
    """
    placed = []  # (cx, cy, heading, length, width)
    half = road_width / 2
    junctions = [(x, y) for x in xs for y in ys]

    def near_junction(px, py):
        for jx, jy in junctions:
            if abs(px - jx) < JUNCTION_CLEAR_M and abs(py - jy) < JUNCTION_CLEAR_M:
                return True
        return False

    roads = []
    for y in ys:
        for xa, xb in zip(xs[:-1], xs[1:]):
            roads.append(((xa, y), (xb, y)))
    for x in xs:
        for ya, yb in zip(ys[:-1], ys[1:]):
            roads.append(((x, ya), (x, yb)))

    for (ax, ay), (bx, by) in roads:
        horizontal = ay == by
        length_road = abs(bx - ax) + abs(by - ay)
        along = np.array([bx - ax, by - ay]) / length_road
        normal = np.array([-along[1], along[0]])
        last_on_side = {1: -1e9, -1: -1e9}
        t = JUNCTION_CLEAR_M + rng.uniform(0, 8)
        while t < length_road - JUNCTION_CLEAR_M:
            if rng.random() < density:
                length, width = sizes[rng.integers(len(sizes))]
                side = 1 if rng.random() < 0.5 else -1
                # keep the road passable: no car opposite a recent one on the other side
                if t - last_on_side[-side] < length + 6.0:
                    side = -side if t - last_on_side[side] >= length + 6.0 else 0
                if side and t + length / 2 < length_road - JUNCTION_CLEAR_M:
                    offset = half - KERB_GAP_M - width / 2
                    cx, cy = np.array([ax, ay]) + along * (t + length / 2) + side * offset * normal
                    if not near_junction(cx, cy):
                        heading = 0.0 if horizontal else np.pi / 2
                        placed.append((cx, cy, heading, length, width))
                        last_on_side[side] = t + length
                    t += length + rng.uniform(4.0, 14.0)
                    continue
            t += rng.uniform(6.0, 16.0)
    return placed


def _spawn_roads(xs, ys, clear):
    """Road centre lines between junctions, trimmed by ``clear`` metres at each end."""
    roads = []
    for y in ys:
        for xa, xb in zip(xs[:-1], xs[1:]):
            roads.append((xa + clear, y, xb - clear, y))
    for x in xs:
        for ya, yb in zip(ys[:-1], ys[1:]):
            roads.append((x, ya + clear, x, yb - clear))
    return np.array(roads, dtype=np.float64)


def build_town(name, xs, ys, roundabout_at, seed, density, sizes, n_round_obstacles=0,
               road_width=ROAD_WIDTH_M):
    """Build a street-grid town.

    Parameters
    ----------
    xs, ys : increasing road centre-line coordinates (metres); roads run along every one,
        from the first to the last, so the network has no dead ends.
    roundabout_at : list of (i, j) grid indices of junctions that get a roundabout.
    seed : int, for the placement of parked cars and round obstacles.
    density : probability that a kerb slot holds a parked car.
    sizes : list of (length, width) of parked vehicles to draw from.
    n_round_obstacles : bins / bollards (circles of radius 0.3-0.8 m) placed at the kerb.
    """
    rng = np.random.default_rng(seed)
    xs = np.asarray(xs, dtype=np.float64)
    ys = np.asarray(ys, dtype=np.float64)
    half = road_width / 2
    roundabouts = [(xs[i], ys[j], ISLAND_RADIUS_M, ISLAND_RADIUS_M + RING_WIDTH_M)
                   for i, j in roundabout_at]

    blocks = []
    for xa, xb in zip(xs[:-1], xs[1:]):
        for ya, yb in zip(ys[:-1], ys[1:]):
            blocks.append(_block_outline(xa + half, ya + half, xb - half, yb - half, roundabouts))
    bounds = (xs[0] - half, ys[0] - half, xs[-1] + half, ys[-1] + half)
    x0, y0, x1, y1 = bounds
    outer = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])

    segs = [_polygon_segments(b) for b in blocks] + [_polygon_segments(outer)]
    kinds = [np.full(len(s), BORDER) for s in segs]

    cars = _parked_cars(xs, ys, roundabouts, rng, density, sizes, road_width)
    obstacles = [_rect_corners(*c) for c in cars]
    for corners in obstacles:
        segs.append(_polygon_segments(corners))
        kinds.append(np.full(4, OBSTACLE))

    circles = [(rx, ry, ri) for rx, ry, ri, _ in roundabouts]
    circle_kind = [BORDER] * len(circles)
    # round obstacles at the kerb, away from junctions and parked cars
    roads = _spawn_roads(xs, ys, JUNCTION_CLEAR_M)
    tries = 0
    while n_round_obstacles > 0 and tries < 1000:
        tries += 1
        rx1, ry1, rx2, ry2 = roads[rng.integers(len(roads))]
        t = rng.uniform(0, 1)
        px, py = rx1 + t * (rx2 - rx1), ry1 + t * (ry2 - ry1)
        r = rng.uniform(0.3, 0.8)
        side = rng.choice([-1.0, 1.0])
        offset = half - KERB_GAP_M - r
        if ry1 == ry2:
            py += side * offset
        else:
            px += side * offset
        if any(np.hypot(px - c[0], py - c[1]) < 8.0 for c in cars) or \
           any(np.hypot(px - c[0], py - c[1]) < 10.0 for c in circles):
            continue
        circles.append((px, py, r))
        circle_kind.append(OBSTACLE)
        n_round_obstacles -= 1

    return Layout(
        name=name,
        segments=np.concatenate(segs).astype(np.float64),
        segment_kind=np.concatenate(kinds).astype(np.int64),
        circles=np.array(circles, dtype=np.float64).reshape(-1, 3),
        circle_kind=np.array(circle_kind, dtype=np.int64),
        bounds=tuple(float(b) for b in bounds),
        blocks=blocks,
        obstacles=obstacles,
        roundabouts=roundabouts,
        roads=_spawn_roads(xs, ys, JUNCTION_CLEAR_M),
    )


def make_layout(name, layout_seed=None):
    """The named town.

    ``"train"`` (the paper's Fig. 3): a 2 x 2-block town, 130 m x 110 m, roads 7 m wide,
    ordinary parked cars (4.5 m x 1.8 m) along the kerbs and a roundabout at the central
    junction. ``"test"`` (the paper's Fig. 5): a different 3 x 2-block town with about twice
    as many static obstacles, of different sizes (small cars, cars, vans) plus round bins
    and bollards, and a roundabout. ``"random"``: a town drawn from ``layout_seed``.
    """
    if name == "train":
        return build_town("train", xs=[0, 65, 130], ys=[0, 55, 110], roundabout_at=[(1, 1)],
                          seed=2018, density=0.35, sizes=[PARKED_CAR_M])
    if name == "test":
        return build_town("test", xs=[0, 60, 120, 180], ys=[0, 55, 110],
                          roundabout_at=[(1, 1)], seed=5, density=0.55,
                          sizes=[(3.6, 1.6), PARKED_CAR_M, (5.2, 2.0), (6.0, 2.2)],
                          n_round_obstacles=12)
    if name == "random":
        rng = np.random.default_rng(layout_seed)
        nx, ny = rng.integers(3, 5), rng.integers(3, 5)
        xs = np.concatenate([[0], np.cumsum(rng.uniform(45, 75, nx - 1))]).round()
        ys = np.concatenate([[0], np.cumsum(rng.uniform(45, 75, ny - 1))]).round()
        ra = [(int(rng.integers(1, nx - 1)) if nx > 2 else 0, int(rng.integers(1, ny - 1)) if ny > 2 else 0)]
        return build_town("random", xs, ys, ra, seed=int(rng.integers(2**31)),
                          density=float(rng.uniform(0.25, 0.55)),
                          sizes=[(3.6, 1.6), PARKED_CAR_M, (5.2, 2.0)],
                          n_round_obstacles=int(rng.integers(0, 10)))
    raise ValueError(f"layout must be one of {LAYOUT_NAMES}, got {name!r}")
