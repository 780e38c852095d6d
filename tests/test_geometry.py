"""Ray casting and box collisions against scalar pure-Python references written here.

The references loop over rays and shapes and use the textbook formulas (Cramer's rule on
the 2x2 ray-segment system, the ray-circle quadratic, segment-segment orientation tests),
independently of the vectorised code in qavoid.geometry.
"""
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from qavoid.geometry import cast_rays, cast_rays_allpairs
from qavoid.scene import Scene

INF = math.inf
EMPTY_SEGS = np.zeros((0, 4))
EMPTY_CIRCS = np.zeros((0, 3))


# ----------------------------------------------------------------------------------
# scalar references
# ----------------------------------------------------------------------------------

class Ambiguous(Exception):
    """The ray passes within rounding of a hit/miss boundary: any answer is fair."""


def ref_ray_segment(px, py, ang, x1, y1, x2, y2, tol=1e-9):
    """Distance to the segment along the ray by Cramer's rule (inf if missed)."""
    dx, dy = math.cos(ang), math.sin(ang)
    ex, ey = x2 - x1, y2 - y1
    rx, ry = x1 - px, y1 - py
    # [dx -ex; dy -ey] [t; u] = [rx; ry]
    det = dx * (-ey) - (-ex) * dy
    if det == 0:
        if rx * dy - ry * dx != 0:
            return INF                             # parallel, off the ray's line
        ta, tb = rx * dx + ry * dy, (x2 - px) * dx + (y2 - py) * dy
        if max(ta, tb) < 0:
            return INF
        return max(min(ta, tb), 0.0)               # collinear: nearest point ahead
    scale = math.hypot(ex, ey)
    if abs(det) < tol * max(scale, 1):
        side_a, side_b = rx * dy - ry * dx, (x2 - px) * dy - (y2 - py) * dx
        if min(abs(side_a), abs(side_b)) > 1e-6 and (side_a > 0) == (side_b > 0):
            return INF                             # nearly parallel, clearly off the line
        raise Ambiguous("nearly parallel, near the ray's line")
    t = (rx * (-ey) - (-ex) * ry) / det
    u = (dx * ry - rx * dy) / det
    slack = tol * (1 + abs(t) + math.hypot(rx, ry))
    margin = min(t, u * scale, (1 - u) * scale)    # >= 0: hit
    if abs(margin) < slack:
        raise Ambiguous("grazing an endpoint or starting on the segment")
    return t if margin > 0 else INF


def ref_ray_circle(px, py, ang, cx, cy, r, tol=1e-9):
    """Distance to the circle along the ray from the quadratic (inf if missed)."""
    dx, dy = math.cos(ang), math.sin(ang)
    # |p + t d - c|^2 = r^2  ->  t^2 + B t + K = 0
    B = 2 * (dx * (px - cx) + dy * (py - cy))
    K = (px - cx) ** 2 + (py - cy) ** 2 - r * r
    scale = 1 + r * r + (px - cx) ** 2 + (py - cy) ** 2
    if K <= 0:
        if K > -tol * scale and B > 0:
            raise Ambiguous("on the boundary")
        return 0.0                                 # inside or on the circle
    disc = B * B - 4 * K
    if abs(disc) < tol * scale * 4 or abs(K) < tol * scale:
        raise Ambiguous("tangent or on the boundary")
    if disc < 0:
        return INF
    t1 = (-B - math.sqrt(disc)) / 2
    return t1 if t1 >= 0 else INF


def ref_cast(origins, angles, segments, circles, max_range):
    """(N, R) nested lists of float distances, None where the ray is ambiguous."""
    out = []
    for (px, py), row in zip(np.asarray(origins, float), np.asarray(angles, float)):
        out_row = []
        for ang in row:
            try:
                d = min([ref_ray_segment(px, py, ang, *s) for s in np.asarray(segments, float)]
                        + [ref_ray_circle(px, py, ang, *c) for c in np.asarray(circles, float)]
                        + [max_range])
                out_row.append(min(d, max_range))
            except Ambiguous:
                out_row.append(None)
        out.append(out_row)
    return out


def assert_matches_ref(got, ref, rtol=1e-9, atol=1e-9):
    got = np.asarray(got, dtype=float)
    for n, row in enumerate(ref):
        for r, want in enumerate(row):
            if want is not None:
                assert got[n, r] == pytest.approx(want, rel=rtol, abs=atol), (n, r, got[n, r], want)


def orient(ax, ay, bx, by, cx, cy):
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


def segments_intersect(p1, p2, q1, q2):
    """Closed segments p1p2 and q1q2 share a point (orientation tests)."""
    d1, d2 = orient(*q1, *q2, *p1), orient(*q1, *q2, *p2)
    d3, d4 = orient(*p1, *p2, *q1), orient(*p1, *p2, *q2)

    def on(a, b, c):   # c collinear with ab: within the bounding box?
        return min(a[0], b[0]) <= c[0] <= max(a[0], b[0]) and min(a[1], b[1]) <= c[1] <= max(a[1], b[1])

    if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and d1 and d2 and d3 and d4:
        return True
    return ((d1 == 0 and on(q1, q2, p1)) or (d2 == 0 and on(q1, q2, p2))
            or (d3 == 0 and on(p1, p2, q1)) or (d4 == 0 and on(p1, p2, q2)))


