"""The World with moving obstacles (options traffic, pedestrians) and stacked readings (obs_history)."""

import numpy as np
import pytest

from qavoid import BatchWorld, World
from qavoid.evaluation import evaluate
from qavoid.roads import CAR_LENGTH_M
from qavoid.traffic import WALK_EDGE_M


def _run_world(world, actions):
    out = []
    obs, info = world.reset()
    out.append((obs, info))
    for a in actions:
        obs, r, te, tr, info = world.step(int(a))
        out.append((obs, r, te, tr, info))
        if te or tr:
            out.append(world.reset())
    return out


def _same(a, b):
    """Bit-identical nested results (arrays, numbers, dicts, tuples)."""
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b)
    return type(a) is type(b) and a == b


# A regression fixture of the static World, made with _record below (run it and paste its output
# to regenerate): the steps and kinds
# (o obstacle, b border) of the crashes, the return, a pose every 250 steps (rounded to 1e-6),
# and a progress-reward BatchWorld's return, collision counts and car 0's last pose.
_BEFORE_TRAFFIC = {
    'train': dict(
        crash_steps=[
            56, 69, 107, 120, 131, 140, 182, 194, 267, 350, 365, 381, 414, 430, 480, 494, 499,
            526, 570, 593, 643, 660, 695, 707, 713, 761, 778, 790, 806, 840, 850, 879, 939, 950,
            966, 981, 1019, 1130, 1145, 1170, 1187, 1205, 1230, 1249, 1259, 1278, 1322, 1363,
            1371, 1395, 1415, 1425, 1438, 1486],
        crash_kinds='bbbbbbbbbbbbbbbbobbbobbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbbb',
        total=-19770.0, batch_total=-47505.0, batch_codes=[1719, 13, 68],
        poses=[
            (118.284983, 109.648783, -0.197644), (-0.056393, 34.287179, 1.28684), (128.677701,
            16.441649, -1.742416), (1.933673, 79.01681, 1.541144), (-2.49359, 32.252021,
            1.799019), (130.842234, 88.099423, -1.397582)],
        final=(87.902349, 111.461809, 2.969598)),
    'test': dict(
        crash_steps=[
            21, 28, 60, 107, 120, 131, 144, 161, 214, 220, 250, 257, 274, 331, 337, 357, 408, 460,
            484, 493, 499, 523, 593, 633, 639, 658, 688, 724, 728, 746, 808, 826, 839, 850, 891,
            898, 909, 926, 938, 957, 965, 978, 987, 1006, 1019, 1099, 1109, 1118, 1121, 1127,
            1141, 1172, 1186, 1202, 1210, 1321, 1332, 1344, 1350, 1366, 1395, 1411, 1468, 1484],
        crash_kinds='bobbobbbbobbbboobbbboobbobbbobbobbbbbbbbbbbobbbbobbbbbobbbbobbbb',
        total=-24820.0, batch_total=-43480.0, batch_codes=[1727, 8, 65],
        poses=[
            (81.076689, 1.738632, 2.946755), (155.139291, 109.009177, -0.384826), (0.634467,
            68.90427, -1.309989), (180.453735, 22.002206, 1.575346), (0.906621, 56.900836,
            -1.412481), (179.958236, 80.265954, -1.33089)],
        final=(93.341726, 109.110998, 0.063172)),
}

