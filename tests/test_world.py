"""World and BatchWorld: observations, kinematics, crashes, determinism, errors, rendering."""
import math
import re
import subprocess
import sys
import warnings

import numpy as np
import pytest

from qavoid import Action, BatchWorld, World
from qavoid.layouts import make_layout

# The train town's roads run along x = 0, 65, 130 and y = 0, 55, 110, 7 m wide, so the kerb of
# the block east of the road x = 0 stands at x = 3.5, and the outer wall of the town at x = -3.5.
# (0, 70) lies on the road x = 0 with nothing parked ahead of it for 40 m.
FREE_ROAD_POSE = (0.0, 70.0, math.pi / 2)     # heading north along road x = 0


def hand_world(**options):
    return World(layout="train", sensors=7, seed=0, **options)


def test_reset_returns_float32_obs_in_unit_interval_and_info():
    world = hand_world()
    obs, info = world.reset()
    assert obs.dtype == np.float32 and obs.shape == (7,) == (world.obs_dim,)
    assert np.all((obs >= 0) & (obs <= 1))
    np.testing.assert_allclose(obs, info["distances"] / 30.0, rtol=1e-6)
    assert info["collision"] is None and world.n_actions == 4


def test_step_returns_python_types():
    world = hand_world()
    world.reset()
    obs, reward, terminated, truncated, info = world.step(Action.FORWARD)
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    assert reward == 5.0 and not terminated


def test_sensor_reads_hand_computed_distance_to_a_kerb():
    # Car on road x = 0 at y = 30 facing east: the front bumper is at x = 2.25, the kerb at 3.5,
    # so the 0-degree sensor reads 1.25 m (its side rays at +-7.5 deg read more: min is 1.25).
    world = hand_world()
    _, info = world.reset(options={"pose": (0.0, 30.0, 0.0)})
    zero = int(np.argmin(np.abs(world.sensor_angles)))
    assert info["distances"][zero] == pytest.approx(1.25, abs=1e-9)
    # facing west, the outer wall at x = -3.5 is 1.25 m from the bumper at x = -2.25
    _, info = world.reset(options={"pose": (0.0, 30.0, math.pi)})
    assert info["distances"][zero] == pytest.approx(1.25, abs=1e-9)
    # the +45 deg sensor of a car facing east at (0, 30) sees the kerb x = 3.5 (or something
    # nearer) no further than 1.25 / cos(45 - 7.5 deg) away
    left45 = int(np.argmin(np.abs(world.sensor_angles - math.radians(45))))
    assert info["distances"][left45] <= 1.25 / math.cos(math.radians(37.5)) + 1e-9


def test_cone_edge_rays_meet_the_kerbs_of_a_straight_road_at_hand_computed_range():
    # On the centre line of a 7 m road, the +-7.5 deg edge rays of the forward 15 deg cone meet
    # the kerbs 3.5 m to each side after 3.5 / sin(7.5 deg) = 26.81 m: the forward reading,
    # the nearest of the cone's rays; with a single ray it sees the 30 m maximum instead.
    world = hand_world()
    _, info = world.reset(options={"pose": FREE_ROAD_POSE})
    zero = int(np.argmin(np.abs(world.sensor_angles)))
    assert info["distances"][zero] == pytest.approx(3.5 / math.sin(math.radians(7.5)), abs=1e-9)
    one_ray = World(layout="train", sensors=7, rays_per_sensor=1)
    _, info = one_ray.reset(options={"pose": FREE_ROAD_POSE})
    assert info["distances"][zero] == pytest.approx(30.0)


def test_one_left_step_follows_the_exact_arc():
    # constant speed v and yaw rate w for dt: x = x0 + R sin(w dt), y = y0 + R (1 - cos(w dt))
    world = hand_world()
    x0, y0, h0 = 0.0, 70.0, 0.0
    world.reset(options={"pose": (x0, y0, h0)})
    world.step(Action.LEFT)
    v, w, dt = 10.0, 1.5, 0.1
    r = v / w
    x, y, h = world.pose
    assert x == pytest.approx(x0 + r * math.sin(w * dt), abs=1e-12)
    assert y == pytest.approx(y0 + r * (1 - math.cos(w * dt)), abs=1e-12)
    assert h == pytest.approx(w * dt, abs=1e-12)


