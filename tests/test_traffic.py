"""Moving obstacles: the road network, the movers' motion, their sensing and collisions; the traffic study."""

import numpy as np
import pytest

from qavoid.geometry import cast_rays_allpairs
from qavoid.layouts import make_layout
from qavoid.roads import CAR_LENGTH_M, CAR_WIDTH_M, KERB_M, build_network
from qavoid.scene import Scene
from qavoid.traffic import (MIN_GAP_M, PEDESTRIAN_RADIUS_M, SPEED_RANGE_MPS, WALK_EDGE_M,
                            WALK_RANGE_MPS, Movers)


def _scene(layout):
    return Scene(layout.segments, layout.circles, 30.0, segment_kind=layout.segment_kind,
                 circle_kind=layout.circle_kind)


def _box_segments(x, y, h, length, width):
    c, s = np.cos(h), np.sin(h)
    local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * [length / 2, width / 2]
    corners = local @ np.array([[c, s], [-s, c]]) + [x, y]
    return np.concatenate([corners, np.roll(corners, -1, axis=0)], axis=1)


@pytest.mark.parametrize("name", ["train", "test"])
def test_every_path_of_the_network_keeps_a_car_clear_of_kerbs_parked_cars_and_bins(name):
    layout = make_layout(name)
    net = build_network(layout)
    hit = _scene(layout).collide_boxes(net.points, net.heading, CAR_LENGTH_M, CAR_WIDTH_M)
    assert (hit < 0).all()
    assert (net.n_successors >= 1).all()          # no dead ends: every piece leads on


def test_movers_stay_on_the_roads_for_10000_steps():
    layout = make_layout("train")
    scene = _scene(layout)
    movers = Movers(layout, n_traffic=12, n_pedestrians=8, n_rows=2)
    movers.reset(np.random.default_rng(3), np.arange(2))
    crossings = movers.net.crossings
    start = movers.poses()[:, :12, :2].copy()
    for step in range(10_000):
        movers.step(0.1)
        if step % 5 == 0:   # a car moves at most 4 m in 5 steps, less than its own length
            p = movers.poses()
            cars = p[:, :12].reshape(-1, 3)
            assert (scene.collide_boxes(cars[:, :2], cars[:, 2], CAR_LENGTH_M, CAR_WIDTH_M) < 0).all(), step
            # pedestrians stay on the line of their crossing, at most just behind either kerb
            c = crossings[movers.crossing]
            rel = p[:, 12:, :2] - c[..., :2]
            assert np.allclose(rel[..., 0] * c[..., 3] - rel[..., 1] * c[..., 2], 0.0, atol=1e-9)
            assert (np.abs(rel[..., 0] * c[..., 2] + rel[..., 1] * c[..., 3]) <= WALK_EDGE_M + 1e-9).all()
    assert np.hypot(*(movers.poses()[:, :12, :2] - start).T).min() > 1.0   # they went somewhere
    # every pedestrian crossed at least once in 1000 s
    assert (movers.walks >= 1).all()


def test_same_seed_gives_the_same_movers_and_other_seeds_differ():
    layout = make_layout("test")
    runs = []
    for seed in (5, 5, 6):
        movers = Movers(layout, 10, 10, n_rows=3)
        movers.reset(np.random.default_rng(seed), np.arange(3))
        for _ in range(300):
            movers.step(0.1)
        runs.append(movers.poses().copy())
    assert np.array_equal(runs[0], runs[1])
    assert not np.allclose(runs[0], runs[2])


def test_speeds_are_drawn_in_their_ranges_and_cars_do_not_close_in_on_the_car_ahead():
    layout = make_layout("train")
    movers = Movers(layout, 30, 10, n_rows=2)
    movers.reset(np.random.default_rng(0), np.arange(2))
    assert SPEED_RANGE_MPS[0] <= movers.speed.min() and movers.speed.max() <= SPEED_RANGE_MPS[1]
    assert WALK_RANGE_MPS[0] <= movers.walk.min() and movers.walk.max() <= WALK_RANGE_MPS[1]
    close_pairs = pairs = 0
    for _ in range(250):
        piece, s = movers.piece.copy(), movers.s.copy()
        movers.step(0.1)
        for r in range(2):
            for p in np.unique(piece[r]):
                idx = np.flatnonzero(piece[r] == p)
                order = idx[np.argsort(s[r, idx])]
                gaps = np.diff(s[r, order]) - CAR_LENGTH_M
                pairs += len(gaps)
                # a car closer than MIN_GAP_M to the one ahead (two cars that joined one piece
                # together, where paths merge) stands still until the gap opens again; one
                # farther away closes in no closer than MIN_GAP_M
                rear = order[:-1]
                moved = movers.s[r, rear] - s[r, rear]
                same_piece = movers.piece[r, rear] == p
                close = gaps < MIN_GAP_M
                close_pairs += close.sum()
                assert (moved[close & same_piece] == 0).all()
                ahead_now = movers.s[r, order[1:]] - (movers.piece[r, order[1:]] != p) * 1e9
                ok = ~close & same_piece & (movers.piece[r, order[1:]] == p)
                assert (ahead_now[ok] - movers.s[r, rear][ok] - CAR_LENGTH_M >= MIN_GAP_M - 1e-9).all()
    assert pairs > 300 and close_pairs < pairs / 20