# A regression fixture of the World in traffic, made with _record below as the traffic study's
# runs drove it (docs/results/traffic_report.md): the World with traffic=10, pedestrians=10, obs_history=2 (kinds: v vehicle, p
# pedestrian too), the BatchWorld of 8 cars with traffic=20, pedestrians=20, and the sums of
# car 0's movers' x, y, heading at the end. Faster code must keep these (the study's numbers).
_AS_STUDIED = {
    'train': dict(
        crash_steps=[
            16, 29, 58, 70, 115, 122, 151, 183, 233, 260, 323, 334, 343, 351, 410, 436, 451, 474,
            488, 496, 518, 609, 643, 654, 663, 689, 726, 765, 806, 855, 861, 909, 925, 945, 965,
            981, 1101, 1130, 1147, 1155, 1179, 1184, 1216, 1238, 1248, 1270, 1283, 1326, 1350,
            1365, 1380, 1394, 1404, 1418, 1468, 1484],
        crash_kinds='obbobbbbvbbbvbbbvbbvbbvvbbbbbbbbbbbbbbbbbopbbbbbobvbbobb',
        total=-20780.0, batch_total=-68510.0, batch_codes=[2282, 10, 83, 23, 2],
        poses=[
            (130.569985, 40.005526, 1.609011), (90.791933, 0.448925, -0.293446), (130.292575,
            26.444915, 1.380347), (64.90593, 25.181835, 1.629828), (-0.855868, 96.417786,
            1.775894), (-0.534521, 32.028867, 1.747589)],
        final=(40.903861, 0.005429, 2.967556), movers=[2587.916092, 1907.893489, 31.12447]),
    'test': dict(
        crash_steps=[
            17, 29, 58, 100, 107, 118, 128, 148, 172, 204, 207, 260, 273, 300, 344, 361, 377, 410,
            435, 487, 500, 508, 535, 593, 613, 617, 649, 679, 696, 709, 727, 761, 776, 793, 811,
            820, 832, 861, 908, 964, 977, 988, 1005, 1031, 1054, 1072, 1114, 1126, 1135, 1172,
            1186, 1196, 1222, 1238, 1252, 1258, 1283, 1292, 1322, 1333, 1345, 1366, 1414, 1487],
        crash_kinds='obbboobbboobbbobobbbbobbbbbbbbbbbbbbbbvbbbobovbbbbbbbboboobbbbbb',
        total=-24820.0, batch_total=-67490.0, batch_codes=[2284, 18, 79, 18, 1],
        poses=[
            (120.841282, 59.346672, -1.70169), (-1.435087, 60.207627, -2.176143), (98.843127,
            -0.447506, -0.307166), (180.488242, 23.513509, 1.672142), (158.54572, 54.453844,
            -0.111163), (76.036122, 110.230518, -2.91576)],
        final=(148.616332, 110.041087, -0.179956), movers=[3411.816046, 2003.092602, 32.875274]),
}


def _record(layout, world_options=(), batch_options=(), n_cars=6, **options):
    """What _BEFORE_TRAFFIC (and _AS_STUDIED) holds, from this code: 1,500 random steps of a
    7-sensor World with sensor noise, 300 of an ``n_cars``-car 5-sensor BatchWorld under the
    progress reward; ``options`` for both, ``world_options`` and ``batch_options`` for one."""
    world = World(layout=layout, sensors=7, seed=3, noise_std=0.05, **options, **dict(world_options))
    world.reset()
    steps, kinds, total, poses = [], "", 0.0, []
    for t, a in enumerate(np.random.default_rng(5).integers(0, 4, 1500)):
        _, r, terminated, truncated, info = world.step(int(a))
        total += r
        if t % 250 == 249:
            poses.append(tuple(round(v, 6) for v in info["pose"]))
        if terminated:
            steps.append(t)
            kinds += info["collision"][0]
        if terminated or truncated:
            world.reset()
    batch = BatchWorld(layout=layout, sensors=5, n_cars=n_cars, seed=3, reward="progress",
                       **options, **dict(batch_options))
    batch.reset()
    n_codes = 5 if dict(batch_options).get("traffic") else 3
    batch_total, codes = 0.0, np.zeros(n_codes, dtype=np.int64)
    for a in np.random.default_rng(6).integers(0, 4, (300, n_cars)):
        _, r, _, _, info = batch.step(a)
        batch_total += r.sum()
        codes += np.bincount(info["collision"], minlength=n_codes)
    record = dict(crash_steps=steps, crash_kinds=kinds, total=round(total, 6),
                  batch_total=round(float(batch_total), 6), batch_codes=codes.tolist(), poses=poses,
                  final=tuple(round(float(v), 6) for v in batch.poses[0]))
    if "movers" in info:
        record["movers"] = [round(float(v), 6) for v in info["movers"][0].sum(axis=0)]
    return record


@pytest.mark.parametrize("layout", ["train", "test"])
@pytest.mark.parametrize("options", [{}, {"traffic": 0, "pedestrians": 0, "obs_history": 1}])
def test_without_movers_the_world_drives_exactly_as_the_code_before_traffic(layout, options):
    assert _record(layout, **options) == _BEFORE_TRAFFIC[layout]