def ref_box_kind(center, heading, length, width, segments, circles, seg_kind, circ_kind):
    """Largest kind touched by the box, by point-in-box and edge-crossing tests."""
    cx, cy = center
    c, s = math.cos(heading), math.sin(heading)
    hl, hw = length / 2, width / 2
    corners = [(cx + c * a - s * b, cy + s * a + c * b)
               for a, b in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))]

    def local(x, y):
        return c * (x - cx) + s * (y - cy), -s * (x - cx) + c * (y - cy)

    def inside(x, y):
        lx, ly = local(x, y)
        return abs(lx) <= hl and abs(ly) <= hw

    best = -1
    for (x1, y1, x2, y2), kind in zip(segments, seg_kind):
        touch = inside(x1, y1) or inside(x2, y2) or any(
            segments_intersect((x1, y1), (x2, y2), corners[i], corners[(i + 1) % 4]) for i in range(4))
        if touch:
            best = max(best, int(kind))
    for (x, y, r), kind in zip(circles, circ_kind):
        lx, ly = local(x, y)
        qx, qy = max(abs(lx) - hl, 0.0), max(abs(ly) - hw, 0.0)
        if math.hypot(qx, qy) <= r:
            best = max(best, int(kind))
    return best


def random_scene(rng, n_segs, n_circs, extent=40.0):
    starts = rng.uniform(-extent, extent, (n_segs, 2))
    segs = np.concatenate([starts, starts + rng.normal(0, 8, (n_segs, 2))], axis=1)
    circs = np.concatenate([rng.uniform(-extent, extent, (n_circs, 2)),
                            rng.uniform(0.2, 4, (n_circs, 1))], axis=1)
    return segs, circs


def all_casts(origins, angles, segs, circs, max_range, **scene_options):
    """The four ways to cast: cast_rays, all-pairs, Scene batched, Scene one car at a time."""
    scene = Scene(segs, circs, max_range, **scene_options)
    one_by_one = np.concatenate([scene.cast(origins[i:i + 1], angles[i:i + 1])
                                 for i in range(len(origins))]) if len(origins) else None
    return {"cast_rays": cast_rays(origins, angles, segs, circs, max_range),
            "allpairs": cast_rays_allpairs(origins, angles, segs, circs, max_range),
            "scene": scene.cast(origins, angles), "scene_one": one_by_one}


# ----------------------------------------------------------------------------------
# ray casting: random scenes against the reference
# ----------------------------------------------------------------------------------

coord = st.floats(-30, 30, allow_nan=False, allow_infinity=False)


# coord draws subnormal numbers too: a segment 1e-308 m long makes a ray's distance overflow to
# inf (numpy warns), which reads as no hit, as the reference says; a town's segments are metres long
@pytest.mark.filterwarnings("ignore:overflow encountered in divide:RuntimeWarning")
@settings(max_examples=60, deadline=None)
@given(segs=st.lists(st.tuples(coord, coord, coord, coord), max_size=6),
       circs=st.lists(st.tuples(coord, coord, st.floats(0, 8)), max_size=4),
       origins=st.lists(st.tuples(coord, coord), min_size=1, max_size=3),
       angles=st.lists(st.floats(-10, 10), min_size=1, max_size=4),
       cell=st.sampled_from([None, 1.0, 7.0, 50.0]))
def test_all_implementations_match_the_scalar_reference_on_random_scenes(segs, circs, origins,
                                                                         angles, cell):
    segs = np.array(segs, float).reshape(-1, 4)
    circs = np.array(circs, float).reshape(-1, 3)
    origins = np.array(origins, float)
    angles = np.tile(np.array(angles), (len(origins), 1)) + np.arange(len(origins))[:, None]
    ref = ref_cast(origins, angles, segs, circs, 25.0)
    assume(any(d is not None for row in ref for d in row))
    for name, got in all_casts(origins, angles, segs, circs, 25.0, cell=cell).items():
        assert got.shape == angles.shape, name
        assert_matches_ref(got, ref)


@pytest.mark.parametrize("seed", range(6))
def test_scene_matches_allpairs_and_reference_on_seeded_random_scenes(seed):
    rng = np.random.default_rng(seed)
    segs, circs = random_scene(rng, rng.integers(0, 120), rng.integers(0, 15))
    origins = rng.uniform(-90, 90, (40, 2))           # some outside the grid
    angles = rng.uniform(-7, 7, (40, 9))
    casts = all_casts(origins, angles, segs, circs, 30.0, cell=float(rng.uniform(1, 15)))
    for name in ("scene", "scene_one", "cast_rays"):
        np.testing.assert_allclose(casts[name], casts["allpairs"], rtol=1e-9, atol=1e-9, err_msg=name)
    assert_matches_ref(casts["allpairs"][:8], ref_cast(origins[:8], angles[:8], segs, circs, 30.0))
    assert (casts["scene"] <= 30.0).all() and (casts["scene"] >= 0).all()


# ----------------------------------------------------------------------------------
# hand-computed cases
# ----------------------------------------------------------------------------------

def cast_all_ways(origins, angles, segs, circs, max_range=30.0):
    casts = all_casts(np.array(origins, float), np.array(angles, float),
                      np.array(segs, float).reshape(-1, 4), np.array(circs, float).reshape(-1, 3),
                      max_range)
    return casts.values()


def test_ray_hits_a_wall_5_m_ahead():
    for got in cast_all_ways([[0, 0]], [[0.0]], [[5, -1, 5, 1]], EMPTY_CIRCS):
        assert got[0, 0] == pytest.approx(5.0)


def test_ray_hits_a_wall_at_an_angle():
    # wall x = 4; ray at 60 deg from (0, 0): hits at 4 / cos 60 = 8 m
    for got in cast_all_ways([[0, 0]], [[math.pi / 3]], [[4, -20, 4, 20]], EMPTY_CIRCS):
        assert got[0, 0] == pytest.approx(8.0)


def test_ray_hits_a_circle_at_the_near_root():
    # circle centre (10, 1), r = 2; ray along +x: 10 - sqrt(4 - 1)
    for got in cast_all_ways([[0, 0]], [[0.0, math.pi]], EMPTY_SEGS, [[10, 1, 2]]):
        assert got[0, 0] == pytest.approx(10 - math.sqrt(3))
        assert got[0, 1] == 30.0


def test_nearest_of_several_shapes_wins():
    segs = [[20, -5, 20, 5], [12, -5, 12, 5], [40, -5, 40, 5]]
    for got in cast_all_ways([[0, 0]], [[0.0]], segs, [[17, 0, 1]]):
        assert got[0, 0] == pytest.approx(12.0)