def test_a_car_waits_before_a_crossing_while_a_pedestrian_is_on_it():
    layout = make_layout("train")
    movers = Movers(layout, 1, 1, n_rows=1)
    movers.reset(np.random.default_rng(0), [0])
    net = movers.net
    lane = int(np.flatnonzero(net.is_lane)[0])
    movers.piece[0, 0], movers.s[0, 0], movers.speed[0, 0] = lane, 0.0, 8.0
    movers.crossing[0, 0] = net.crossing_of[lane]
    movers._refresh()                    # what the movers keep of their new piece and crossing
    movers.lateral[0, 0], movers.direction[0, 0], movers.wait[0, 0] = -WALK_EDGE_M, 1.0, 0.0
    movers.walk[0, 0] = 1.0                           # 8 s to cross the 8 m
    line = net.crossing_s[lane]
    fronts = []
    for _ in range(60):
        movers.step(0.1)
        fronts.append(movers.s[0, 0] + CAR_LENGTH_M / 2)
        on_road = abs(movers.lateral[0, 0]) < KERB_M + PEDESTRIAN_RADIUS_M
        if on_road:
            assert fronts[-1] <= line - 1.5 + 1e-9
    assert line - 1.5 - fronts[-1] < 0.5             # it drove up to the line and waited there


def test_ray_readings_match_the_all_pairs_cast_of_the_movers_bodies():
    layout = make_layout("train")
    movers = Movers(layout, 10, 10, n_rows=40)
    rng = np.random.default_rng(1)
    movers.reset(rng, np.arange(40))
    for _ in range(50):
        movers.step(0.1)
    p = movers.poses()
    # origins near the movers, so that many rays hit
    origins = p[:, 0, :2] + rng.uniform(-8, 8, (40, 2))
    headings = rng.uniform(-np.pi, np.pi, 40)
    offsets = np.radians(np.linspace(-82.5, 82.5, 17))
    d = movers.cast(origins, headings, offsets, 30.0)
    hits = 0
    for i in range(40):
        segs = np.concatenate([_box_segments(*p[i, j], CAR_LENGTH_M, CAR_WIDTH_M) for j in range(10)])
        circles = np.concatenate([p[i, 10:, :2], np.full((10, 1), PEDESTRIAN_RADIUS_M)], axis=1)
        ref = cast_rays_allpairs(origins[i:i + 1], headings[i] + offsets[None], segs, circles, 30.0)[0]
        local = [(origins[i] - p[i, j, :2]) @ [[np.cos(p[i, j, 2]), -np.sin(p[i, j, 2])],
                                                [np.sin(p[i, j, 2]), np.cos(p[i, j, 2])]]
                 for j in range(10)]
        if any(abs(a) <= CAR_LENGTH_M / 2 and abs(b) <= CAR_WIDTH_M / 2 for a, b in local):
            ref[:] = 0.0                     # a ray starting inside a body reads 0
        np.testing.assert_allclose(d[i], ref, atol=1e-9)
        hits += (ref < 30.0).sum()
    assert hits > 100