@pytest.mark.parametrize("layout", ["train", "test"])
def test_in_traffic_the_world_drives_exactly_as_the_code_that_ran_the_traffic_study(layout):
    got = _record(layout, world_options={"traffic": 10, "pedestrians": 10, "obs_history": 2},
                  batch_options={"traffic": 20, "pedestrians": 20}, n_cars=8)
    assert got == _AS_STUDIED[layout]


def test_a_state_saved_in_traffic_with_history_continues_exactly(tmp_path):
    actions = np.random.default_rng(2).integers(0, 4, (120, 4))
    world = BatchWorld(layout="train", sensors=5, n_cars=4, seed=9, traffic=6, pedestrians=4, obs_history=3)
    world.reset()
    for a in actions[:50]:
        world.step(a)
    np.savez(tmp_path / "w.npz", **world.state_dict())
    rest = [world.step(a) for a in actions[50:]]
    again = BatchWorld(layout="train", sensors=5, n_cars=4, seed=123, traffic=6, pedestrians=4, obs_history=3)
    with np.load(tmp_path / "w.npz", allow_pickle=False) as state:
        again.load_state_dict(state)
    assert _same(rest, [again.step(a) for a in actions[50:]])
    static = BatchWorld(layout="train", sensors=5, n_cars=4, seed=9, obs_history=3)
    with np.load(tmp_path / "w.npz", allow_pickle=False) as state, \
            pytest.raises(ValueError, match="traffic"):
        static.load_state_dict(state)


@pytest.mark.parametrize("layout", ["train", "test"])
def test_no_traffic_and_one_reading_is_exactly_the_static_world(layout):
    actions = np.random.default_rng(0).integers(0, 4, 300)
    plain = _run_world(World(layout=layout, seed=4, noise_std=0.1), actions)
    zero = _run_world(World(layout=layout, seed=4, noise_std=0.1, traffic=0, pedestrians=0,
                            obs_history=1), actions)
    assert _same(plain, zero)
    assert all("movers" not in step[-1] for step in zero)
    batch_actions = np.random.default_rng(1).integers(0, 4, (60, 8))
    runs = []
    for options in ({}, {"traffic": 0, "pedestrians": 0, "obs_history": 1}):
        world = BatchWorld(layout=layout, n_cars=8, seed=4, noise_std=0.1, **options)
        runs.append([world.reset()] + [world.step(a) for a in batch_actions])
    assert _same(runs[0], runs[1])


def _lane_mover(world, seed):
    """A seeded start whose car 0 drives a straight stretch of lane with room ahead."""
    for s in range(seed, seed + 200):
        _, info = world.reset(seed=s)
        movers = world._movers
        net = movers.net
        for j in range(movers.nc):
            p, along = movers.piece[0, j], movers.s[0, j]
            x, y, h = info["movers"][j]
            straight = min(abs(np.sin(h)), abs(np.cos(h))) < 1e-9
            if net.is_lane[p] and straight and along > 12.0 and net.length[p] - along > 12.0:
                return s, j
    raise AssertionError("no car on a straight lane")


def test_a_car_placed_behind_a_slower_car_reads_it_ahead_and_crashes_into_it():
    world = World(layout="train", sensors=7, seed=0, traffic=5)
    seed, j = _lane_mover(world, 0)
    _, info = world.reset(seed=seed)
    x, y, h = info["movers"][j]
    behind = (x - 6.0 * np.cos(h), y - 6.0 * np.sin(h), h)        # 6 m behind, same lane
    obs, info2 = world.reset(seed=seed, options={"pose": behind})
    np.testing.assert_array_equal(info2["movers"], info["movers"])  # movers keep their start
    front = list(world.sensor_angles).index(0.0)
    gap = 6.0 - (4.5 + CAR_LENGTH_M) / 2                           # bumper to bumper
    assert info2["distances"][front] == pytest.approx(gap, abs=1e-9)
    for step in range(10):
        obs, reward, terminated, truncated, info = world.step(0)   # FORWARD
        if terminated:
            break
        assert info["distances"][front] < 6.0
    assert terminated and info["collision"] == "vehicle" and reward == -500.0
    assert step < 10


