"""The road network that other cars drive: lanes, junction turns, the one-way roundabout, crossings.

Built once from a :class:`~qavoid.layouts.Layout`. Traffic keeps to the **right** (as the
render's counter-clockwise roundabout arrows already say): a car heading along a road drives
1.75 m to the right of the centre line, and goes counter-clockwise round the roundabout.

The network is a graph of *pieces*, each a path sampled every ~0.25 m:

* a **lane**: one direction of one road between two junction mouths. Where a parked car or a
  bin stands in the lane, the path swerves towards the centre line just enough to pass it
  (0.1 m clear), ramping in and out at 0.3 m sideways per metre;
* a **connector**: through a plain junction, from the end of one lane to the start of a lane
  of another road (straight on, left or right; no U-turns), a cubic Bezier curve;
* the **ring** of a roundabout (radius 7.5 m, between the 4 m island and the 11 m outer kerb),
  cut into arcs at the points where cars join it (25 deg after each arm, counter-clockwise)
  and leave it (25 deg before each arm), with Bezier connectors onto and off it.

A piece's successors are the pieces a car may take at its end: the connectors of a lane's
junction, a connector's one lane, a ring arc's next arc and, at an exit point, the exit.

Each road also gets one pedestrian crossing, the place nearest its middle with no static
obstacle within 4 m along it.
"""

from dataclasses import dataclass

import numpy as np

from qavoid.layouts import JUNCTION_CLEAR_M, LANE_WIDTH_M, OBSTACLE, ROAD_WIDTH_M

LANE_OFFSET_M = LANE_WIDTH_M / 2   # a lane's centre, right of the road's centre line
CAR_LENGTH_M = 4.2                 # other cars (a little smaller than ours: they fit past vans)
CAR_WIDTH_M = 1.7
PLAIN_MOUTH_M = 5.0                # lanes stop this far from a plain junction's centre
ROUND_MOUTH_M = 12.0               # ... and from a roundabout's (its outer kerb is at 11 m)
RING_RADIUS_M = 7.5                # the path round the island
RING_MOUTH_RAD = np.radians(25.0)  # join / leave the ring this far after / before an arm
STEP_M = 0.25                      # path sampling
SWERVE_CLEAR_M = 0.1               # passing distance to a parked car or bin
SWERVE_SLOPE = 0.3                 # sideways metres per metre along, swerving in and out
CROSSING_CLEAR_M = 4.0             # no static obstacle this close along a road to its crossing
KERB_M = ROAD_WIDTH_M / 2


@dataclass
class RoadNetwork:
    """The pieces' sampled paths and how they connect.

    Attributes
    ----------
    points : (T, 2) float64, every piece's samples, piece ``p`` at ``base[p] .. base[p] + nseg[p]``
    step : (T, 2) float64, from each sample to the next (metres)
    heading : (T,) float64, heading (rad) of that step
    base, nseg : (P,) int64; spacing, length : (P,) float64 metres
    successors : (P, 3) int64, padded with -1; n_successors : (P,) int64
    is_lane : (P,) bool
    crossing_of : (P,) int64, the crossing on a lane (-1: none); crossing_s : (P,) float64,
        metres along the lane to it (inf: none)
    crossings : (C, 4) float64, ``x, y, nx, ny``: a point on the road's centre line and the
        unit normal a pedestrian walks along
    """

    points: np.ndarray
    step: np.ndarray
    heading: np.ndarray
    base: np.ndarray
    nseg: np.ndarray
    spacing: np.ndarray
    length: np.ndarray
    successors: np.ndarray
    n_successors: np.ndarray
    is_lane: np.ndarray
    crossing_of: np.ndarray
    crossing_s: np.ndarray
    crossings: np.ndarray

    def __post_init__(self):
        # 1-D columns: numpy gathers from 1-D tables far faster than rows of a 2-D one
        self.px, self.py = self.points[:, 0].copy(), self.points[:, 1].copy()
        self.sx, self.sy = self.step[:, 0].copy(), self.step[:, 1].copy()
        self.cx, self.cy, self.nx, self.ny = (self.crossings[:, k].copy() for k in range(4))

    def locate(self, piece, s):
        """Poses at ``s`` metres along ``piece`` (same-shape int and float arrays): x, y, heading."""
        f = s / self.spacing[piece]
        i = np.minimum(f.astype(np.int64), self.nseg[piece] - 1)
        frac = f - i
        i += self.base[piece]
        return self.px[i] + frac * self.sx[i], self.py[i] + frac * self.sy[i], self.heading[i]