def test_miss_reads_max_range_and_far_hits_are_clipped():
    segs = [[5, 1, 10, 1], [35, -1, 35, 1]]          # one beside the ray, one beyond range
    for got in cast_all_ways([[0, 0]], [[0.0, -math.pi / 2]], segs, [[0, 40, 3]]):
        assert got.tolist() == [[30.0, 30.0]]


def test_hit_exactly_at_max_range_reads_max_range():
    for got in cast_all_ways([[0, 0]], [[0.0]], [[30, -1, 30, 1]], EMPTY_CIRCS):
        assert got[0, 0] == 30.0


def test_parallel_segment_off_the_ray_is_missed():
    for got in cast_all_ways([[0, 0]], [[0.0]], [[2, 0.5, 9, 0.5]], EMPTY_CIRCS):
        assert got[0, 0] == 30.0


def test_collinear_segment_ahead_is_hit_at_its_near_end():
    segs = [[10, 0, 5, 0]]                           # endpoints in either order
    for got in cast_all_ways([[0, 0], [20, 0], [7, 0]], [[0.0], [0.0], [0.0]], segs, EMPTY_CIRCS):
        assert got[:, 0].tolist() == [5.0, 30.0, 0.0]  # ahead, behind, starting on it


def test_ray_starting_on_a_segment_reads_zero():
    segs = [[0, -1, 0, 1], [3, -2, 3, 4]]
    for got in cast_all_ways([[0, 0], [3, 1]], [[1.0, -2.5], [0.3, 3.0]], segs, EMPTY_CIRCS):
        assert got.tolist() == [[0.0, 0.0], [0.0, 0.0]]


def test_ray_starting_inside_a_circle_reads_zero():
    for got in cast_all_ways([[1, 1]], [[0.0, 2.0, -3.0]], EMPTY_SEGS, [[0, 0, 3]]):
        assert got.tolist() == [[0.0, 0.0, 0.0]]


def test_ray_starting_on_a_circle_boundary_reads_zero():
    # on the circle (2, 3) r = 1 at (3, 3): outward, inward and tangent rays
    for got in cast_all_ways([[3, 3]], [[0.0, math.pi, math.pi / 2]], EMPTY_SEGS, [[2, 3, 1]]):
        assert got.tolist() == [[0.0, 0.0, 0.0]]


@pytest.mark.parametrize("n_segs, n_circs", [(0, 0), (0, 3), (4, 0)])
def test_empty_shape_lists_are_allowed(n_segs, n_circs):
    rng = np.random.default_rng(3)
    segs, circs = random_scene(rng, n_segs, n_circs, extent=10)
    origins, angles = rng.uniform(-10, 10, (5, 2)), rng.uniform(-4, 4, (5, 3))
    ref = ref_cast(origins, angles, segs, circs, 30.0)
    for got in all_casts(origins, angles, segs, circs, 30.0).values():
        assert_matches_ref(got, ref)
    if n_segs == n_circs == 0:
        assert (cast_rays(origins, angles, [], [], 30.0) == 30.0).all()
        assert (Scene([], [], 30.0).cast(origins, angles) == 30.0).all()


def test_angles_beyond_pi_give_the_wrapped_answer():
    rng = np.random.default_rng(4)
    segs, circs = random_scene(rng, 30, 5, extent=20)
    origins = rng.uniform(-20, 20, (6, 2))
    base = rng.uniform(-math.pi, math.pi, (6, 4))
    scene = Scene(segs, circs, 30.0)
    want = cast_rays_allpairs(origins, base, segs, circs, 30.0)
    for k in (-3, 1, 3, 50):
        for got in (cast_rays(origins, base + 2 * math.pi * k, segs, circs, 30.0),
                    scene.cast(origins, base + 2 * math.pi * k)):
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    got = scene.cast([[0.0, -50.0]], [[3 * math.pi / 2, -math.pi / 2, 7.5 * math.pi]])
    assert got[0, 0] == pytest.approx(got[0, 1]) and got[0, 2] == pytest.approx(got[0, 1])


def test_huge_angles_and_headings_read_where_their_cos_and_sin_point():
    # 1e12 rad: 2 pi * k is far from 1e12 in floating point, so the batched casts must
    # sort rays by the directions they test, not by the angles wrapped with a rounded 2 pi
    rng = np.random.default_rng(9)
    segs, circs = random_scene(rng, 60, 5, extent=20)
    origins = rng.uniform(-20, 20, (40, 2))
    angles = 1e12 + rng.uniform(-4, 4, (40, 9))
    headings, offsets = 1e12 + rng.uniform(-4, 4, 40), 1e11 + rng.uniform(-4, 4, 9)
    scene = Scene(segs, circs, 30.0)
    want = cast_rays_allpairs(origins, angles, segs, circs, 30.0)
    assert (want < 30).mean() > 0.3
    np.testing.assert_allclose(scene.cast(origins, angles), want, rtol=1e-9, atol=1e-9)
    # the fan's directions, from angle addition: what cast gives for atan2 of them
    fan_dirs = np.arctan2(np.sin(headings)[:, None] * np.cos(offsets) + np.cos(headings)[:, None]
                          * np.sin(offsets), np.cos(headings)[:, None] * np.cos(offsets)
                          - np.sin(headings)[:, None] * np.sin(offsets))
    np.testing.assert_allclose(scene.cast_fan(origins, headings, offsets),
                               cast_rays_allpairs(origins, fan_dirs, segs, circs, 30.0),
                               rtol=1e-9, atol=1e-9)