def test_hand_computed_readings_and_crashes():
    layout = make_layout("train")
    movers = Movers(layout, 1, 1, n_rows=4)
    movers.reset(np.random.default_rng(0), np.arange(4))
    # place them by hand in every row: a car at (10, 0) heading north, a pedestrian at (0, 5)
    movers.place([[10.0, 0.0, np.pi / 2], [0.0, 5.0, 0.0]])
    offsets = np.array([0.0, np.pi / 2, np.pi / 4])
    d = movers.cast(np.zeros((4, 2)), np.zeros(4), offsets, 30.0)[0]
    # east: the car's long side at x = 10 - 0.85; north: the pedestrian at 5 - 0.3; north-east: nothing
    np.testing.assert_allclose(d, [10.0 - CAR_WIDTH_M / 2, 5.0 - PEDESTRIAN_RADIUS_M, 30.0])
    # our 4.5 x 1.8 box heading east: its nose at x + 2.25 meets the car's side at 9.15
    code = movers.collide(np.array([6.85, 6.95, 0.0, 0.0]), np.array([0.0, 0.0, 3.95, 4.05]),
                          np.zeros(4), 4.5, 1.8)
    # 6.85 + 2.25 = 9.10 < 9.15: clear; 6.95 + 2.25 = 9.20: touching. The box's left side at
    # y + 0.9 reaches the pedestrian's circle (from 4.7) when y >= 3.8
    assert code.tolist() == [0, 1, 2, 2]
    # a box turned 90 degrees at the pedestrian's east: corner distances decide
    # a box turned 90 degrees just east of the pedestrian: its side at x - 0.9
    code = movers.collide(np.array([1.21, 1.19, 0.0, 0.0]), np.array([5.0, 5.0, 7.54, 7.56]),
                          np.full(4, np.pi / 2), 4.5, 1.8)
    # x - 0.9 = 0.31 > 0.3: clear; 0.29: touching; right north of it, the box's end at
    # y - 2.25 is 0.29 from the centre (touching) or 0.31 (clear)
    assert code.tolist() == [0, 2, 2, 0]


def test_box_collisions_agree_with_sampled_overlap_on_random_poses():
    layout = make_layout("train")
    movers = Movers(layout, 1, 0, n_rows=400)
    rng = np.random.default_rng(4)
    movers.reset(rng, np.arange(400))
    movers.place(np.stack([rng.uniform(-6, 6, 400), rng.uniform(-6, 6, 400),
                           rng.uniform(-np.pi, np.pi, 400)], axis=1)[:, None, :])
    h = rng.uniform(-np.pi, np.pi, 400)
    code = movers.collide(np.zeros(400), np.zeros(400), h, 4.5, 1.8)
    # reference: a fine grid of points over the mover's body, tested against our box
    u, v = np.meshgrid(np.linspace(-1, 1, 61), np.linspace(-1, 1, 61))
    for i in range(400):
        x, y, a = movers.poses()[i, 0]
        px = x + u * CAR_LENGTH_M / 2 * np.cos(a) - v * CAR_WIDTH_M / 2 * np.sin(a)
        py = y + u * CAR_LENGTH_M / 2 * np.sin(a) + v * CAR_WIDTH_M / 2 * np.cos(a)
        lx, ly = px * np.cos(h[i]) + py * np.sin(h[i]), -px * np.sin(h[i]) + py * np.cos(h[i])
        inside = (np.abs(lx) <= 2.25) & (np.abs(ly) <= 0.9)
        deep = (np.abs(lx) <= 2.25 - 0.05) & (np.abs(ly) <= 0.9 - 0.05)
        if deep.any():
            assert code[i] == 1
        elif not inside.any() and np.hypot(x, y) > 0:   # clearly apart (grid spacing ~0.07 m)
            grown = (np.abs(lx) <= 2.25 + 0.05) & (np.abs(ly) <= 0.9 + 0.05)
            if not grown.any():
                assert code[i] == 0


def test_bad_counts_are_refused_with_the_accepted_values():
    layout = make_layout("train")
    with pytest.raises(ValueError, match="traffic must be an integer >= 0"):
        Movers(layout, -1, 0, 1)
    with pytest.raises(ValueError, match="pedestrians must be an integer >= 0"):
        Movers(layout, 0, 2.5, 1)
    with pytest.raises(ValueError, match="traffic must be at most"):
        Movers(layout, 10_000, 0, 1)


# ---- the traffic study (qavoid.traffic_study) -------------------------------------------------

def _result(agent, seed, report, **options):
    """A run's result dict as run_grid gives it, with only what the study reads."""
    spec = {"agent": agent, "seed": seed}
    if options:
        spec["world_options"] = options
    return {"key": f"{agent}{seed}{sorted(options.items())}", "spec": spec, "report": report}


def _report(crashes_per_km, vehicle=0, pedestrian=0, net=1.0, reverse=0.0):
    return {"crashes_per_km": crashes_per_km, "vehicle_crashes": vehicle, "pedestrian_crashes": pedestrian,
            "crashes": 0, "distance_km": 1.0, "net_forward_km": net, "reverse_share": reverse}


