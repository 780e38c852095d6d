"""MLPQ: the TD target by hand, double DQN, learning a contextual bandit, schedules, saving."""
import numpy as np
import pytest

from qavoid.mlpq import MLPQ, MLPQConfig


def tiny_agent(**fields):
    """A 2-input, 2-action linear Q-network (no hidden layer) whose weights we set by hand."""
    agent = MLPQ(2, 2, hidden=(), batch_size=3, buffer_size=10, reward_scale=1.0, learning_starts=1,
                 seed=0, dtype="float64", **fields)
    # online: Q(s) = s @ [[1, 0], [0, 2]] ; target: Q(s) = s @ [[0, 3], [1, 0]]
    agent.online.params[0][...] = [[1.0, 0.0], [0.0, 2.0]]
    agent.target.params[0][...] = [[0.0, 3.0], [1.0, 0.0]]
    return agent


NEXT_OBS = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
REWARD = np.array([1.0, -2.0, 0.5])
TERMINATED = np.array([0.0, 0.0, 1.0])


def test_td_target_matches_a_hand_computed_batch():
    agent = tiny_agent(gamma=0.5, double_dqn=False)
    # target Q(s'): [0, 3], [1, 0], [1, 3]  -> max 3, 1, 3
    # td_target = r + 0.5 * (1 - done) * max = 1 + 1.5, -2 + 0.5, 0.5 + 0 (terminated)
    np.testing.assert_allclose(agent.td_target(REWARD, NEXT_OBS, TERMINATED), [2.5, -1.5, 0.5])


def test_double_dqn_target_takes_the_online_argmax_and_the_target_value():
    agent = tiny_agent(gamma=0.5, double_dqn=True)
    # online Q(s'): [1, 0], [0, 2], [1, 2] -> argmax 0, 1, 1
    # target values at those actions: 0, 0, 3 -> td = 1 + 0, -2 + 0, 0.5 (terminated)
    np.testing.assert_allclose(agent.td_target(REWARD, NEXT_OBS, TERMINATED), [1.0, -2.0, 0.5])


def test_reward_scale_scales_rewards_and_q_values_report_reward_units():
    agent = tiny_agent(gamma=0.5, double_dqn=False)
    agent.config.reward_scale = 0.1
    np.testing.assert_allclose(agent.td_target(REWARD, NEXT_OBS, TERMINATED), [1.6, 0.3, 0.05])
    np.testing.assert_allclose(agent.q_values(np.array([1.0, 1.0])), [10.0, 20.0])


def test_learning_step_moves_only_the_taken_actions_q_by_the_loss_gradient():
    agent = tiny_agent(gamma=0.0, loss="mse", optimiser="sgd", lr=0.1, grad_clip=0, double_dqn=False)
    obs = np.array([1.0, 0.0])
    agent.replay.add(obs, 1, 5.0, obs, True)
    # batch = 3 copies of the one transition; Q(s, 1) = 0, td_target = 5;
    # loss = mean (0 - 5)^2 = 25; dL/dq = 2 (q - 5) / 3 per row; dW[0, 1] = 3 * (-10 / 3) = -10
    loss = agent.learn()
    assert loss == pytest.approx(25.0)
    np.testing.assert_allclose(agent.online.params[0], [[1.0, 1.0], [0.0, 2.0]])
    np.testing.assert_allclose(agent.online.params[1], [0.0, 1.0])  # bias: same gradient


def test_hard_target_update_copies_every_n_learning_steps_and_polyak_blends():
    agent = MLPQ(3, 2, hidden=(8,), batch_size=4, learning_starts=1, target_update_every=3, seed=1)
    for _ in range(4):
        agent.observe(np.ones(3, np.float32), 0, 1.0, np.ones(3, np.float32), False)
    # 4 learning steps: copied after the 3rd, the 4th moved online away again
    assert agent.updates == 4
    assert not np.allclose(agent.target.params[0], agent.online.params[0])
    polyak = MLPQ(3, 2, hidden=(8,), target_update="polyak", tau=0.25, seed=2)
    before = [p.copy() for p in polyak.target.params]
    polyak.online.params[0][...] += 1.0
    polyak._update_target()
    np.testing.assert_allclose(polyak.target.params[0], before[0] + 0.25, rtol=1e-5)
    assert MLPQ(3, 2, target_update="none").target is not None


def test_observe_learns_only_after_learning_starts_and_every_train_every():
    agent = MLPQ(3, 2, hidden=(8,), batch_size=4, learning_starts=5, train_every=2, seed=0)
    results = [agent.observe(np.zeros(3), 1, 0.0, np.zeros(3), False) for _ in range(10)]
    assert [r is not None for r in results] == [False] * 5 + [True, False, True, False, True]
    batch = MLPQ(3, 2, hidden=(8,), batch_size=4, learning_starts=5, train_every=2, seed=0)
    losses = batch.observe_batch(np.zeros((10, 3)), np.ones(10, int), np.zeros(10), np.zeros((10, 3)),
                                 np.zeros(10, bool))
    assert (~np.isnan(losses)).tolist() == [r is not None for r in results]
    assert batch.steps == 10 and len(batch.replay) == 10