def test_float32_inputs_give_float32_output_close_to_float64():
    rng = np.random.default_rng(5)
    segs, circs = random_scene(rng, 40, 6, extent=20)
    origins, angles = rng.uniform(-20, 20, (7, 2)), rng.uniform(-4, 4, (7, 5))
    want = cast_rays_allpairs(origins, angles, segs, circs, 30.0)
    f32 = [x.astype(np.float32) for x in (origins, angles, segs, circs)]
    scene32 = Scene(f32[2], f32[3], 30.0)
    for got in (cast_rays(*f32, 30.0), cast_rays_allpairs(*f32, 30.0), scene32.cast(f32[0], f32[1]),
                scene32.cast(f32[0][:1], f32[1][:1])):
        assert got.dtype == np.float32
        np.testing.assert_allclose(got, want[:len(got)], rtol=1e-3, atol=1e-3)
    fan32 = scene32.cast_fan(f32[0], f32[1][:, 0], np.float32([0.0]))   # each car's first ray
    assert fan32.dtype == np.float32
    np.testing.assert_allclose(fan32, want[:, :1], rtol=1e-3, atol=1e-3)
    assert Scene(segs, circs, 30.0).cast(origins, angles).dtype == np.float64


def test_one_car_and_batched_scene_casts_agree():
    rng = np.random.default_rng(6)
    segs, circs = random_scene(rng, 200, 10, extent=60)
    scene = Scene(segs, circs, 30.0, cell=5.0)
    origins, angles = rng.uniform(-70, 70, (30, 2)), rng.uniform(-4, 4, (30, 21))
    batched = scene.cast(origins, angles)
    single = np.concatenate([scene.cast(origins[i:i + 1], angles[i:i + 1]) for i in range(30)])
    np.testing.assert_allclose(single, batched, rtol=1e-9, atol=1e-9)


def test_axis_aligned_rays_along_walls_agree_with_the_reference():
    # the World's common degenerate case: heading exactly 0 next to horizontal kerbs
    segs = np.array([[0, 0, 50, 0], [0, 6, 50, 6], [20, 0, 20, 2], [-5, 3, 0.5, 3], [30, 3, 40, 3]], float)
    origins = np.array([[1, 3], [10, 0], [25, 3], [45, 3]], float)
    angles = np.array([[0.0, math.pi / 2, -math.pi / 2, 0.2]] * 4)
    ref = ref_cast(origins, angles, segs, EMPTY_CIRCS, 30.0)
    for got in all_casts(origins, angles, segs, EMPTY_CIRCS, 30.0).values():
        assert_matches_ref(got, ref)
    assert (ref[0][0], ref[2][0], ref[3][0], ref[0][1]) == (29.0, 5.0, 30.0, 3.0)


# ----------------------------------------------------------------------------------
# input checks
# ----------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, name", [
    (dict(origins=np.zeros(2)), "origins"),
    (dict(origins=np.zeros((2, 3))), "origins"),
    (dict(angles=np.zeros((3, 1))), "angles"),
    (dict(angles=np.zeros(2)), "angles"),
    (dict(segments=np.zeros((2, 3))), "segments"),
    (dict(circles=np.zeros((2, 2))), "circles"),
    (dict(max_range=-1.0), "max_range"),
    (dict(origins=np.array([[np.nan, 0], [0, 0]])), "origins"),
])
def test_bad_shapes_raise_value_error_naming_the_argument(kwargs, name):
    args = dict(origins=np.zeros((2, 2)), angles=np.zeros((2, 3)), segments=np.zeros((1, 4)),
                circles=np.zeros((1, 3)), max_range=30.0) | kwargs
    for fn in (cast_rays, cast_rays_allpairs):
        with pytest.raises(ValueError, match=name):
            fn(**args)
    if name in ("origins", "angles"):
        with pytest.raises(ValueError, match=name):
            Scene(args["segments"], args["circles"], 30.0).cast(args["origins"], args["angles"])
    else:
        with pytest.raises(ValueError, match=name):
            Scene(args["segments"], args["circles"], args["max_range"])


def test_scene_rejects_bad_kinds_cell_and_box_arguments():
    segs, circs = np.zeros((2, 4)), np.zeros((1, 3))
    with pytest.raises(ValueError, match="segment_kind"):
        Scene(segs, circs, 30.0, segment_kind=[0, 1, 2])
    with pytest.raises(ValueError, match="circle_kind"):
        Scene(segs, circs, 30.0, circle_kind=[-1])
    with pytest.raises(TypeError, match="segment_kind"):
        Scene(segs, circs, 30.0, segment_kind=[0.5, 1.0])
    with pytest.raises(ValueError, match="cell"):
        Scene(segs, circs, 30.0, cell=0)
    with pytest.raises(ValueError, match="cell"):                  # a grid far too fine
        Scene([[0, 0, 1000, 1000]], circs, 30.0, cell=0.1)
    with pytest.raises(ValueError, match="segments"):
        Scene(np.zeros((3, 0)), circs, 30.0)
    scene = Scene(segs, circs, 30.0)
    with pytest.raises(ValueError, match="centers"):
        scene.collide_boxes(np.zeros(2), np.zeros(1), 4.0, 2.0)
    with pytest.raises(ValueError, match="headings"):
        scene.collide_boxes(np.zeros((3, 2)), np.zeros(2), 4.0, 2.0)
    with pytest.raises(ValueError, match="length"):
        scene.collide_boxes(np.zeros((1, 2)), np.zeros(1), -4.0, 2.0)
    for n in (1, 3):
        with pytest.raises(ValueError, match="headings"):
            scene.collide_boxes(np.zeros((n, 2)), np.full(n, np.nan), 4.0, 2.0)
        with pytest.raises(ValueError, match="finite"):
            scene.collide_boxes(np.full((n, 2), np.inf), np.zeros(n), 4.0, 2.0)
        with pytest.raises(ValueError, match="origins"):
            scene.cast(np.full((n, 2), np.nan), np.zeros((n, 2)))


