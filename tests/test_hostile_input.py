"""Bad data is refused at the call that receives it, naming the argument, the value and what is accepted.

Each test is one case a hostile user tried: without the check, the value was
accepted and failed ~1,000 calls later, or silently became something else.
"""
import numpy as np
import pytest

from qavoid import checks
from qavoid.evaluation import evaluate
from qavoid.mlpq import MLPQ, MLPQConfig
from qavoid.qtable import Discretiser, QTable, QTableConfig
from qavoid.world import World


def small_mlpq(**kw):
    return MLPQ(3, 4, hidden=(8,), batch_size=4, buffer_size=50, learning_starts=4, seed=0, **kw)


@pytest.mark.parametrize("action", [7, -1, 4, 2.0, True, np.array(2.7), "1", None])
def test_mlpq_observe_refuses_a_bad_action_before_storing_it(action):
    agent = small_mlpq()
    with pytest.raises((ValueError, TypeError), match=r"action must be an integer in 0\.\.3, got"):
        agent.observe(np.zeros(3), action, 0.0, np.zeros(3), False)
    assert len(agent.replay) == 0 and agent.steps == 0


@pytest.mark.parametrize("where", ["obs", "next_obs", "reward"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_mlpq_observe_refuses_non_finite_data_and_the_weights_stay_finite(where, bad):
    agent = small_mlpq()
    for _ in range(5):  # learning is due from the 4th transition on
        agent.observe(np.full(3, 0.5), 1, 1.0, np.full(3, 0.5), False)
    obs, next_obs, reward = np.full(3, 0.5), np.full(3, 0.5), 1.0
    if where == "reward":
        reward = bad
    else:
        (obs if where == "obs" else next_obs)[1] = bad
    with pytest.raises(ValueError, match=f"{where} must be (a )?finite"):
        agent.observe(obs, 1, reward, next_obs, False)
    assert len(agent.replay) == 5
    for _ in range(20):
        agent.learn()
    assert all(np.isfinite(p).all() for p in agent.online.params)


def test_mlpq_observe_batch_refuses_out_of_range_actions_and_nan_rewards():
    agent = small_mlpq()
    with pytest.raises(ValueError, match=r"actions must hold integers in 0\.\.3, got values from 0 to 7"):
        agent.observe_batch(np.zeros((2, 3)), np.array([0, 7]), np.zeros(2), np.zeros((2, 3)), np.zeros(2, bool))
    with pytest.raises(ValueError, match="reward must be finite, got nan"):
        agent.observe_batch(np.zeros((2, 3)), np.array([0, 1]), np.array([0.0, np.nan]), np.zeros((2, 3)),
                            np.zeros(2, bool))
    assert len(agent.replay) == 0


@pytest.mark.parametrize("shape", [(2, 3), (4,), (1, 3), ()])
def test_mlpq_act_refuses_anything_but_one_observation(shape):
    agent = small_mlpq()
    with pytest.raises(ValueError, match=r"obs must be a number array of shape \(3,\), got dtype float64 with shape"):
        agent.act(np.zeros(shape), explore=False)


def test_mlpq_act_refuses_a_nan_observation():
    with pytest.raises(ValueError, match="obs must be finite"):
        small_mlpq().act(np.array([0.1, np.nan, 0.2]), explore=False)


@pytest.mark.parametrize("hidden, error", [("256", TypeError), (256, TypeError), ((0,), ValueError),
                                           ((32, -1), ValueError), ((2.5,), ValueError), ((True,), ValueError)])
def test_mlpq_hidden_must_be_a_sequence_of_positive_ints(hidden, error):
    with pytest.raises(error, match="hidden"):
        MLPQ(3, 4, hidden=hidden)


@pytest.mark.parametrize("field, value", [("epsilon_start", 1.5), ("epsilon_end", -0.1), ("gamma", float("nan")),
                                          ("lr", 0.0), ("batch_size", 0), ("learning_starts", -1),
                                          ("reward_scale", float("inf")), ("tau", 2.0)])
def test_mlpq_config_refuses_out_of_range_hyperparameters(field, value):
    with pytest.raises(ValueError, match=f"{field} must be .*, got {value!r}"):
        MLPQConfig(**{field: value})


@pytest.mark.parametrize("field, value", [("epsilon_end", 5), ("epsilon", -1), ("alpha", 1.5), ("gamma", 2),
                                          ("epsilon_decay_steps", -5)])
def test_qtable_refuses_out_of_range_hyperparameters(field, value):
    with pytest.raises(ValueError, match=f"{field} must be .*, got {value!r}"):
        QTable(4, 2, **{field: value})
    with pytest.raises(ValueError, match=field):
        QTableConfig(**{field: value})


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_qtable_refuses_a_non_finite_observation_instead_of_calling_it_state_0(bad):
    world = World(sensors=3, seed=0)
    agent = QTable.for_world(world, seed=0)
    obs = np.array([0.5, bad, 0.5], np.float32)
    with pytest.raises(ValueError, match="obs must hold finite sensor readings"):
        agent.observe(obs, 0, 5.0, np.full(3, 0.5, np.float32), False)
    with pytest.raises(ValueError, match="obs must hold finite sensor readings"):
        agent.act(obs)
    assert agent.steps == 0 and not agent.q.any()


def test_qtable_update_refuses_a_non_finite_reward_and_an_action_out_of_range():
    agent = QTable(4, 2)
    with pytest.raises(ValueError, match="reward must be a finite number, got nan"):
        agent.update(0, 1, float("nan"), 1, False)
    with pytest.raises(ValueError, match=r"action must be an integer in 0\.\.1, got -1"):
        agent.update(0, -1, 1.0, 1, False)
    assert not agent.q.any()


def test_qtable_act_refuses_a_batch_given_as_one_observation():
    agent = QTable.for_world(World(sensors=3, seed=0))
    with pytest.raises(ValueError, match=r"obs must be one observation of shape \(obs_dim,\), got shape \(2, 3\)"):
        agent.act(np.zeros((2, 3), np.float32))


def test_discretiser_refuses_more_states_than_int64_can_number():
    with pytest.raises(ValueError, match="18,446,744,073,709,551,616 states"):
        Discretiser(16, range(1, 16))
    assert Discretiser(15, range(1, 16)).n_states == 16 ** 15  # the largest that fits


def test_a_nan_model_is_refused_at_load_and_by_evaluate(tmp_path):
    agent = MLPQ(3, 4, hidden=(8,), seed=0)
    agent.online.params[0][0, 0] = np.nan
    world = World(sensors=3, seed=1)
    with pytest.raises(ValueError, match=r"the model has non-finite weights \(1 NaN or infinite values\)"):
        evaluate(agent, world, steps=10)
    path = tmp_path / "nan.npz"
    agent.save(path)
    with pytest.raises(ValueError, match="weights 'online.0' must be finite, got nan"):
        MLPQ.load(path)


def test_evaluate_names_the_sensor_mismatch_of_model_and_world():
    agent = MLPQ(7, 4, hidden=(8,), seed=0)
    with pytest.raises(ValueError, match="the model has 7 sensors, the World has 3"):
        evaluate(agent, World(sensors=3, seed=1), steps=10)
    qtable = QTable.for_world(World(sensors=5))
    with pytest.raises(ValueError, match="the model has 5 sensors, the World has 3"):
        evaluate(qtable, World(sensors=3, seed=1), steps=10)


def test_gym_adapter_takes_actions_as_gymnasium_discrete_defines_them():
    gymnasium = pytest.importorskip("gymnasium")
    import qavoid.gym  # noqa: F401  (registers the environments)

    env = gymnasium.make("qavoid/Urban-v0", sensors=3).unwrapped
    env.reset(seed=0)
    space = env.action_space
    for bad in (np.array(2.7), np.array(True), 2.0, np.array([1]), 4, -1):
        assert not space.contains(bad)
        with pytest.raises((ValueError, TypeError), match=r"action must be an integer in 0\.\.3"):
            env.step(bad)
    for good in (np.int64(2), np.array(1), 0):
        assert space.contains(good)
        env.step(good)
        env.reset()


def test_checks_name_the_argument_the_value_and_what_is_accepted():
    with pytest.raises(ValueError, match=r"^n must be an integer in 1\.\.3, got 5$"):
        checks.integer("n", 5, 1, 3)
    with pytest.raises(ValueError, match=r"^x must be a finite number in \(0, 1\], got 0$"):
        checks.number("x", 0, 0.0, 1.0, low_open=True)
    with pytest.raises(ValueError, match=r"^seed must be an integer >= 0, got -1$"):
        checks.seed("seed", -1)
    assert checks.integer("n", np.int32(3), 1) == 3 and type(checks.integer("n", np.int32(3))) is int
    assert checks.int_sequence("hidden", [4, np.int64(8)]) == (4, 8)
    assert checks.action("a", np.array(3), 4) == 3


def test_the_fast_finite_check_agrees_with_isfinite_on_every_kind_of_entry():
    # checks.observation tests finiteness with one dot product; brute force: np.isfinite
    rng = np.random.default_rng(0)
    specials = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 1e-300, 1e200, -1e200, 3e38, 1.0])
    for dtype in (np.float16, np.float32, np.float64):
        for _ in range(300):
            with np.errstate(over="ignore"):  # 1e200 and 3e38 are inf in float16 (meant)
                x = rng.choice(specials, size=int(rng.integers(1, 9))).astype(dtype) if rng.random() < 0.7 else \
                    rng.standard_normal(int(rng.integers(1, 9))).astype(dtype)
            with np.errstate(over="ignore"):  # squares of 1e200 overflow; the check then asks isfinite
                expect = bool(np.isfinite(x).all())
                try:
                    checks.observation("obs", x, len(x))
                    got = True
                except ValueError:
                    got = False
            assert got == expect, x
