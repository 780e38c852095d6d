"""World option towns: a pool of random towns, each episode in one of them, one Scene for all."""
import numpy as np
import pytest

from qavoid import BatchWorld, World
from qavoid.layouts import make_layout
from qavoid.policies import LaneKeeper
from qavoid.scene import Scene


def drive(world, actions):
    """Observations, rewards, flags and poses of a World stepped by ``actions`` (no reset)."""
    out = []
    for a in actions:
        obs, reward, terminated, truncated, info = world.step(int(a))
        out.append(np.concatenate([obs, [reward, terminated, truncated], info["pose"]]))
        if terminated or truncated:
            break
    return np.array(out)


def test_a_pool_starts_each_episode_in_one_of_its_towns_drawn_by_the_seeded_generator():
    world = World(layout="random", towns=4, layout_seed=20, seed=3)
    seen = []
    for _ in range(40):
        _, info = world.reset()
        seen.append(info["town"])
    assert set(seen) == {0, 1, 2, 3}                        # 40 draws of 4: each town (p ~ 1e-4 to miss)
    again = World(layout="random", towns=4, layout_seed=20, seed=3)
    assert [again.reset()[1]["town"] for _ in range(40)] == seen
    assert [lay.name for lay in world.towns.layouts] == ["random"] * 4
    assert world.towns.seeds == [20, 21, 22, 23]


def test_a_car_in_town_k_of_a_pool_drives_as_in_the_one_town_world_of_that_layout_seed():
    pool = World(layout="random", towns=5, layout_seed=40, seed=0, sensors=7)
    actions = np.random.default_rng(2).integers(0, 4, 200)
    for k in (0, 3, 4):
        alone = World(layout="random", layout_seed=40 + k, seed=0, sensors=7)
        pose = tuple(alone.towns.starts[7])          # a start pose of that town, in its own coordinates
        pool.reset(options={"pose": pose, "town": k})
        alone.reset(options={"pose": pose})
        a, b = drive(pool, actions), drive(alone, actions)
        assert len(a) == len(b) and len(a) > 5
        # the pool's town lies hundreds of metres away in the merged Scene: the same geometry,
        # up to the rounding of the shifted coordinates
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)


def test_each_car_of_a_batch_gets_its_own_town_and_a_new_draw_at_each_restart():
    batch = BatchWorld(layout="random", towns=6, n_cars=32, seed=1, max_steps=30)
    _, info = batch.reset()
    first = info["town"]
    assert first.shape == (32,) and len(set(first.tolist())) > 3
    ended = np.zeros(32, dtype=bool)
    for _ in range(30):                                     # by step 30 every car has ended once
        _, _, terminated, truncated, info = batch.step(np.zeros(32, dtype=np.int64))
        assert np.array_equal(info["town"][~ended], first[~ended])   # a town holds until a restart
        ended |= terminated | truncated
    assert ended.all()
    # each restart drew a town anew: 32 cars keeping theirs among 6 has chance (1/6)^32
    assert not np.array_equal(batch.state_dict()["town"], first)


def test_towns_with_one_town_is_exactly_the_random_world_of_its_layout_seed():
    a = World(layout="random", layout_seed=7, towns=1, seed=4)
    b = World(layout="random", layout_seed=7, seed=4)
    actions = np.random.default_rng(0).integers(0, 4, 100)
    a.reset(), b.reset()
    np.testing.assert_array_equal(drive(a, actions), drive(b, actions))


def test_the_grouped_scene_casts_exactly_as_the_scene_of_all_shapes():
    towns = [make_layout("random", s) for s in (1, 2)]
    shift = np.array([0.0, 0.0]), np.array([400.0, 0.0])
    segs = np.concatenate([t.segments + np.tile(o, 2) for t, o in zip(towns, shift)])
    circs = np.concatenate([t.circles + np.append(o, 0.0) for t, o in zip(towns, shift)])
    groups = [(len(t.segments), len(t.circles)) for t in towns]
    grouped = Scene(segs, circs, 30.0, cell=7.5, groups=groups)
    plain = Scene(segs, circs, 30.0, cell=7.5)
    rng = np.random.default_rng(0)
    origins = np.column_stack([rng.uniform(-20, 650, 300), rng.uniform(-20, 250, 300)])
    angles = rng.uniform(-np.pi, np.pi, (300, 5))
    np.testing.assert_array_equal(grouped.cast(origins, angles), plain.cast(origins, angles))
    np.testing.assert_array_equal(grouped.collide_boxes(origins, angles[:, 0], 4.5, 1.8),
                                  plain.collide_boxes(origins, angles[:, 0], 4.5, 1.8))


def test_groups_closer_than_a_ray_reaches_are_refused():
    towns = [make_layout("random", s) for s in (1, 2)]
    segs = np.concatenate([towns[0].segments, towns[1].segments + 50.0])
    circs = np.concatenate([towns[0].circles, towns[1].circles + np.array([50.0, 50.0, 0.0])])
    with pytest.raises(ValueError, match="groups must lie more than"):
        Scene(segs, circs, 30.0, groups=[(len(t.segments), len(t.circles)) for t in towns])


@pytest.mark.parametrize("kwargs, message", [
    (dict(layout="random", towns=0), "option towns must be an integer >= 1, got 0"),
    (dict(layout="random", towns=2.0), "option towns must be an integer >= 1, got 2.0"),
    (dict(layout="train", towns=4), "option towns applies to layout='random' only"),
    (dict(layout="test", towns=2), "option towns applies to layout='random' only"),
    (dict(layout="train", layout_seed=5), "option layout_seed applies to layout='random' only"),
    (dict(layout="random", towns=10_000), "option towns must be at most 256"),
    (dict(layout="random", towns=2, traffic=3), "towns > 1 cannot be combined with traffic"),
])
def test_bad_towns_get_a_one_line_error_naming_the_option(kwargs, message):
    with pytest.raises(ValueError, match=message) as err:
        World(**kwargs)
    assert "\n" not in str(err.value)