def test_cast_fan_rejects_bad_arguments_naming_them_and_handles_empty_fans():
    scene = Scene(np.array([[5.0, -1, 5, 1]]), EMPTY_CIRCS, 30.0)
    ok = dict(origins=np.zeros((2, 2)), headings=np.zeros(2), offsets=np.zeros(3))
    for bad, error, name in [(dict(origins=np.zeros(2)), ValueError, "origins"),
                             (dict(headings=np.zeros(3)), ValueError, "headings"),
                             (dict(headings=np.zeros((2, 1))), ValueError, "headings"),
                             (dict(offsets=np.zeros((3, 1))), ValueError, "offsets"),
                             (dict(headings=[0.0, np.nan]), ValueError, "headings"),
                             (dict(offsets=[0.0, np.inf]), ValueError, "offsets"),
                             (dict(offsets=np.array(["a", "b"])), TypeError, "offsets"),
                             (dict(origins=[[0, 0], [np.inf, 0]]), ValueError, "origins")]:
        with pytest.raises(error, match=name):
            scene.cast_fan(**(ok | bad))
    assert scene.cast_fan(np.zeros((0, 2)), np.zeros(0), np.zeros(3)).shape == (0, 3)
    assert scene.cast_fan(np.zeros((2, 2)), np.zeros(2), np.zeros(0)).shape == (2, 0)
    got = scene.cast_fan([[0.0, 0.0], [10.0, 0.0]], [0.0, np.pi], [0.0, np.pi / 2, np.pi])
    np.testing.assert_allclose(got, [[5.0, 30.0, 30.0], [5.0, 30.0, 30.0]], atol=1e-12)


def test_scene_exposes_read_only_shapes_and_kinds():
    segs, circs = np.array([[0, 0, 1, 1.0]]), np.array([[5, 5, 1.0]])
    scene = Scene(segs, circs, 25.0, segment_kind=[0], circle_kind=[1])
    np.testing.assert_array_equal(scene.segments, segs)
    np.testing.assert_array_equal(scene.circles, circs)
    assert scene.segment_kind.tolist() == [0] and scene.circle_kind.tolist() == [1]
    assert scene.max_range == 25.0
    with pytest.raises(ValueError):
        scene.segments[0, 0] = 3.0
    segs[0, 0] = 9.0                                  # the scene keeps its own copy
    assert scene.segments[0, 0] == 0.0


# ----------------------------------------------------------------------------------
# box collisions
# ----------------------------------------------------------------------------------

def check_boxes(scene, centers, headings, length, width):
    want = [ref_box_kind(c, h, length, width, scene.segments, scene.circles,
                         scene.segment_kind, scene.circle_kind) for c, h in zip(centers, headings)]
    batched = scene.collide_boxes(centers, headings, length, width)
    single = [scene.collide_boxes(centers[i:i + 1], headings[i:i + 1], length, width)[0]
              for i in range(len(centers))]
    assert batched.dtype == np.int64 and batched.shape == (len(centers),)
    assert batched.tolist() == want
    assert single == want
    return want


@pytest.mark.parametrize("seed", range(5))
def test_collide_boxes_matches_the_reference_on_random_boxes(seed):
    rng = np.random.default_rng(10 + seed)
    segs, circs = random_scene(rng, 80, 10, extent=30)
    segs[:5, 2:] = segs[:5, :2] + rng.uniform(-0.5, 0.5, (5, 2))   # short ones fit inside boxes
    scene = Scene(segs, circs, 30.0, segment_kind=rng.integers(0, 3, 80),
                  circle_kind=rng.integers(0, 5, 10), cell=float(rng.uniform(2, 12)))
    centers = rng.uniform(-40, 40, (150, 2))
    headings = rng.uniform(-7, 7, 150)
    want = check_boxes(scene, centers, headings, 4.5, 1.9)
    assert -1 in want and len(set(want)) > 2          # both hits and misses were exercised


@settings(max_examples=60, deadline=None)
@given(segs=st.lists(st.tuples(coord, coord, coord, coord), max_size=5),
       circs=st.lists(st.tuples(coord, coord, st.floats(0, 6)), max_size=3),
       center=st.tuples(coord, coord), heading=st.floats(-7, 7),
       length=st.floats(0.5, 10), width=st.floats(0.5, 5))
def test_collide_boxes_matches_the_reference_hypothesis(segs, circs, center, heading, length, width):
    segs = np.array(segs, float).reshape(-1, 4)
    circs = np.array(circs, float).reshape(-1, 3)
    scene = Scene(segs, circs, 20.0, segment_kind=np.arange(len(segs)),
                  circle_kind=np.arange(len(circs)) + 10)
    # skip boxes whose outline grazes a shape within rounding: either answer is fair
    grown = ref_box_kind(center, heading, length + 1e-6, width + 1e-6, segs, circs,
                         scene.segment_kind, scene.circle_kind)
    shrunk = ref_box_kind(center, heading, length - 1e-6, width - 1e-6, segs, circs,
                          scene.segment_kind, scene.circle_kind)
    assume(grown == shrunk)
    check_boxes(scene, np.array([center, center]), np.array([heading, heading + 0.0]), length, width)


def test_collide_boxes_reports_the_largest_kind_touched():
    # a border (kind 0) along y = 0, an obstacle (kind 1) at x = 3, a circle of kind 2
    segs = [[-10, 0, 10, 0], [3, -1, 3, 1]]
    scene = Scene(segs, [[-5, 2, 0.5]], 30.0, segment_kind=[0, 1], circle_kind=[2])
    centers = np.array([[0, 0.5], [3, 0.5], [0, 5], [-5, 1.0], [-5, 3.4], [-5, 3.6]])
    got = scene.collide_boxes(centers, np.zeros(6), 4.0, 2.0)
    assert got.tolist() == [0, 1, -1, 2, 2, -1]


def test_collide_boxes_counts_a_segment_lying_inside_the_box():
    scene = Scene([[0.1, 0.1, 0.5, -0.2]], EMPTY_CIRCS, 30.0, segment_kind=[1])
    assert scene.collide_boxes([[0, 0]], [1.0], 4.5, 1.9).tolist() == [1]
    assert scene.collide_boxes([[0, 0], [0, 3]], [1.0, 0.0], 4.5, 1.9).tolist() == [1, -1]