def test_pedestrians_crossing_into_a_rocking_car_are_hit_as_pedestrian():
    world = World(layout="train", sensors=7, seed=0, pedestrians=1)
    _, info = world.reset(seed=2)
    movers = world._movers
    cx, cy, nx, ny = movers.net.crossings[movers.crossing[0, 0]]
    heading = np.arctan2(nx, -ny)                      # along the road, across the crossing
    world.reset(seed=2, options={"pose": (cx, cy, heading)})
    for step in range(400):                            # rock FORWARD / REVERSE on the crossing
        obs, reward, terminated, truncated, info = world.step(step % 2)
        if terminated:
            break
    assert terminated and info["collision"] == "pedestrian" and reward == -500.0
    # the pedestrian was walking on the road when it happened
    ped = info["movers"][0]
    lateral = (ped[0] - cx) * nx + (ped[1] - cy) * ny
    assert abs(lateral) < WALK_EDGE_M


def test_same_seed_and_actions_give_the_same_movers_readings_and_rewards():
    actions = np.random.default_rng(5).integers(0, 4, 300)
    runs = [_run_world(World(layout="test", seed=9, traffic=8, pedestrians=6), actions)
            for _ in range(2)]
    assert _same(runs[0], runs[1])
    other = _run_world(World(layout="test", seed=10, traffic=8, pedestrians=6), actions)
    assert not np.array_equal(runs[0][0][1]["movers"], other[0][1]["movers"])


def test_batch_of_one_matches_the_world_with_traffic():
    actions = np.random.default_rng(6).integers(0, 4, 200)
    world = World(layout="train", seed=3, traffic=10, pedestrians=10)
    batch = BatchWorld(layout="train", n_cars=1, seed=3, traffic=10, pedestrians=10)
    obs, info = world.reset()
    bobs, binfo = batch.reset()
    np.testing.assert_allclose(bobs[0], obs, atol=1e-6)
    np.testing.assert_array_equal(binfo["movers"][0], info["movers"])
    for a in actions:
        obs, r, te, tr, info = world.step(int(a))
        bobs, br, bte, btr, binfo = batch.step(np.array([a]))
        np.testing.assert_allclose(binfo["final_obs"][0], obs, atol=1e-6)
        np.testing.assert_array_equal(binfo["movers"][0], info["movers"])
        assert (br[0], bool(bte[0]), bool(btr[0])) == (r, te, tr)
        if te or tr:
            obs, info = world.reset()
            np.testing.assert_allclose(bobs[0], obs, atol=1e-6)


def test_batched_crashes_with_traffic_carry_their_codes_and_evaluate_counts_them():
    world = BatchWorld(layout="train", n_cars=32, seed=0, traffic=20, pedestrians=10)
    world.reset()
    codes = np.zeros(5, dtype=np.int64)
    for a in np.random.default_rng(0).integers(0, 4, (150, 32)):
        obs, r, te, tr, info = world.step(a)
        codes += np.bincount(info["collision"], minlength=5)
        assert info["movers"].shape == (32, 30, 3)
        assert np.array_equal(te, info["collision"] > 0)
        assert (r[info["collision"] >= 3] == -500.0).all()
    assert codes[3] > 0                                 # random drivers do hit other cars

    class Forward:
        def act(self, obs, explore=False):
            return 0

    report = evaluate(Forward(), World(layout="train", seed=1, traffic=20), steps=600)
    assert report.vehicle_crashes > 0
    assert report.tp + report.fp + report.fn + report.vehicle_crashes + report.pedestrian_crashes == 600
    assert "into cars" in str(report)


def test_obs_history_stacks_the_last_readings_newest_first():
    world = World(layout="train", sensors=5, seed=1, obs_history=3)
    assert world.obs_dim == 15
    obs, info = world.reset()
    np.testing.assert_array_equal(obs.reshape(3, 5), np.tile(obs[:5], (3, 1)))
    readings = [info["distances"]] * 3
    for a in (0, 0, 2, 0):
        obs, _, te, _, info = world.step(a)
        readings.insert(0, info["distances"])
        np.testing.assert_array_equal(obs, np.divide(np.concatenate(readings[:3]), world.max_range,
                                                     dtype=np.float32))
    batch = BatchWorld(layout="train", sensors=5, n_cars=4, seed=1, obs_history=2)
    obs, _ = batch.reset()
    assert obs.shape == (4, 10)
    prev = obs[:, :5]
    obs, _, te, tr, info = batch.step(np.zeros(4, dtype=np.int64))
    np.testing.assert_array_equal(info["final_obs"][:, 5:], prev)


