"""Silent accepts and late failures: each value is refused at the call that receives it, in one line.

Grouped by kind: numbers checked at the dtype they are stored in; booleans that are booleans;
arguments that are not what a function works on; choices that would otherwise be silently
overridden. Each refusal is checked to leave the object unchanged where it has state.
"""
import numpy as np
import pytest

from qavoid.mlpq import MLPQ, MLPQConfig, WORLD_REWARD_SCALE
from qavoid.optim import OPTIMIZERS, Adam
from qavoid.policies import LaneKeeper, Reflex, Rocking
from qavoid.qtable import QTable
from qavoid.replay import ReplayBuffer
from qavoid.world import World


def small_mlpq(**kw):
    return MLPQ(3, 4, hidden=(8,), batch_size=4, buffer_size=50, learning_starts=4, seed=0, **kw)


def one_line(info):
    message = str(info.value)
    assert message and "\n" not in message
    return message


# ---- numbers checked at the dtype they are stored in ---------------------------------------
@pytest.mark.parametrize("where,value", [("obs", 1e40), ("next_obs", -1e39), ("reward", 1e39), ("reward", -3.5e38)])
def test_mlpq_observe_refuses_what_overflows_its_float32_buffer_and_stores_nothing(where, value):
    agent = small_mlpq()
    args = {"obs": np.zeros(3), "action": 1, "reward": 0.0, "next_obs": np.zeros(3), "terminated": False}
    args[where] = np.array([0.0, value, 0.0]) if where != "reward" else value
    with pytest.raises(ValueError, match=rf"{where} must (fit in float32|be a finite number in)") as info:
        agent.observe(**args)
    assert "3.4" in one_line(info)  # the bound is in the message
    assert len(agent.replay) == 0 and agent.steps == 0


def test_values_that_fit_float32_are_accepted_up_to_its_largest():
    buf = ReplayBuffer(4, 2)
    big = float(np.finfo(np.float32).max)
    buf.add(np.array([big, -big]), 0, big, np.zeros(2), False)
    assert np.isfinite(buf.obs[0]).all() and buf.reward[0] == np.float32(big)


def test_add_batch_refuses_rewards_and_observations_that_overflow_float32():
    buf = ReplayBuffer(10, 2)
    with pytest.raises(ValueError, match=r"reward must fit in float32"):
        buf.add_batch(np.zeros((2, 2)), np.zeros(2, int), np.array([0.0, 1e39]), np.zeros((2, 2)), np.zeros(2, bool))
    with pytest.raises(ValueError, match=r"obs must fit in float32"):
        buf.add_batch(np.full((2, 2), 1e300), np.zeros(2, int), np.zeros(2), np.zeros((2, 2)), np.zeros(2, bool))
    assert len(buf) == 0


# ---- actions and flags -------------------------------------------------------------------
@pytest.mark.parametrize("action", [-1, 1.7, np.float64(2.0), "1", None, True])
def test_the_replay_buffer_refuses_actions_that_are_not_integers_ge_0(action):
    buf = ReplayBuffer(4, 2)
    with pytest.raises((TypeError, ValueError), match=r"action must be an int"):
        buf.add(np.zeros(2), action, 0.0, np.zeros(2), False)
    assert len(buf) == 0


def test_a_buffer_that_knows_its_actions_refuses_99():
    buf = ReplayBuffer(4, 2, n_actions=4)
    with pytest.raises(ValueError, match=r"action must be an integer in 0\.\.3, got 99"):
        buf.add(np.zeros(2), 99, 0.0, np.zeros(2), False)
    with pytest.raises(ValueError, match=r"action must hold integers in 0\.\.3, got values from 0 to 99"):
        buf.add_batch(np.zeros((2, 2)), np.array([0, 99]), np.zeros(2), np.zeros((2, 2)), np.zeros(2, bool))
    assert len(buf) == 0