def test_the_study_grid_has_every_cell_and_leaves_default_options_out():
    from qavoid.traffic_study import TrafficStudyConfig

    config = TrafficStudyConfig()
    runs = config.runs()
    assert len(runs) == 2 * 2 * 2 * 4 * 3          # agents x rewards x obs_history x traffic x seeds
    assert len({r.key() for r in runs}) == len(runs)
    options = {dict(r.world_options).get("traffic", 0): dict(r.world_options) for r in runs
               if r.agent == "qtable" and r.seed == 0 and dict(r.world_options).get("reward") == "progress"
               and "obs_history" not in dict(r.world_options)}
    assert options == {0: {"reward": "progress"}, 5: {"reward": "progress", "traffic": 5, "pedestrians": 5},
                       10: {"reward": "progress", "traffic": 10, "pedestrians": 10},
                       20: {"reward": "progress", "traffic": 20, "pedestrians": 20}}
    # the static cell under the paper's reward is the reproduce grid's own run (same cache key)
    from qavoid.reproduce import RunSpec

    static = [r for r in runs if r.agent == "qtable" and r.seed == 1 and not r.world_options]
    assert [r.key() for r in static] == [RunSpec(agent="qtable", sensors=7, seed=1, iterations=100_000).key()]
    with pytest.raises(ValueError, match="world_options must not set"):
        TrafficStudyConfig(world_options=("traffic=3",))
    with pytest.raises(ValueError, match="rewards must be"):
        TrafficStudyConfig(rewards=("fast",))
    with pytest.raises(ValueError, match="traffic must be a non-empty"):
        TrafficStudyConfig(traffic=(-1,))


def test_study_summary_best_agent_and_table_from_hand_made_results():
    from qavoid.traffic_study import best_in_traffic, study_table, summarise_study

    results = [
        _result("qtable", 0, _report(2.0)), _result("qtable", 1, _report(4.0)),
        _result("qtable", 0, _report(6.0, vehicle=3, pedestrian=1), traffic=5, pedestrians=5),
        _result("qtable", 1, _report(10.0, vehicle=5), traffic=5, pedestrians=5),
        # fewest crashes in traffic, but it rocks: not the best agent
        _result("mlpq", 0, _report(0.5, reverse=0.6, net=0.1), traffic=5, pedestrians=5),
        _result("mlpq", 1, _report(None, net=0.0, reverse=0.0), traffic=5, pedestrians=5),
    ]
    rows = summarise_study(results)
    assert [(r["agent"], r["traffic"], r["n"]) for r in rows] == [("qtable", 0, 2), ("qtable", 5, 2), ("mlpq", 5, 2)]
    q5 = rows[1]
    assert q5["crashes_per_km_mean"] == 8.0 and q5["crashes_per_km_std"] == pytest.approx(np.sqrt(8.0))
    assert q5["vehicle_crashes_mean"] == 4.0 and q5["pedestrian_crashes_mean"] == 0.5
    assert rows[2]["crashes_per_km_mean"] == np.inf       # a crash without moving counts as inf
    best = best_in_traffic(results)
    assert best["spec"] == {"agent": "qtable", "seed": 0, "world_options": {"traffic": 5, "pedestrians": 5}}
    table = study_table(rows).splitlines()
    assert len(table) == 2 + 3
    assert "| Q-learning (table) | paper | 1 | 5 | 2 | 8.00 ± 2.83 | 4.0 | 0.5 |" in table[3]


def test_the_cli_runs_a_tiny_traffic_study_and_writes_its_report(tmp_path, monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    from qavoid.cli import main
    from qavoid.traffic_study import TrafficStudyConfig, traffic_study

    out = tmp_path / "study"
    config = TrafficStudyConfig(iterations=200, seeds=1, traffic=(0, 3), obs_history=(1,), rewards=("paper",),
                                agents=("qtable",), eval_steps=100, gif_steps=6)
    result = traffic_study(config, str(out), jobs=1, log=lambda line: None)
    assert result["stats"]["trained"] == 2
    for name in ("traffic_report.md", "traffic_crashes.png", "traffic_agent.gif", "traffic_results.json"):
        assert (out / name).stat().st_size > 0
    assert [r["traffic"] for r in result["rows"]] == [0, 3]
    assert result["best"]["spec"]["world_options"] == {"traffic": 3, "pedestrians": 3}
    # the CLI's flag takes one sensor count (and says so before training anything)
    assert main(["reproduce", "--traffic-study", "--sensors", "3,5", "--out", str(out)]) == 1