def _bezier(p0, u0, p3, u3):
    """Cubic Bezier from p0 leaving along u0 to p3 arriving along u3, densely sampled (K, 2)."""
    k = 0.39 * np.hypot(*(p3 - p0))  # 0.39 chord: a quarter turn comes out close to a circle
    p1, p2 = p0 + k * u0, p3 - k * u3
    t = np.linspace(0.0, 1.0, 200)[:, None]
    return ((1 - t) ** 3) * p0 + 3 * ((1 - t) ** 2) * t * p1 + 3 * (1 - t) * t * t * p2 + t ** 3 * p3


def _resample(path):
    """A dense path (K, 2) resampled at equal steps of about STEP_M; returns (points, spacing)."""
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    n = max(1, int(np.ceil(arc[-1] / STEP_M)))
    s = np.linspace(0.0, arc[-1], n + 1)
    return np.stack([np.interp(s, arc, path[:, 0]), np.interp(s, arc, path[:, 1])], axis=1), arc[-1] / n


def _static_obstacles(layout):
    """Parked cars and bins as (corners (K, 2)) lists, for the lanes to swerve around."""
    shapes = [np.asarray(c, dtype=np.float64) for c in layout.obstacles]
    for (cx, cy, r), kind in zip(layout.circles, layout.circle_kind):
        if kind == OBSTACLE:
            a = np.linspace(0, 2 * np.pi, 16, endpoint=False)
            shapes.append(np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], axis=1))
    return shapes


def _lane_offsets(start, u, length, obstacles):
    """Sideways offset (right of the centre line) of a lane's samples, swerving around obstacles."""
    right = np.array([u[1], -u[0]])
    s = np.arange(0.0, length + STEP_M, STEP_M)
    need = np.full(len(s), LANE_OFFSET_M)
    centre = start - LANE_OFFSET_M * right          # the road's centre line at s = 0
    for shape in obstacles:
        along = (shape - centre) @ u
        side = (shape - centre) @ right
        if side.max() <= 0 or side.min() > KERB_M or along.max() < -CAR_LENGTH_M or \
                along.min() > length + CAR_LENGTH_M:
            continue                                 # not in this lane
        near = (s + CAR_LENGTH_M / 2 + SWERVE_CLEAR_M >= along.min()) & \
               (s - CAR_LENGTH_M / 2 - SWERVE_CLEAR_M <= along.max())
        need[near] = np.minimum(need[near], side.min() - CAR_WIDTH_M / 2 - SWERVE_CLEAR_M)
    # ramp in and out: the offset at s may not exceed the need at s' by more than the slope allows
    return s, np.min(need[None, :] + SWERVE_SLOPE * np.abs(s[:, None] - s[None, :]), axis=1)


def _crossing_along(centre, u, length, obstacles):
    """Metres along a road (from ``centre``) of its crossing: free of obstacles nearest the middle."""
    spans = []
    for shape in obstacles:
        along = (shape - centre) @ u
        side = (shape - centre) @ np.array([u[1], -u[0]])
        if np.abs(side).min() <= KERB_M and along.max() >= 0 and along.min() <= length:
            spans.append((along.min(), along.max()))
    candidates = length / 2 + np.concatenate([[0.0], np.repeat(np.arange(1, 200) * 0.5, 2) *
                                              np.tile([1.0, -1.0], 199)])
    for c in candidates:
        if JUNCTION_CLEAR_M <= c <= length - JUNCTION_CLEAR_M and \
                all(c < a - CROSSING_CLEAR_M or c > b + CROSSING_CLEAR_M for a, b in spans):
            return c
    return length / 2


def build_network(layout):
    """The :class:`RoadNetwork` of ``layout`` (deterministic: no randomness)."""
    obstacles = _static_obstacles(layout)
    rounds = {(round(float(cx), 6), round(float(cy), 6)) for cx, cy, _, _ in layout.roundabouts}
    paths, kinds, succ = [], [], []
    lanes_in, lanes_out = {}, {}      # junction -> [(piece, u)]
    crossings, crossing_of, crossing_s = [], [], []

    def mouth(j):
        return ROUND_MOUTH_M if j in rounds else PLAIN_MOUTH_M

    def add(path, kind):
        paths.append(path)
        kinds.append(kind)
        succ.append([])
        crossing_of.append(-1)
        crossing_s.append(np.inf)
        return len(paths) - 1

    for x1, y1, x2, y2 in layout.roads:
        u = np.array([x2 - x1, y2 - y1]) / np.hypot(x2 - x1, y2 - y1)
        a = np.array([x1, y1]) - JUNCTION_CLEAR_M * u          # the two junction centres
        b = np.array([x2, y2]) + JUNCTION_CLEAR_M * u
        ja, jb = (tuple(np.round(a, 6)), tuple(np.round(b, 6)))
        road_len = np.hypot(*(b - a))
        c_along = _crossing_along(a, u, road_len, obstacles)
        crossings.append((*(a + c_along * u), -u[1], u[0]))
        for p, q, jp, jq, d in ((a, b, ja, jb, u), (b, a, jb, ja, -u)):
            right = np.array([d[1], -d[0]])
            start = p + mouth(jp) * d + LANE_OFFSET_M * right
            length = road_len - mouth(jp) - mouth(jq)
            s, off = _lane_offsets(start, d, length, obstacles)
            path = p + mouth(jp) * d + s[:, None] * d + off[:, None] * right
            piece = add(path, "lane")
            along = c_along if d is u else road_len - c_along
            crossing_of[piece], crossing_s[piece] = len(crossings) - 1, along - mouth(jp)
            lanes_out.setdefault(jp, []).append((piece, d))
            lanes_in.setdefault(jq, []).append((piece, d))

    for j, incoming in lanes_in.items():
        if j in rounds:
            _roundabout(j, incoming, lanes_out[j], paths, add, succ)
            continue
        for lane_in, u_in in incoming:
            for lane_out, u_out in lanes_out[j]:
                if np.dot(u_in, u_out) < -0.5:
                    continue                                   # no U-turns
                c = add(_bezier(paths[lane_in][-1], u_in, paths[lane_out][0], u_out), "connector")
                succ[lane_in].append(c)
                succ[c].append(lane_out)
    return _pack(paths, kinds, succ, crossing_of, crossing_s, crossings)