def test_bad_traffic_options_are_refused_with_the_accepted_values():
    for name, value in (("traffic", -1), ("pedestrians", 1.5), ("obs_history", 0)):
        with pytest.raises(ValueError, match=f"option {name} must be an integer"):
            World(**{name: value})


def test_qtable_discretiser_adds_a_closing_digit_per_older_reading(tmp_path):
    from qavoid.qtable import Discretiser, QTable

    world = World(layout="train", sensors=7, seed=0, obs_history=2, traffic=5)
    agent = QTable.for_world(world, seed=0)
    assert agent.n_states == 3 ** 7 * 2   # the default edges (3, 8) make 3 bins a sensor
    d = Discretiser(2, (2.0, 5.0, 10.0), max_range=30.0, history=2)
    now, before = np.array([4.0, 20.0]), np.array([5.5, 20.0])      # sensor 0 fell 1.5 m
    obs = np.concatenate([now, before]) / 30.0
    # bins (1, 3) -> 1 * 4 + 3 = 7, then the digit: 7 * 2 + 1
    assert d(obs) == 15 and d.describe(15) == "2-5 | >=10 | closing"
    slow = np.concatenate([now, [4.9, 20.0]]) / 30.0                 # fell 0.9 m: a wall at 10 m/s
    assert d(slow) == 14 and d.describe(14) == "2-5 | >=10 | -"
    agent.save(tmp_path / "q.npz")
    loaded = QTable.load(tmp_path / "q.npz")
    assert loaded.discretiser.history == 2 and loaded.n_states == agent.n_states


def test_both_agents_train_on_stacked_readings_in_traffic():
    from qavoid.mlpq import MLPQ
    from qavoid.qtable import QTable
    from qavoid.training import train

    world = BatchWorld(layout="train", sensors=3, n_cars=8, seed=0, obs_history=2, traffic=5,
                       pedestrians=5)
    for agent in (QTable.for_world(world, seed=0),
                  MLPQ(world.obs_dim, world.n_actions, hidden=(16,), batch_size=16, seed=0)):
        history = train(agent, world, iterations=800, progress=False)
        assert len(history.episode_return) > 0
        assert agent.act(world.reset()[0][0], explore=False) in range(4)


def test_gymnasium_ids_and_the_cli_take_the_traffic_options(tmp_path, capsys):
    gymnasium = pytest.importorskip("gymnasium")
    from gymnasium.utils.env_checker import check_env

    import qavoid.gym  # noqa: F401  (registers the ids)
    from qavoid.cli import main

    env = gymnasium.make("qavoid/Urban-v0", traffic=4, pedestrians=3, obs_history=2)
    assert env.observation_space.shape == (14,)
    check_env(env.unwrapped, skip_render_check=True)
    model = tmp_path / "q.npz"
    options = ["--world-option", "traffic=6", "--world-option", "obs_history=2"]
    assert main(["train", "--agent", "qtable", "--sensors", "3", "--iterations", "500", "--no-progress",
                 "--out", str(model)] + options) == 0
    assert main(["eval", str(model), "--steps", "300", "--layout", "train"] + options) == 0
    assert "crashes" in capsys.readouterr().out


def test_a_model_trained_on_stacked_readings_is_refused_without_them_naming_obs_history(tmp_path, capsys):
    from qavoid.cli import main
    from qavoid.mlpq import MLPQ
    from qavoid.qtable import QTable

    world = World(layout="train", sensors=7, seed=0, obs_history=2)
    for agent in (QTable.for_world(world, seed=0), MLPQ.for_world(world, hidden=(8,), seed=0)):
        path = tmp_path / f"{agent.kind}.npz"
        agent.save(path)
        assert main(["eval", str(path), "--steps", "50"]) == 1
        err = capsys.readouterr().err
        assert "obs_history=2" in err and "--world-option obs_history" in err, err
        assert main(["eval", str(path), "--steps", "50", "--world-option", "obs_history=2"]) == 0
        capsys.readouterr()
        with pytest.raises(ValueError, match="obs_history=2"):
            evaluate(agent, World(layout="test", sensors=7, seed=1), steps=50)