def test_epsilon_schedule_is_linear_then_constant():
    agent = MLPQ(3, 2, epsilon_start=1.0, epsilon_end=0.1, epsilon_decay_steps=10, learning_starts=10**9)
    values = []
    for _ in range(12):
        values.append(agent.epsilon)
        agent.observe(np.zeros(3), 0, 0.0, np.zeros(3), False)
    np.testing.assert_allclose(values, [1.0 - 0.09 * k for k in range(10)] + [0.1, 0.1])


def test_q_values_and_actions_for_one_observation_and_a_batch():
    agent = MLPQ(5, 3, hidden=(16,), seed=0)
    obs = np.random.default_rng(0).random((6, 5)).astype(np.float32)
    q = agent.q_values(obs)
    assert q.shape == (6, 3)
    np.testing.assert_allclose(agent.q_values(obs[2]), q[2], rtol=1e-6)
    assert agent.act_batch(obs, explore=False).tolist() == np.argmax(q, axis=1).tolist()
    assert agent.act(obs[4], explore=False) == int(np.argmax(q[4]))
    assert agent.act_batch(obs).dtype == np.int64


def test_mlpq_learns_a_contextual_bandit():
    # context: 4 numbers in [0, 1]; the best of 3 actions is the index of the largest of
    # the first three; reward 1 for it, 0 otherwise; every step ends the episode.
    rng = np.random.default_rng(0)
    agent = MLPQ(4, 3, hidden=(32,), batch_size=32, buffer_size=5000, learning_starts=200, lr=3e-3,
                 gamma=0.0, reward_scale=1.0, epsilon_decay_steps=2000, seed=0)
    for _ in range(4000):
        obs = rng.random(4).astype(np.float32)
        action = agent.act(obs)
        reward = float(action == np.argmax(obs[:3]))
        agent.observe(obs, action, reward, obs, True)
    test = rng.random((2000, 4)).astype(np.float32)
    accuracy = np.mean(agent.act_batch(test, explore=False) == np.argmax(test[:, :3], axis=1))
    assert accuracy > 0.9, accuracy


def test_config_rejects_unknown_choices_and_bad_values():
    with pytest.raises(ValueError, match="loss must be one of"):
        MLPQConfig(loss="hinge")
    with pytest.raises(ValueError, match="optimiser"):
        MLPQ(3, 2, optimiser="lbfgs")
    with pytest.raises(ValueError, match="gamma"):
        MLPQConfig(gamma=1.5)
    with pytest.raises(TypeError):
        MLPQ(3, 2, hiden=(3,))  # a misspelt field is an error, not ignored
    agent = MLPQ(3, 2, config=MLPQConfig(hidden=(4,)), lr=0.5)
    assert agent.config.hidden == (4,) and agent.config.lr == 0.5
    positional = MLPQ(3, 2, (8, 8), 40, 10_000)
    assert (positional.config.hidden, positional.config.batch_size, positional.config.buffer_size) == \
        ((8, 8), 40, 10_000)
    assert positional.online.sizes == (3, 8, 8, 2) and positional.replay.capacity == 10_000


def trained_agent():
    agent = MLPQ(3, 2, hidden=(8,), batch_size=4, buffer_size=32, learning_starts=2, seed=5)
    rng = np.random.default_rng(1)
    for _ in range(40):
        agent.observe(rng.random(3), int(rng.integers(2)), 1.0, rng.random(3), bool(rng.random() < 0.2))
    return agent


def test_save_load_round_trip_gives_the_same_values_actions_and_training(tmp_path):
    agent = trained_agent()
    path = tmp_path / "m.npz"
    agent.save(path, include_replay=True)
    loaded = MLPQ.load(path)
    obs = np.random.default_rng(2).random((10, 3)).astype(np.float32)
    np.testing.assert_array_equal(loaded.q_values(obs), agent.q_values(obs))
    assert loaded.config == agent.config and loaded.steps == agent.steps and loaded.updates == agent.updates
    assert loaded.act_batch(obs).tolist() == agent.act_batch(obs).tolist()
    # training continues identically: same replay contents, optimiser moments, RNG streams
    for a in (agent, loaded):
        a.observe(obs[0], 1, 0.0, obs[1], False)
        a.observe(obs[2], 0, 1.0, obs[3], True)
    for p, q in zip(agent.online.params + agent.target.params, loaded.online.params + loaded.target.params):
        np.testing.assert_array_equal(p, q)