def test_forward_and_reverse_move_one_metre_per_step():
    world = hand_world()
    world.reset(options={"pose": FREE_ROAD_POSE})
    world.step(Action.FORWARD)
    assert world.pose[1] == pytest.approx(71.0)
    world.step(Action.REVERSE)
    world.step(Action.REVERSE)
    assert world.pose[1] == pytest.approx(69.0)


def test_driving_into_the_kerb_crashes_as_border_after_hand_computed_steps():
    # centre at x = 0 facing east: the front (x = 2.25 + n after n steps) touches the kerb at
    # x = 3.5 on step n = 2 (x = 4.25 >= 3.5) but not on step 1 (3.25 < 3.5)
    world = hand_world()
    world.reset(options={"pose": (0.0, 30.0, 0.0)})
    _, r1, term1, _, info1 = world.step(Action.FORWARD)
    assert (r1, term1, info1["collision"]) == (5.0, False, None)
    _, r2, term2, _, info2 = world.step(Action.FORWARD)
    assert (r2, term2, info2["collision"]) == (-500.0, True, "border")
    with pytest.raises(RuntimeError, match="reset"):
        world.step(Action.FORWARD)


def test_driving_into_a_parked_car_crashes_as_obstacle():
    layout = make_layout("train")
    corners = layout.obstacles[0]
    centre = corners.mean(axis=0)
    along = corners[0] - corners[1]               # the parked car's length direction
    heading = math.atan2(along[1], along[0])
    # start 8 m behind the parked car's centre, on the same line, facing it
    start = centre - 8.0 * along / np.linalg.norm(along)
    world = hand_world()
    world.reset(options={"pose": (start[0], start[1], heading)})
    # gap between the bumpers: 8 - 4.5/2 - 4.5/2 = 3.5 m, so the crash comes on step 4
    collisions = []
    for _ in range(4):
        _, reward, terminated, _, info = world.step(Action.FORWARD)
        collisions.append(info["collision"])
    assert collisions == [None, None, None, "obstacle"] and terminated and reward == -500.0


def test_truncation_after_max_steps_without_termination():
    world = World(layout="train", sensors=3, seed=0, max_steps=3)
    world.reset(options={"pose": FREE_ROAD_POSE})
    flags = [world.step(Action.FORWARD)[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)]


def test_same_seed_and_actions_give_identical_trajectories():
    def run(seed):
        world = World(layout="test", sensors=5, seed=seed, noise_std=0.3)
        rng = np.random.default_rng(123)
        obs, _ = world.reset()
        out = [obs]
        for _ in range(200):
            obs, r, term, trunc, info = world.step(int(rng.integers(4)))
            out.append(np.append(obs, [r, term, trunc]))
            if term or trunc:
                obs, _ = world.reset()
                out.append(obs)
        return np.concatenate(out)

    np.testing.assert_array_equal(run(7), run(7))
    assert not np.array_equal(run(7), run(8))


def test_reset_draws_start_poses_that_are_clear():
    world = hand_world()
    for _ in range(50):
        obs, info = world.reset()
        zero = int(np.argmin(np.abs(world.sensor_angles)))
        assert info["distances"][zero] > 8.0
        _, _, terminated, _, _ = world.step(Action.FORWARD)
        assert not terminated


def test_batch_world_matches_single_worlds_car_by_car():
    n = 6
    batch = BatchWorld(layout="train", sensors=7, n_cars=n, seed=3)
    obs, info = batch.reset()
    singles = []
    for pose in batch.poses:
        w = World(layout="train", sensors=7)
        o, _ = w.reset(options={"pose": tuple(pose)})
        singles.append(w)
        np.testing.assert_allclose(o, obs[len(singles) - 1], atol=1e-6)
    rng = np.random.default_rng(0)
    live = [True] * n              # a car the batch has restarted is no longer compared
    for _ in range(40):
        actions = rng.integers(0, 4, size=n)
        obs, rewards, term, trunc, info = batch.step(actions)
        for i, w in enumerate(singles):
            if not live[i]:
                continue
            o, r, t, tr, inf = w.step(int(actions[i]))
            np.testing.assert_allclose(o, info["final_obs"][i], atol=1e-5)
            assert r == rewards[i] and t == term[i] and tr == trunc[i]
            live[i] = not (t or tr)