@pytest.mark.parametrize("terminated", [7, "no", "False", None, 0.5, 1.0, [True]])
def test_terminated_must_be_a_boolean_in_the_buffer_and_both_agents(terminated):
    buf = ReplayBuffer(4, 2)
    with pytest.raises(TypeError, match=r"terminated must be True or False \(or 0 / 1\), got"):
        buf.add(np.zeros(2), 0, 0.0, np.zeros(2), terminated)
    agent = small_mlpq()
    with pytest.raises(TypeError, match=r"terminated must be True or False"):
        agent.observe(np.zeros(3), 0, 0.0, np.zeros(3), terminated)
    table = QTable(5, 4, seed=0)
    with pytest.raises(TypeError, match=r"terminated must be True or False"):
        table.update(0, 0, 1.0, 1, terminated)
    assert len(buf) == 0 and len(agent.replay) == 0 and table.steps == 0 and not table.q.any()


@pytest.mark.parametrize("terminated,stored", [(True, 1.0), (False, 0.0), (np.bool_(True), 1.0), (1, 1.0),
                                               (0, 0.0), (np.int64(1), 1.0), (np.array(True), 1.0)])
def test_numpy_booleans_and_the_integers_0_and_1_are_accepted_as_flags(terminated, stored):
    buf = ReplayBuffer(4, 2)
    buf.add(np.zeros(2), 0, 0.0, np.zeros(2), terminated)
    assert buf.terminated[0] == stored


def test_add_batch_refuses_terminated_flags_other_than_0_and_1():
    buf = ReplayBuffer(10, 2)
    with pytest.raises(ValueError, match=r"terminated must hold only 0 and 1 \(True / False\), got 7"):
        buf.add_batch(np.zeros((2, 2)), np.zeros(2, int), np.zeros(2), np.zeros((2, 2)), np.array([0, 7]))
    with pytest.raises(ValueError, match=r"terminated must be an array of booleans"):
        buf.add_batch(np.zeros((2, 2)), np.zeros(2, int), np.zeros(2), np.zeros((2, 2)), np.array(["a", "b"]))
    buf.add_batch(np.zeros((2, 2)), np.zeros(2, int), np.zeros(2), np.zeros((2, 2)), np.array([1.0, 0.0]))
    assert buf.terminated[:2].tolist() == [1.0, 0.0]


@pytest.mark.parametrize("value", ["no", "yes", "False", None, 2, 0.0])
def test_double_dqn_must_be_a_boolean(value):
    with pytest.raises(TypeError, match=r"double_dqn must be True or False \(or 0 / 1\), got"):
        MLPQConfig(double_dqn=value)


@pytest.mark.parametrize("value,expected", [(np.bool_(False), False), (0, False), (1, True), (True, True)])
def test_double_dqn_takes_numpy_booleans_and_0_or_1(value, expected):
    assert MLPQConfig(double_dqn=value).double_dqn is expected


# ---- arguments that are not what a function works on ----------------------------------------
@pytest.mark.parametrize("name", sorted(OPTIMIZERS))
def test_optimizer_load_state_dict_of_none_is_a_type_error_saying_what_it_takes(name):
    opt = OPTIMIZERS[name]([np.ones(2)], lr=0.1)
    with pytest.raises(TypeError, match=r"state must be a dict \(from state_dict\(\)\), got NoneType"):
        opt.load_state_dict(None)
    assert opt.t == 0


@pytest.mark.parametrize("world", [None, "train", 7])
def test_mlpq_for_world_of_something_else_is_a_type_error_naming_it(world):
    with pytest.raises(TypeError, match=r"world must be a World or BatchWorld"):
        MLPQ.for_world(world)


def test_mlpq_for_world_refuses_a_config_that_is_not_an_mlpq_config():
    with pytest.raises(TypeError, match=r"config must be an MLPQConfig, got dict"):
        MLPQ.for_world(World(sensors=3, seed=0), config={"hidden": (8,)})