def test_save_without_replay_is_a_small_model_file(tmp_path):
    agent = trained_agent()
    agent.save(tmp_path / "m.npz")
    loaded = MLPQ.load(tmp_path / "m.npz")
    assert len(loaded.replay) == 0
    np.testing.assert_array_equal(loaded.online.params[0], agent.online.params[0])


def test_load_rejects_wrong_shaped_weights_and_other_kinds(tmp_path):
    from qavoid.io import load_npz, save_npz
    agent = trained_agent()
    path = tmp_path / "m.npz"
    agent.save(path)
    arrays, meta = load_npz(path, "mlpq")
    arrays["online.0"] = np.zeros((3, 9), np.float32)
    save_npz(path, "mlpq", MLPQ.format_version, arrays, meta)
    with pytest.raises(ValueError, match=r"weights 'online.0' must be numbers of shape \(3, 8\), got dtype float32 with shape \(3, 9\)"):
        MLPQ.load(path)
    del arrays["online.0"]
    save_npz(path, "mlpq", MLPQ.format_version, arrays, meta)
    with pytest.raises(ValueError, match=r"MLPQ state is missing \['online.0'\]"):
        MLPQ.load(path)
    save_npz(path, "qtable", 1, {"q": np.zeros((2, 2))}, {})
    with pytest.raises(ValueError, match="holds a 'qtable', expected 'mlpq'"):
        MLPQ.load(path)
    path.write_bytes(b"\x00" * 100)
    with pytest.raises(ValueError, match="not an .npz"):
        MLPQ.load(path)


def test_train_mlpq_example_runs_fast_and_writes_its_files(tmp_path):
    import pathlib
    import runpy
    import sys
    pytest.importorskip("qavoid.world")
    script = pathlib.Path(__file__).resolve().parent.parent / "examples" / "train_mlpq.py"
    argv, sys.argv = sys.argv, [str(script), "--fast", "--out", str(tmp_path)]
    try:
        runpy.run_path(str(script), run_name="__main__")
    finally:
        sys.argv = argv
    agent = MLPQ.load(tmp_path / "mlpq.npz")
    assert agent.online.sizes == (7, 256, 4)
    assert (tmp_path / "loss.png").stat().st_size > 1000 and (tmp_path / "history.npz").exists()


def test_every_config_field_has_a_one_line_description():
    import dataclasses
    help_texts = MLPQConfig.help()
    assert list(help_texts) == [f.name for f in dataclasses.fields(MLPQConfig)]
    assert all(text and "\n" not in text and len(text) < 100 for text in help_texts.values())


def test_defaults_learn_a_unit_reward_bandit_and_for_world_sets_the_paper_scale():
    # a 4-armed contextual bandit, rewards 0 / 1: the best arm is the largest of 4 readings
    rng = np.random.default_rng(0)
    bandit = MLPQ(4, 4, hidden=(32,), batch_size=32, seed=0)
    for _ in range(4_000):
        obs = rng.random(4).astype(np.float32)
        action = bandit.act(obs)
        bandit.observe(obs, action, float(action == np.argmax(obs)), obs, True)
    test = rng.random((2_000, 4)).astype(np.float32)
    assert np.mean(bandit.act_batch(test, explore=False) == np.argmax(test, axis=1)) >= 0.90
    from qavoid.mlpq import WORLD_REWARD_SCALE
    from qavoid.world import World
    paired = MLPQ.for_world(World(sensors=5), hidden=(8,))
    assert WORLD_REWARD_SCALE == 0.01
    assert (paired.obs_dim, paired.n_actions, paired.config.reward_scale) == (5, 4, 0.01)
    assert MLPQ.for_world(World(sensors=3), reward_scale=0.5).config.reward_scale == 0.5


@pytest.mark.parametrize("n_cars", [64, 1])          # a BatchWorld's cars, a World's one car
@pytest.mark.parametrize("steps", [0, 600, 2000])   # epsilon 1 (every car explores), 0.7, the floor
def test_act_batch_draws_as_written_out_epsilon_greedy_draws(steps, n_cars):
    agent = MLPQ(5, 4, hidden=(8,), epsilon_decay_steps=2000, seed=3)
    agent.steps = steps
    obs = np.random.default_rng(0).random((n_cars, 5)).astype(np.float32)
    rng = np.random.default_rng()
    rng.bit_generator.state = agent.rng.bit_generator.state   # the same stream, drawn by hand
    explore = rng.random(n_cars) < agent.epsilon
    expected = np.argmax(agent.online(obs), axis=1)
    expected[explore] = rng.integers(4, size=int(explore.sum()))
    for check in (True, False):
        saved = agent.rng.bit_generator.state
        actions = agent.act_batch(obs, explore=True, check=check)
        assert actions.dtype == np.int64
        np.testing.assert_array_equal(actions, expected)
        assert agent.rng.bit_generator.state == rng.bit_generator.state
        agent.rng.bit_generator.state = saved