def test_batch_world_autoresets_crashed_cars_and_keeps_final_obs():
    batch = BatchWorld(layout="train", sensors=3, n_cars=64, seed=0)
    batch.reset()
    seen_crash = False
    for _ in range(60):
        obs, rewards, term, trunc, info = batch.step(np.zeros(64, dtype=np.int64))  # all FORWARD
        if term.any():
            seen_crash = True
            i = np.flatnonzero(term)[0]
            assert rewards[i] == -500.0 and info["collision"][i] in (1, 2)
            assert not np.array_equal(obs[i], info["final_obs"][i])
            assert batch.poses is not None
        ok = ~(term | trunc)
        np.testing.assert_array_equal(obs[ok], info["final_obs"][ok])
    assert seen_crash


@pytest.mark.parametrize("action, error", [(4, ValueError), (-1, ValueError), (1.0, TypeError),
                                           ("0", TypeError), (True, TypeError), (None, TypeError)])
def test_bad_actions_raise_naming_the_valid_actions(action, error):
    world = hand_world()
    world.reset()
    with pytest.raises(error, match=r"0\.\.3"):
        world.step(action)


def test_numpy_integer_actions_are_accepted():
    world = hand_world()
    world.reset(options={"pose": FREE_ROAD_POSE})
    world.step(np.int64(0))
    world.step(np.array(0))


@pytest.mark.parametrize("kwargs, match", [
    ({"layout": "city"}, "layout must be one of"),
    ({"sensors": 4}, "sensors must be 3, 5 or 7"),
    ({"sensors": [0.0, 4.0]}, r"\[-pi, pi\]"),
    ({"speeed": 3}, "unknown World option"),
    ({"dt": -0.1}, "dt must be a positive number"),
    ({"rays_per_sensor": 0}, "rays_per_sensor must be an integer"),
    ({"render_mode": "window"}, "render_mode must be"),
])
def test_bad_world_arguments_raise_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        World(**kwargs)


def test_bad_batch_actions_raise():
    batch = BatchWorld(n_cars=4, seed=0)
    batch.reset()
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        batch.step(np.zeros(3, dtype=int))
    with pytest.raises(ValueError, match="0..3"):
        batch.step(np.array([0, 1, 2, 7]))


def test_custom_sensor_angles_and_single_ray_cones():
    world = World(sensors=[-0.5, 0.0, 0.5], rays_per_sensor=1, seed=0)
    obs, info = world.reset(options={"pose": (0.0, 30.0, 0.0)})
    assert obs.shape == (3,)
    # a single ray at +-0.5 rad from (2.25, 30) hits the kerb x = 3.5 at 1.25 / cos(0.5)
    assert info["distances"][0] == pytest.approx(1.25 / math.cos(0.5), abs=1e-9)
    assert info["distances"][1] == pytest.approx(1.25, abs=1e-9)


def test_rgb_array_render_has_the_papers_colours():
    world = World(layout="train", sensors=7, seed=0, render_mode="rgb_array")
    world.reset()
    frame = world.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    colours = {tuple(c) for c in frame.reshape(-1, 3)[::7]}
    for name, rgb in {"blue car": (30, 80, 230), "red obstacles": (220, 30, 30),
                      "green roundabout": (40, 170, 60), "black borders": (0, 0, 0)}.items():
        assert rgb in colours, f"no {name} in the frame"
    world.close()


def test_render_without_mode_says_how_to_enable_it():
    world = hand_world()
    world.reset()
    with pytest.raises(RuntimeError, match="render_mode"):
        world.render()


def test_gymnasium_env_checker_passes_without_warnings():
    gymnasium = pytest.importorskip("gymnasium")
    from gymnasium.utils.env_checker import check_env

    import qavoid.gym  # noqa: F401  (registers the ids)

    for env_id in ("qavoid/Urban-v0", "qavoid/UrbanTest-v0"):
        env = gymnasium.make(env_id, render_mode="rgb_array")
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(env.unwrapped)
        env.close()