def test_reflex_needs_a_sensor_on_each_side_instead_of_always_turning_right():
    with pytest.raises(ValueError, match=r"Reflex needs at least one sensor on each side"):
        Reflex([0.0])
    with pytest.raises(ValueError, match=r"Reflex needs at least one sensor on each side"):
        Reflex([0.0, 0.5, 1.0])
    reflex = Reflex([0.0, 0.8, -0.8])
    # left free, right close, ahead in between: it turns LEFT (the freer side), as by hand
    assert reflex.act(np.array([10.0, 25.0, 5.0]) / 30.0) == 2


@pytest.mark.parametrize("name,value", [("reverse_m", np.nan), ("reverse_m", -1.0), ("reverse_m", "3"),
                                        ("reverse_m", np.inf)])
def test_policy_distances_must_be_finite_metres_in_range(name, value):
    with pytest.raises(ValueError, match=rf"{name} must be a finite number in \[0, 30\]"):
        Reflex([0.0, 0.8, -0.8], **{name: value})
    with pytest.raises(ValueError, match=rf"{name} must be a finite number"):
        LaneKeeper([0.0, 0.8, -0.8], **{name: value})


def test_lane_keeper_turns_before_it_reverses():
    with pytest.raises(ValueError, match=r"turn_m must be a finite number in \[5, 30\], got 2"):
        LaneKeeper([0.0, 0.8, -0.8], reverse_m=5.0, turn_m=2.0)


def test_a_nan_reading_is_refused_by_the_policies_instead_of_reading_as_far():
    for policy in (Reflex([0.0, 0.8, -0.8]), LaneKeeper([0.0, 0.8, -0.8])):
        with pytest.raises(ValueError, match=r"obs must hold finite readings"):
            policy.act(np.array([np.nan, 0.5, 0.5]))


def test_rocking_act_batch_on_an_empty_batch_gives_no_actions_and_keeps_its_rhythm():
    rocking = Rocking()
    assert rocking.act_batch(np.zeros((0, 1))).shape == (0,)
    assert rocking.act_batch(np.zeros((2, 1))).tolist() == [0, 0]   # FORWARD first, still
    assert rocking.act_batch(np.zeros((2, 1))).tolist() == [1, 1]
    with pytest.raises(ValueError, match=r"obs must have shape \(N, 1\), got shape \(3,\)"):
        rocking.act_batch(np.zeros(3))


# ---- choices that were silently overridden -----------------------------------------------
def test_for_world_puts_rewards_on_the_worlds_scale_unless_the_user_chose_one():
    world = World(sensors=3, seed=0)
    assert MLPQ.for_world(world, hidden=(8,)).config.reward_scale == WORLD_REWARD_SCALE
    # a config left at the generic 1.0 is not a choice: the World's 0.01
    assert MLPQ.for_world(world, config=MLPQConfig(hidden=(8,))).config.reward_scale == WORLD_REWARD_SCALE
    # any other scale in a config is one, and so is a keyword, 1.0 included
    assert MLPQ.for_world(world, config=MLPQConfig(hidden=(8,), reward_scale=0.5)).config.reward_scale == 0.5
    assert MLPQ.for_world(world, config=MLPQConfig(hidden=(8,)), reward_scale=1.0).config.reward_scale == 1.0
    assert MLPQ.for_world(world, hidden=(8,), reward_scale=1.0).config.reward_scale == 1.0


def test_an_adam_state_with_a_negative_second_moment_is_refused_before_it_makes_nan():
    opt = Adam([np.ones(2)], lr=0.1)
    state = opt.state_dict()
    state["v.0"] = np.array([0.1, -0.1])
    with pytest.raises(ValueError, match=r"state\['v.0'\] must be >= 0.0, got -0.1"):
        opt.load_state_dict(state)
    assert not opt.state["v"][0].any()