def test_collide_boxes_far_outside_the_grid_and_huge_boxes():
    rng = np.random.default_rng(20)
    segs, circs = random_scene(rng, 30, 4, extent=10)
    scene = Scene(segs, circs, 30.0, segment_kind=np.ones(30, int), circle_kind=np.full(4, 2))
    far = np.array([[1e4, 0], [-500, -500], [0, 1e5]])
    assert scene.collide_boxes(far, np.zeros(3), 4.5, 1.9).tolist() == [-1, -1, -1]
    assert (scene.cast(far, np.zeros((3, 2))) == 30.0).all()
    # boxes larger than the grid's padding use one list of every shape
    centers, headings = rng.uniform(-100, 100, (20, 2)), rng.uniform(-4, 4, 20)
    check_boxes(scene, centers, headings, 150.0, 20.0)
    check_boxes(scene, centers, headings, 4.5, 1.9)


def test_collide_boxes_with_no_shapes_is_minus_one():
    scene = Scene(EMPTY_SEGS, EMPTY_CIRCS, 30.0)
    assert scene.collide_boxes([[0, 0], [5, 5]], [0.0, 1.0], 4.5, 1.9).tolist() == [-1, -1]
    assert scene.collide_boxes([[0, 0]], [0.0], 4.5, 1.9).tolist() == [-1]
    assert scene.collide_boxes(np.zeros((0, 2)), np.zeros(0), 4.5, 1.9).shape == (0,)


def test_default_grid_of_a_big_scene_stays_coarse_and_correct():
    rng = np.random.default_rng(30)
    segs, circs = random_scene(rng, 60, 8, extent=4000)
    scene = Scene(segs, circs, 30.0)
    assert scene.cell > 7.5 and scene.grid.shape[0] * scene.grid.shape[1] < 200_000
    origins = np.concatenate([segs[:20, :2] + rng.normal(0, 5, (20, 2)), circs[:, :2] + 6])
    angles = rng.uniform(-4, 4, (len(origins), 12))
    want = cast_rays_allpairs(origins, angles, segs, circs, 30.0)
    np.testing.assert_allclose(scene.cast(origins, angles), want, rtol=1e-9, atol=1e-9)
    assert (want < 30).any()