def _roundabout(j, incoming, outgoing, paths, add, succ):
    """Ring arcs and connectors of the roundabout at junction ``j``, counter-clockwise."""
    centre = np.array(j)
    ring_point = lambda t: centre + RING_RADIUS_M * np.array([np.cos(t), np.sin(t)])  # noqa: E731
    tangent = lambda t: np.array([-np.sin(t), np.cos(t)])                              # noqa: E731
    events = []    # (angle on the ring, "in"/"out", lane)
    for lane, u in incoming:
        events.append((np.arctan2(-u[1], -u[0]) + RING_MOUTH_RAD, "in", lane))
    for lane, u in outgoing:
        events.append((np.arctan2(u[1], u[0]) - RING_MOUTH_RAD, "out", lane))
    events = sorted(((t % (2 * np.pi), kind, lane) for t, kind, lane in events), key=lambda e: e[0])
    arcs = []
    for k, (t0, kind, lane) in enumerate(events):
        t1 = events[(k + 1) % len(events)][0]
        t1 += 2 * np.pi if t1 <= t0 else 0.0
        ts = np.linspace(t0, t1, 100)
        arcs.append(add(centre + RING_RADIUS_M * np.stack([np.cos(ts), np.sin(ts)], axis=1), "ring"))
    for k, (t, kind, lane) in enumerate(events):
        arc_in, arc_out = arcs[k - 1], arcs[k]    # the arc ending here and the one starting here
        succ[arc_in].append(arc_out)
        if kind == "in":
            u = incoming[[lane_ for lane_, _ in incoming].index(lane)][1]
            c = add(_bezier(paths[lane][-1], u, ring_point(t), tangent(t)), "connector")
            succ[lane].append(c)
            succ[c].append(arc_out)
        else:
            u = outgoing[[lane_ for lane_, _ in outgoing].index(lane)][1]
            c = add(_bezier(ring_point(t), tangent(t), paths[lane][0], u), "connector")
            succ[arc_in].append(c)
            succ[c].append(lane)


def _pack(paths, kinds, succ, crossing_of, crossing_s, crossings):
    points, spacing, nseg, base = [], [], [], []
    total = 0
    for path in paths:
        pts, step = _resample(path)
        base.append(total)
        nseg.append(len(pts) - 1)
        spacing.append(step)
        points.append(pts)
        total += len(pts)
    points = np.concatenate(points)
    d = np.diff(points, axis=0, append=points[-1:])
    heading = np.arctan2(d[:, 1], d[:, 0])
    heading[np.array(base[1:] + [total]) - 1] = heading[np.array(base[1:] + [total]) - 2]
    successors = np.full((len(paths), 3), -1, dtype=np.int64)
    for p, s in enumerate(succ):
        successors[p, :len(s)] = s
    nseg = np.array(nseg, dtype=np.int64)
    spacing = np.array(spacing)
    return RoadNetwork(points=points, step=d, heading=heading, base=np.array(base, dtype=np.int64),
                       nseg=nseg, spacing=spacing, length=nseg * spacing, successors=successors,
                       n_successors=np.array([len(s) for s in succ], dtype=np.int64),
                       is_lane=np.array([k == "lane" for k in kinds]),
                       crossing_of=np.array(crossing_of, dtype=np.int64),
                       crossing_s=np.array(crossing_s, dtype=np.float64),
                       crossings=np.array(crossings, dtype=np.float64).reshape(-1, 4))