def test_a_pool_state_round_trips_and_continues_exactly():
    world = World(layout="random", towns=3, seed=2, max_steps=50)
    world.reset()
    actions = np.random.default_rng(5).integers(0, 4, 400)
    for a in actions[:120]:
        if any(world.step(int(a))[2:4]):
            world.reset()
    state = world.state_dict()
    assert state["town"].shape == (1,)

    def rest(w):
        out = []
        for a in actions[120:]:
            obs, r, te, tr, info = w.step(int(a))
            out.append(np.concatenate([obs, [r, te, tr, info["town"]], info["pose"]]))
            if te or tr:
                w.reset()
        return np.array(out)

    expected = rest(world)
    other = World(layout="random", towns=3, seed=0, max_steps=50)
    other.load_state_dict(state)
    np.testing.assert_array_equal(rest(other), expected)
    bad = dict(state, town=np.array([3]))
    before = other.state_dict()
    with pytest.raises(ValueError, match=r"state\['town'\] must lie in \[0, 2\]"):
        other.load_state_dict(bad)
    after = other.state_dict()
    assert all(np.array_equal(np.asarray(before[k]), np.asarray(after[k])) for k in before)


def test_rendering_draws_the_cars_current_town():
    pytest.importorskip("pygame")
    pool = World(layout="random", towns=3, layout_seed=60, seed=0, render_mode="rgb_array")
    alone = World(layout="random", layout_seed=62, seed=0, render_mode="rgb_array")
    pose = tuple(alone.towns.starts[3])
    pool.reset(options={"pose": pose, "town": 2})
    alone.reset(options={"pose": pose})
    frame = pool.render()
    assert frame.shape == alone.render().shape
    np.testing.assert_array_equal(frame, alone.render())
    pool.close(), alone.close()


def test_the_lane_keeper_drives_a_pool_with_few_crashes():
    # the hand-written lane keeper drives every random town: a pool changes nothing of that
    from qavoid import evaluate

    world = World(layout="random", towns=8, sensors=7, seed=1)
    report = evaluate(LaneKeeper.for_world(world), world, steps=3_000)
    assert report.crashes <= 1 and report.net_forward_km > 2.5


def test_the_cli_trains_on_a_pool_given_as_a_world_option(tmp_path):
    import subprocess
    import sys

    model = tmp_path / "q.npz"
    done = subprocess.run([sys.executable, "-m", "qavoid", "train", "--agent", "qtable", "--sensors", "5",
                           "--layout", "random", "--world-option", "towns=3", "--iterations", "300",
                           "--no-progress", "--out", str(model)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert model.exists() and "layout random" in done.stdout
    bad = subprocess.run([sys.executable, "-m", "qavoid", "train", "--layout", "train", "--world-option", "towns=3",
                          "--iterations", "300", "--out", str(tmp_path / "x.npz")], capture_output=True, text=True,
                         timeout=300)
    assert bad.returncode != 0 and "option towns applies to layout='random' only" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1, bad.stderr


def test_worlds_on_one_town_share_it_read_only_and_drive_as_on_a_town_of_their_own():
    from qavoid.towns import Towns

    a, b = World(layout="test", sensors=5, seed=3), World(layout="test", sensors=7, seed=4)
    assert a.towns is b.towns                                  # built once in this process
    assert World(layout="test", sensors=5, seed=3, car_length=4.0).towns is not a.towns
    pool = World(layout="random", towns=3, layout_seed=7, sensors=5, seed=0).towns
    assert World(layout="random", towns=3, layout_seed=7, sensors=7, seed=1).towns is pool
    assert World(layout="random", towns=3, layout_seed=8, sensors=5, seed=0).towns is not pool
    fresh = Towns("test", None, 1, a.max_range, a.car_length, a.car_width)
    np.testing.assert_array_equal(a.towns.starts, fresh.starts)
    with pytest.raises(ValueError, match="read-only"):
        a.towns.starts[0, 0] = 0.0
    # a World made after others have driven the town drives as the first one did
    runs = []
    for _ in range(2):
        w = World(layout="test", sensors=5, seed=3)
        w.reset(seed=3)
        seen = []
        for k in np.random.default_rng(0).integers(4, size=300):
            obs, _, terminated, truncated, _ = w.step(int(k))
            seen.append(obs)
            if terminated or truncated:
                w.reset()
        runs.append(seen)
    np.testing.assert_array_equal(np.array(runs[0]), np.array(runs[1]))


@pytest.mark.parametrize("options", [dict(layout="train"), dict(layout="random", layout_seed=1000, towns=2)],
                         ids=["train", "pool-of-2"])
def test_the_start_pool_is_the_first_valid_candidates_each_tested_on_its_own(options):
    from qavoid.towns import START_POOL

    towns = World(sensors=7, seed=0, **options).towns
    for town in range(towns.n):
        candidates = towns.start_candidates(town)
        assert candidates.shape == (4 * START_POOL, 3)
        chosen = []
        for pose in candidates:            # one at a time, in the order drawn, until there are enough
            if towns.valid_starts(pose[None], town)[0]:
                chosen.append(pose)
                if len(chosen) == START_POOL:
                    break
        pool = towns.starts[towns.start_town == town]
        np.testing.assert_array_equal(pool, np.array(chosen))
