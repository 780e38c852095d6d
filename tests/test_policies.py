"""Baseline policies (qavoid.policies) and the progress reward, against hand-worked cases."""
import math

import numpy as np
import pytest

from qavoid import World, evaluate
from qavoid.evaluation import count_cells
from qavoid.policies import BASELINES, LaneKeeper, Reflex, Rocking
from qavoid.world import Action, step_reward

ANGLES7 = np.radians([-75, -60, -45, 0, 45, 60, 75])


def reading(**by_angle):
    """A 7-sensor observation: 30 m everywhere except the named angles (e.g. a0=1.0, l45=3)."""
    d = np.full(7, 30.0)
    names = {"r75": 0, "r60": 1, "r45": 2, "a0": 3, "l45": 4, "l60": 5, "l75": 6}
    for name, metres in by_angle.items():
        d[names[name]] = metres
    return d / 30.0


def test_lane_keeper_follows_its_four_rules_in_order():
    lk = LaneKeeper(ANGLES7)
    assert lk.act(reading()) == Action.FORWARD                         # all clear
    assert lk.act(reading(a0=1.2)) == Action.REVERSE                    # boxed in
    assert lk.act(reading(a0=5.0, l45=9.0, r45=4.0)) == Action.LEFT     # turn to the freer side
    assert lk.act(reading(a0=5.0, l45=4.0, r45=9.0)) == Action.RIGHT
    assert lk.act(reading(l60=2.4)) == Action.RIGHT                     # kerb on the left: 2.4 < 2.5 m
    assert lk.act(reading(l60=2.6)) == Action.FORWARD                   # 2.6 m at 60 deg is far enough
    assert lk.act(reading(r75=1.5)) == Action.LEFT                      # kerb on the right: 1.5 < 1.6 m
    assert lk.act(reading(r75=1.7)) == Action.FORWARD


def test_reflex_reverses_close_and_turns_to_the_freer_side():
    rf = Reflex(ANGLES7)
    assert rf.act(reading(a0=2.0)) == Action.REVERSE
    assert rf.act(reading()) == Action.FORWARD
    assert rf.act(reading(r45=3.0, r60=3.0, r75=3.0)) == Action.LEFT


def test_rocking_alternates_forward_and_reverse_whatever_it_sees():
    rk = Rocking(ANGLES7)
    actions = [rk.act(reading(a0=float(d))) for d in (30, 0.5, 30, 2, 9)]
    assert actions == [Action.FORWARD, Action.REVERSE, Action.FORWARD, Action.REVERSE, Action.FORWARD]
    rk.reset()
    assert rk.act(reading()) == Action.FORWARD


def test_policies_refuse_an_observation_of_the_wrong_size():
    with pytest.raises(ValueError, match=r"obs must have shape \(7,\)"):
        LaneKeeper(ANGLES7).act(np.ones(3))


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_every_baseline_acts_on_a_batch_as_on_single_observations(name):
    world = World(layout="train", sensors=5, seed=0)
    policy, twin = BASELINES[name].for_world(world), BASELINES[name].for_world(world)
    obs = np.stack([world.reset()[0] for _ in range(4)])
    batch = policy.act_batch(obs)
    assert batch.dtype == np.int64 and batch.shape == (4,)
    if name != "rocking":  # rocking moves all cars in step; single calls advance its sequence
        assert batch.tolist() == [twin.act(o) for o in obs]


def test_progress_reward_pays_forward_costs_reverse_four_times_and_nothing_for_a_full_lock_turn():
    # by hand: 5 * (v / speed - |w| / turn_rate), a reverse metre counted 4 times, at 10 m/s, 1.5 rad/s
    v = np.array([10.0, -10.0, 10.0, 10.0])
    w = np.array([0.0, 0.0, 1.5, -1.5])
    assert step_reward("progress", v, w, 0.1, 10.0, 1.5).tolist() == [5.0, -20.0, 0.0, 0.0]
    assert step_reward("paper", v, w, 0.1, 10.0, 1.5, reward_reverse=2.0).tolist() == [5.0, 2.0, 5.0, 5.0]
    # half speed straight on is half the progress; half lock at full speed, half of it
    assert float(step_reward("progress", 5.0, 0.0, 0.1, 10.0, 1.5)) == 2.5
    assert float(step_reward("progress", 10.0, 0.75, 0.1, 10.0, 1.5)) == 2.5
    assert float(step_reward("progress", -5.0, 0.0, 0.1, 10.0, 1.5)) == -10.0  # half speed back: 4 x -2.5


def test_rocking_on_the_spot_loses_under_progress_and_earns_everything_under_paper():
    # 50 forward-back pairs: progress 50 * (5 - 20) = -750, paper 100 * 5
    for reward, per_step in (("progress", -7.5), ("paper", 5.0)):
        world = World(layout="train", sensors=7, seed=3, reward=reward)
        world.reset()
        total = sum(world.step(a)[1] for a in [Action.FORWARD, Action.REVERSE] * 50)
        assert total == per_step * 100


def test_circling_at_full_lock_earns_nothing_under_progress():
    world = World(layout="random", sensors=3, seed=0, reward="progress", layout_seed=1)
    world.reset()
    rewards = [world.step(Action.LEFT)[1] for _ in range(5)]
    assert all(r in (0.0, -500.0) for r in rewards)


def test_progress_refuses_reward_reverse_and_unknown_rewards():
    with pytest.raises(ValueError, match="reward_reverse applies to reward='paper' only"):
        World(reward="progress", reward_reverse=0.0)
    with pytest.raises(ValueError, match=r"option reward must be one of \('paper', 'progress'\), got 'fast'"):
        World(reward="fast")


def test_count_cells_counts_distinct_ten_metre_squares():
    # (0,0) and (9.9, 0) share a square; (10, 0) and (-0.1, 5) are two more
    assert count_cells([[0.0, 0.0], [9.9, 0.0], [10.0, 0.0], [-0.1, 5.0]]) == 3
    assert count_cells(np.zeros((0, 2))) == 0


def test_evaluate_counts_the_cells_a_rocking_car_sits_in():
    world = World(layout="train", sensors=7, seed=5)
    _, info = world.reset(seed=5)
    x, y, h = info["pose"]
    # it alternates between 1 m ahead of its start and its start: those squares, by hand
    expected = count_cells([[x + math.cos(h), y + math.sin(h)], [x, y]])
    report = evaluate(Rocking.for_world(world), world, steps=200, seed=5)
    assert report.crashes == 0 and report.reverse_share == 0.5 and report.net_forward_km == 0.0
    assert report.cells_visited == expected


def test_the_lane_keeper_tours_the_test_town_without_reversing():
    world = World(layout="test", sensors=7, seed=1)
    report = evaluate(LaneKeeper.for_world(world), world, steps=3_000)
    assert report.reverse_share == 0.0 and report.crashes == 0
    assert report.cells_visited >= 40      # 3 km of road, not one loop: measured 145 in 17.5 km