def test_import_qavoid_pulls_in_neither_pygame_nor_matplotlib():
    code = ("import sys, qavoid; from qavoid import World, QTable, MLPQ, train, evaluate; "
            "w = World(); w.reset(); w.step(0); "
            "bad = [m for m in ('pygame', 'matplotlib') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr


def test_reward_reverse_option_sets_the_reward_of_backward_steps_only():
    world = World(layout="train", sensors=7, reward_reverse=0.0)
    world.reset(options={"pose": FREE_ROAD_POSE})
    assert world.step(Action.REVERSE)[1] == 0.0
    assert world.step(Action.FORWARD)[1] == 5.0
    batch = BatchWorld(layout="train", sensors=7, n_cars=3, seed=0, reward_reverse=-1.0)
    batch.reset()
    _, rewards, terminated, _, _ = batch.step(np.array([1, 0, 2]))
    expected = np.where(terminated, -500.0, [-1.0, 5.0, 5.0])
    np.testing.assert_array_equal(rewards, expected)
    # the paper's reward is the default: +5 for a step backwards too
    default = World(layout="train", sensors=7)
    default.reset(options={"pose": FREE_ROAD_POSE})
    assert default.step(Action.REVERSE)[1] == 5.0


def test_human_render_mode_shows_frames_in_a_window_and_returns_none():
    # SDL's dummy video driver (tests/conftest.py) gives pygame a window without a display
    world = World(layout="train", sensors=3, seed=0, render_mode="human")
    world.reset()
    assert world.render() is None
    import pygame

    assert pygame.display.get_surface() is not None and pygame.display.get_surface().get_size()[0] > 0
    world.close()
    assert not pygame.display.get_init()


@pytest.mark.parametrize("sensors, rays", [(7, 3), (5, 3), (3, 1), (7, 4)])
def test_each_reading_is_the_nearest_of_its_own_cone_rays(sensors, rays):
    # reference: cast every ray of every cone with the all-pairs formula, no sharing of rays
    from qavoid.geometry import cast_rays_allpairs

    world = World(layout="test", sensors=sensors, seed=5, rays_per_sensor=rays)
    half = math.radians(world.options["cone_deg"]) / 2
    spread = np.linspace(-half, half, rays) if rays > 1 else np.zeros(1)
    layout = world.layout
    for _ in range(20):
        _, info = world.reset()
        x, y, h = world.pose
        front = np.array([[x + 2.25 * math.cos(h), y + 2.25 * math.sin(h)]])
        angles = (h + world.sensor_angles[:, None] + spread[None, :]).reshape(1, -1)
        ref = cast_rays_allpairs(front, angles, layout.segments, layout.circles, 30.0)
        np.testing.assert_allclose(info["distances"], ref.reshape(sensors, rays).min(axis=1),
                                   rtol=0, atol=1e-9)


@pytest.mark.parametrize("reward", ["paper", "progress"])
@pytest.mark.parametrize("layout, options", [("train", {"max_steps": 60}),
                                             ("test", {"noise_std": 0.4, "max_steps": 200}),
                                             ("random", {"layout_seed": 11, "max_steps": 90})])
def test_world_and_batch_of_one_agree_exactly_over_thousands_of_random_steps(layout, options, reward):
    world = World(layout=layout, sensors=7, seed=4, reward=reward, **options)
    batch = BatchWorld(layout=layout, sensors=7, n_cars=1, seed=4, reward=reward, **options)
    obs, info = world.reset()
    b_obs, b_info = batch.reset()
    np.testing.assert_array_equal(obs, b_obs[0])
    names = {0: None, 1: "obstacle", 2: "border"}
    ends = 0
    for a in np.random.default_rng(7).integers(0, 4, 2500).tolist():
        obs, reward, terminated, truncated, info = world.step(a)
        b_obs, b_reward, b_term, b_trunc, b_info = batch.step(np.array([a]))
        np.testing.assert_array_equal(obs, b_info["final_obs"][0])
        np.testing.assert_array_equal(info["distances"], b_info["distances"][0])
        assert info["pose"] == tuple(b_info["poses"][0].tolist())
        assert (reward, terminated, truncated) == (b_reward[0], b_term[0], b_trunc[0])
        assert info["collision"] == names[int(b_info["collision"][0])]
        assert info["steps"] == b_info["steps"][0]
        if terminated or truncated:
            ends += 1
            obs, info = world.reset()
            np.testing.assert_array_equal(obs, b_obs[0])
            assert info["pose"] == tuple(batch.poses[0].tolist())
    assert ends >= 10                      # crashes and truncations were both compared


def test_a_fast_car_driving_forward_crashes_into_the_outer_wall_instead_of_leaving_town():
    world = World(layout="train", sensors=3, seed=0, speed=100.0)
    world.reset(options={"pose": (0.0, 70.0, math.pi)})      # heading west, the wall 3.5 m away
    x0, y0, x1, y1 = world.layout.bounds
    for _ in range(200):
        _, reward, terminated, _, info = world.step(Action.FORWARD)
        x, y, _ = info["pose"]
        assert x0 - 3 < x < x1 + 3 and y0 - 3 < y < y1 + 3   # never beyond the wall
        if terminated:
            break
    assert terminated and reward == -500.0 and info["collision"] == "border"


@pytest.mark.parametrize("speed, dt", [(100.0, 0.1), (40.0, 0.5), (10.0, 3.0)])
def test_fast_cars_never_leave_the_town_in_any_layout(speed, dt):
    for layout in ("train", "test"):
        batch = BatchWorld(layout=layout, sensors=3, n_cars=32, seed=1, speed=speed, dt=dt)
        batch.reset()
        x0, y0, x1, y1 = batch.layout.bounds
        rng = np.random.default_rng(0)
        for _ in range(40):
            _, _, _, _, info = batch.step(rng.integers(0, 4, 32))
            p = info["poses"]
            # a car stops at the first piece that touches the wall: within a piece of it
            piece = batch.car_length / 2 + batch.car_length
            assert (p[:, 0] > x0 - piece).all() and (p[:, 0] < x1 + piece).all()
            assert (p[:, 1] > y0 - piece).all() and (p[:, 1] < y1 + piece).all()


def test_a_thin_wall_stops_a_car_that_would_jump_over_it_in_one_step():
    # the kerb at x = 3.5 east of the road x = 0: 10 m a step would jump the body over it
    world = World(layout="train", sensors=3, seed=0, speed=100.0)
    world.reset(options={"pose": (0.0, 70.0, 0.0)})           # heading east, kerb 3.5 m away
    _, reward, terminated, _, info = world.step(Action.FORWARD)
    assert terminated and info["collision"] == "border" and info["pose"][0] < 3.5 + 2.25 + 2.25


def test_default_speed_is_one_piece_per_step_and_a_fast_step_is_cut_in_pieces():
    from qavoid.kinematics import pieces_of

    v, w = np.array([10.0, -10.0, 10.0, 10.0]), np.array([0.0, 0.0, 1.5, -1.5])
    assert pieces_of(v, w, 0.1, 4.5).tolist() == [1, 1, 1, 1]
    # 10 m a step, pieces of at most half the 4.5 m car: 5 pieces
    assert pieces_of(10 * v, w, 0.1, 4.5).tolist() == [5, 5, 5, 5]


@pytest.mark.parametrize("pose, where", [((1e4, 1e4, 0.0), "outside the town"),
                                         ((30.0, 30.0, 0.0), "inside a city block"),
                                         ((65.0, 55.0, 0.0), "inside a city block or an obstacle"),
                                         ((0.0, 70.0 - 0.0, 0.0) , None)])
def test_reset_refuses_a_start_pose_off_the_road_and_names_it(pose, where):
    world = hand_world()
    if where is None:
        world.reset(options={"pose": pose})                   # on the road: accepted
        return
    with pytest.raises(ValueError, match=re.escape(str(pose)) + ".*" + where):
        world.reset(options={"pose": pose})


def test_reset_refuses_a_start_pose_whose_body_touches_a_kerb():
    with pytest.raises(ValueError, match="touching the border"):
        hand_world().reset(options={"pose": (2.8, 70.0, 0.0)})   # front corners past x = 3.5


def test_default_speed_and_dt_drive_as_the_regression_fixture_says():
    # A regression fixture for these seeds and actions: the step indices at which the car
    # crashed, the rewards' sum and the last pose (regenerate by printing seen, total and
    # info["pose"] at the end of this loop). A change to the engine that moves any of them is seen.
    obstacle = [44, 207, 439, 745, 752]
    border = [17, 36, 102, 123, 183, 239, 251, 269, 292, 309, 325, 329, 350, 360, 369, 406, 417,
              478, 504, 529, 570, 579, 628, 641, 664, 670, 680, 732, 778, 794, 804, 847, 881, 905,
              918, 936, 1005, 1025, 1035, 1052, 1067, 1086, 1106, 1115, 1124, 1147, 1179, 1210,
              1234, 1246, 1293, 1327, 1360, 1388, 1398, 1413, 1425, 1444, 1486, 1499]
    world = World(layout="train", sensors=7, seed=4)
    world.reset()
    seen, total = {"obstacle": [], "border": []}, 0.0
    for i, a in enumerate(np.random.default_rng(7).integers(0, 4, 1500).tolist()):
        _, reward, terminated, truncated, info = world.step(a)
        total += reward
        if terminated or truncated:
            seen[info["collision"]].append(i)
            world.reset()
    assert seen == {"obstacle": obstacle, "border": border}
    assert total == -25325.0
    np.testing.assert_allclose(world.pose, (129.05854401, 21.971191199, -1.593512014), rtol=0, atol=1e-6)