def test_big_batches_split_into_blocks_give_the_same_answers(monkeypatch):
    import qavoid.aimed as aimed_module
    rng = np.random.default_rng(31)
    segs, circs = random_scene(rng, 300, 10, extent=50)
    scene = Scene(segs, circs, 30.0, cell=4.0)
    origins, headings = rng.uniform(-60, 60, (300, 2)), rng.uniform(-4, 4, 300)
    offsets = rng.uniform(-4, 4, 5)
    angles = fan_angles(headings, np.degrees(offsets))
    want = cast_rays_allpairs(origins, angles, segs, circs, 30.0)
    whole, whole_fan = scene.cast(origins, angles), scene.cast_fan(origins, headings, offsets)
    blocks = []
    sparse = aimed_module.AimedRays._cast_sparse
    monkeypatch.setattr(aimed_module.AimedRays, "_cast_sparse",
                        lambda self, o, *rest: blocks.append(len(o)) or sparse(self, o, *rest))
    monkeypatch.setattr(aimed_module, "_CHUNK", 2000)  # a few cars per block
    np.testing.assert_allclose(scene.cast(origins, angles), want, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(scene.cast_fan(origins, headings, offsets), want,
                               rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(whole, want, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(whole_fan, want, rtol=1e-9, atol=1e-9)
    assert len(blocks) > 10 and sum(blocks) == 2 * len(origins)


# ----------------------------------------------------------------------------------
# batched casts and sensor fans (Scene.cast for many cars, Scene.cast_fan): each segment
# is tested only against the rays that point at it
# ----------------------------------------------------------------------------------

FAN_DEG = np.array([0, 45, -45, 60, -60, 75, -75])[:, None] + np.array([-7.5, 0.0, 7.5])


def fan_angles(headings, offsets_deg):
    """(N, R) ray angles: each heading plus the same offsets (degrees)."""
    return np.asarray(headings, float)[:, None] + np.radians(np.ravel(offsets_deg))[None, :]


@pytest.mark.parametrize("offsets", [FAN_DEG, np.unique(FAN_DEG), [0.0], [-89.0, 0.0, 89.0],
                                     [-95.0, 0.0, 95.0], [0.0, 180.0], [-20.0, 20.0]],
                         ids=["21 rays", "17 rays", "1 ray", "178 deg", "190 deg", "opposite",
                              "40 deg"])
@pytest.mark.parametrize("seed", range(3))
def test_batched_sensor_fans_match_allpairs_and_the_reference(offsets, seed):
    rng = np.random.default_rng(100 + seed)
    segs, circs = random_scene(rng, 150, 12, extent=50)
    segs[:5, 2:] = segs[:5, :2]                       # some zero-length segments
    origins = rng.uniform(-90, 90, (60, 2))           # some outside the grid
    origins[:3] = circs[:3, :2]                       # at circle centres
    origins[3:6] = segs[:3, :2]                       # at zero-length segments
    headings = rng.uniform(-7, 7, 60)
    angles = fan_angles(headings, offsets)
    scene = Scene(segs, circs, 30.0, cell=float(rng.uniform(3, 12)))
    want = cast_rays_allpairs(origins, angles, segs, circs, 30.0)
    got = scene.cast(origins, angles)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    fan = scene.cast_fan(origins, headings, np.radians(np.ravel(offsets)))
    np.testing.assert_allclose(fan, want, rtol=1e-9, atol=1e-9)
    assert_matches_ref(fan[:10], ref_cast(origins[:10], angles[:10], segs, circs, 30.0))
    one = np.concatenate([scene.cast(origins[i:i + 1], angles[i:i + 1]) for i in range(60)])
    np.testing.assert_allclose(one, want, rtol=1e-9, atol=1e-9)
    assert_matches_ref(got[:10], ref_cast(origins[:10], angles[:10], segs, circs, 30.0))
    assert (want < 30).mean() > 0.2                   # the scene is busy enough to matter


fan_offset = st.floats(-89.5, 89.5)


@settings(max_examples=60, deadline=None)
@given(segs=st.lists(st.tuples(coord, coord, coord, coord), max_size=8),
       circs=st.lists(st.tuples(coord, coord, st.floats(0, 8)), max_size=4),
       origins=st.lists(st.tuples(coord, coord), min_size=2, max_size=5),
       heading=st.floats(-10, 10),
       offsets=st.lists(fan_offset, min_size=1, max_size=5),
       cell=st.sampled_from([None, 1.0, 7.0, 50.0]))
def test_batched_fans_match_the_scalar_reference_hypothesis(segs, circs, origins, heading,
                                                             offsets, cell):
    segs = np.array(segs, float).reshape(-1, 4)
    circs = np.array(circs, float).reshape(-1, 3)
    origins = np.resize(np.array(origins, float), (40, 2))
    headings = heading + 0.37 * np.arange(40)
    angles = fan_angles(headings, offsets)
    ref = ref_cast(origins, angles, segs, circs, 25.0)
    assume(any(d is not None for row in ref for d in row))
    scene = Scene(segs, circs, 25.0, cell=cell)
    assert_matches_ref(scene.cast(origins, angles), ref)
    assert_matches_ref(scene.cast_fan(origins, headings, np.radians(offsets)), ref)


def test_batched_fans_along_axis_aligned_walls_match_the_reference():
    # heading exactly 0 or pi/2 next to kerbs: the 0-degree ray runs along a wall, or
    # starts on one; a degenerate wall of zero length sits ahead of one car
    segs = np.array([[0, 0, 50, 0], [0, 6, 50, 6], [20, 0, 20, 2], [-5, 3, 0.5, 3],
                     [30, 3, 40, 3], [12, 3, 12, 3]], float)
    origins = np.array([[1, 3], [10, 0], [25, 3], [45, 3], [5, 3], [20, 1]], float)
    headings = np.array([0.0, 0.0, math.pi, 0.0, 0.0, math.pi / 2])
    angles = fan_angles(headings, np.unique(FAN_DEG))
    scene = Scene(segs, EMPTY_CIRCS, 30.0)
    zero = np.unique(FAN_DEG).tolist().index(0.0)
    for got in (scene.cast(origins, angles),
                scene.cast_fan(origins, headings, np.radians(np.unique(FAN_DEG)))):
        assert_matches_ref(got, ref_cast(origins, angles, segs, EMPTY_CIRCS, 30.0))
        np.testing.assert_allclose(got, cast_rays_allpairs(origins, angles, segs, EMPTY_CIRCS,
                                                           30.0), rtol=1e-9, atol=1e-9)
        assert got[0, zero] == 11.0 and got[4, zero] == 7.0   # the point at 12, 3 ahead
        assert got[1, zero] == 0.0                              # starts on the kerb it runs along


def test_batched_rows_with_non_finite_angles_read_max_range_and_cull_nothing():
    rng = np.random.default_rng(7)
    segs, circs = random_scene(rng, 80, 6, extent=30)
    origins = rng.uniform(-30, 30, (40, 2))
    angles = fan_angles(rng.uniform(-4, 4, 40), FAN_DEG)
    angles[3, 4], angles[9, :] = np.nan, np.inf
    scene = Scene(segs, circs, 30.0)
    got = scene.cast(origins, angles)
    assert got[3, 4] == 30.0 and (got[9] == 30.0).all()
    finite = np.isfinite(angles)
    want = cast_rays_allpairs(origins, np.where(finite, angles, 0.0), segs, circs, 30.0)
    np.testing.assert_allclose(got[finite], want[finite], rtol=1e-9, atol=1e-9)


def aimed_triples(scene, origins, headings=None, offsets=None, angles=None):
    """{(car, segment, ray)} that Scene's batched cast tests exactly, for a fan or angles,
    and {(car, segment)} of the pairs left to the all-pairs formula (origin on the line)."""
    o = np.asarray(origins, float)
    cells = scene.grid.cells(o.copy())
    if angles is None:
        h = np.asarray(headings, float)
        heading = np.arctan2(np.sin(h), np.cos(h))
        rays = scene._aimed.fan_table(np.asarray(offsets, float))
        R = len(offsets)
    else:
        a = np.asarray(angles, float)
        (heading, rays), R = scene._aimed.angle_table(np.cos(a), np.sin(a)), angles.shape[1]
    car, sid, *_, on_line, pair, ray = scene._aimed.aimed_pairs(
        o[:, 0].copy(), o[:, 1].copy(), cells, heading, rays, R)
    assert not (ray // R != car[pair]).any()          # a triple's ray is its own car's
    return ({(int(car[p]), int(sid[p]), int(r % R)) for p, r in zip(pair, ray)},
            set(zip(car[on_line].tolist(), sid[on_line].tolist())))


def test_a_segment_is_tested_only_against_the_rays_that_point_at_it():
    # a car at the origin heading +x: a wall 5 m behind it, one 5 m ahead spanning
    # +-31 degrees, one along its left side from 20 to 110 degrees
    segs = np.array([[-5, -3, -5, 3], [5, -3, 5, 3], [8.2, 3, -1.1, 3]], float)
    scene = Scene(segs, EMPTY_CIRCS, 30.0)
    offsets = np.radians(np.unique(FAN_DEG))          # -82.5 ... 82.5 degrees, 17 rays
    for heading in (0.0, 2 * np.pi, -4 * np.pi):      # the same fan, however wound
        triples, _ = aimed_triples(scene, np.zeros((1, 2)), [heading], offsets)
        ahead = {r for _, s, r in triples if s == 1}
        left = {r for _, s, r in triples if s == 2}
        assert {s for _, s, _ in triples} == {1, 2}   # nothing for the wall behind
        assert sorted(np.degrees(offsets[sorted(ahead)]).round(1)) == [-7.5, 0.0, 7.5]
        assert sorted(np.degrees(offsets[sorted(left)]).round(1)) == [
            37.5, 45.0, 52.5, 60.0, 67.5, 75.0, 82.5]
    # rays given as plain angles: the same triples
    angles = fan_angles([0.0], np.unique(FAN_DEG))
    assert aimed_triples(scene, np.zeros((1, 2)), angles=angles)[0] == triples


@pytest.mark.parametrize("seed", range(4))
def test_every_ray_that_hits_a_listed_segment_is_among_the_tested_triples(seed):
    rng = np.random.default_rng(200 + seed)
    segs, circs = random_scene(rng, 60, 0, extent=20)
    segs[:3, 2:] = segs[:3, :2]                       # zero-length segments
    origins = rng.uniform(-25, 25, (50, 2))
    origins[:5] = segs[5:10, :2]                      # at segment ends
    origins[5:10] = (segs[10:15, :2] + segs[10:15, 2:]) / 2     # on segments
    origins[10:15] = 2 * segs[15:20, 2:] - segs[15:20, :2]     # on segments' lines
    headings = rng.uniform(-9, 9, 50)
    headings[:3] = np.arctan2(*(segs[5:8, 2:] - segs[5:8, :2]).T[::-1])   # along the segment
    offsets = np.radians(np.concatenate([np.unique(FAN_DEG), [180.0, -120.0, 300.0]]))
    scene = Scene(segs, EMPTY_CIRCS, 30.0, cell=float(rng.uniform(3, 12)))
    angles = fan_angles(headings, np.degrees(offsets))
    cells = scene.grid.cells(origins.copy())
    for triples, on_line in (aimed_triples(scene, origins, headings, offsets),
                             aimed_triples(scene, origins, angles=angles)):
        listed = hits = 0
        for i, (px, py) in enumerate(origins):
            for s in scene.ray_lists.seg[cells[i], :scene.ray_lists.seg_n[cells[i]]].tolist():
                for r, ang in enumerate(angles[i]):
                    listed += 1
                    try:
                        hit = ref_ray_segment(px, py, ang, *segs[s]) < INF
                    except Ambiguous:
                        continue
                    hits += hit
                    assert not hit or (i, s, r) in triples or (i, s) in on_line, (i, s, r)
        assert hits > 100 and on_line                 # the scene tests something
        assert len(triples) < 0.2 * listed            # most (segment, ray) pairs are skipped


def test_origins_on_segments_read_what_allpairs_reads_whichever_way_the_rays_point():
    # an origin computed to lie on a segment, or within 1e-13 m of an end, sits within
    # rounding of its line: the sign of w x e decides which rays read ~0, and the batched
    # casts must follow the same sign as the all-pairs formula, not their angle intervals
    rng = np.random.default_rng(5)
    segs, _ = random_scene(rng, 40, 0, extent=20)
    on = np.repeat(np.arange(40), 50)                 # 50 points on each segment
    u = rng.uniform(0.01, 0.99, (len(on), 1))
    origins = segs[on, :2] + u * (segs[on, 2:] - segs[on, :2])
    origins[::5] = segs[on[::5], 2:] + rng.normal(0, 1e-13, (len(on[::5]), 2))   # near B
    origins[1::5] = segs[on[1::5], :2] + rng.normal(0, 1e-13, (len(on[1::5]), 2))  # near A
    along = np.arctan2(segs[on, 3] - segs[on, 1], segs[on, 2] - segs[on, 0])
    headings = along + rng.choice([np.pi / 2, -np.pi / 2], len(on)) + rng.normal(0, 1e-3, len(on))
    offsets = np.radians(np.linspace(-175, 180, 72))
    angles = fan_angles(headings, np.degrees(offsets))
    scene = Scene(segs, EMPTY_CIRCS, 30.0)
    want = cast_rays_allpairs(origins, angles, segs, EMPTY_CIRCS, 30.0)
    assert (want < 1e-9).mean() > 0.4                 # about half the rays read ~0
    np.testing.assert_allclose(scene.cast(origins, angles), want, rtol=1e-9, atol=1e-9)
    # cast_fan's directions differ from cos/sin(h + f) in the last bits. On a segment that
    # decides only the rays grazing it (within rounding of parallel); near an end, whether
    # a ray starts just inside or just outside it: the reference calls those ambiguous
    fan = scene.cast_fan(origins, headings, offsets)
    inner = np.arange(len(on)) % 5 >= 2
    grazing = np.abs(np.sin(angles - along[:, None])) < 1e-6
    assert grazing.sum() < 100
    clean = inner & ~grazing.any(axis=1)
    np.testing.assert_allclose(fan[clean], want[clean], rtol=1e-9, atol=1e-9)
    ends = np.flatnonzero(~inner)[:40]
    assert_matches_ref(fan[ends], ref_cast(origins[ends], angles[ends], segs, EMPTY_CIRCS, 30.0))


def test_one_car_cast_reads_zero_from_a_point_on_a_circle_even_along_its_tangent():
    # found by hypothesis: the origin sits exactly on the circle's top and the ray runs east,
    # along the tangent; every implementation must read 0 (a ray starting on a circle)
    circles = np.array([[4.444928681349161, 8.0, 8.0]])
    origin = np.array([[4.444928681349161, 16.0]])
    no_segments = np.zeros((0, 4))
    for angle in (0.0, np.pi, np.pi / 2, -np.pi / 2, 0.3):
        angles = np.array([[angle]])
        assert cast_rays_allpairs(origin, angles, no_segments, circles, 25.0)[0, 0] == 0.0
        assert Scene(no_segments, circles, 25.0).cast(origin, angles)[0, 0] == 0.0
