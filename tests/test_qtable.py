"""QTable and Discretiser: the update rule, convergence to value iteration, tie-breaking, errors, saving."""
import itertools
import types

import numpy as np
import pytest

from qavoid import generator_state
from qavoid.qtable import Discretiser, QTable

# ---- a 5-state deterministic chain, solved independently by value iteration ------------
# states 0..4, actions 0 = left, 1 = right; every step costs -1; stepping right from
# state 3 into state 4 ends the episode with +10. Walls: left from 0 stays at 0.
N_CHAIN = 5


def chain_step(s, a):
    s_next = max(s - 1, 0) if a == 0 else min(s + 1, N_CHAIN - 1)
    terminated = s_next == N_CHAIN - 1
    return s_next, (10.0 if terminated else -1.0), terminated


def value_iteration_q(gamma, sweeps=1000):
    q = np.zeros((N_CHAIN, 2))
    for _ in range(sweeps):
        new = np.zeros_like(q)
        for s in range(N_CHAIN - 1):  # state 4 is terminal: its values stay 0
            for a in range(2):
                s_next, r, done = chain_step(s, a)
                new[s, a] = r + (0.0 if done else gamma * q[s_next].max())
        q = new
    return q


def test_update_matches_a_hand_computed_case():
    agent = QTable(3, 2, alpha=0.5, gamma=0.9)
    agent.q[1] = [2.0, 4.0]
    agent.q[0, 1] = 1.0
    # td_target = 3 + 0.9 * max(2, 4) = 6.6; td_error = 6.6 - 1 = 5.6; q = 1 + 0.5 * 5.6 = 3.8
    td_error = agent.update(0, 1, 3.0, 1, False)
    assert td_error == pytest.approx(5.6)
    assert agent.q[0, 1] == pytest.approx(3.8)
    # terminated: no bootstrap. td_target = -500; td_error = -500 - 3.8; q = 3.8 + 0.5 * (-503.8)
    td_error = agent.update(0, 1, -500.0, 1, True)
    assert td_error == pytest.approx(-503.8)
    assert agent.q[0, 1] == pytest.approx(-248.1)
    assert agent.q[1].tolist() == [2.0, 4.0]  # only the updated entry changes


def test_sweeping_updates_converge_to_value_iteration():
    gamma = 0.9
    agent = QTable(N_CHAIN, 2, alpha=0.5, gamma=gamma)
    for _ in range(300):
        for s in range(N_CHAIN - 1):
            for a in range(2):
                s_next, r, done = chain_step(s, a)
                agent.update(s, a, r, s_next, done)
    np.testing.assert_allclose(agent.q, value_iteration_q(gamma), atol=1e-6)


def test_epsilon_greedy_episodes_converge_to_value_iteration():
    gamma = 0.8
    agent = QTable(N_CHAIN, 2, alpha=0.2, gamma=gamma, epsilon=1.0, epsilon_end=0.3,
                   epsilon_decay_steps=2000, seed=3)
    for _ in range(1500):
        s = 0
        for _ in range(50):
            a = agent.act(s)
            s_next, r, done = chain_step(s, a)
            agent.observe(s, a, r, s_next, done)
            if done:
                break
            s = s_next
    np.testing.assert_allclose(agent.q, value_iteration_q(gamma), atol=1e-2)
    assert [agent.greedy(s) for s in range(N_CHAIN - 1)] == [1, 1, 1, 1]


def test_ties_are_broken_uniformly_at_random():
    agent = QTable(2, 4, seed=0)
    counts = np.bincount([agent.greedy(0) for _ in range(4000)], minlength=4)
    assert np.all(np.abs(counts - 1000) < 150), counts  # ~5 standard deviations
    agent.q[1] = [1.0, 0.0, 1.0, 1.0]
    counts = np.bincount([agent.greedy(1) for _ in range(3000)], minlength=4)
    assert counts[1] == 0 and np.all(np.abs(counts[[0, 2, 3]] - 1000) < 150), counts


def test_act_batch_breaks_ties_uniformly_and_respects_a_unique_maximum():
    agent = QTable(2, 4, seed=1)
    agent.q[1] = [0.0, 0.0, 5.0, 0.0]
    actions = agent.act_batch(np.zeros(4000, dtype=int), explore=False)
    assert actions.dtype == np.int64 and actions.shape == (4000,)
    assert np.all(np.abs(np.bincount(actions, minlength=4) - 1000) < 150)
    assert np.all(agent.act_batch(np.ones(50, dtype=int), explore=False) == 2)


@pytest.mark.parametrize("n_cars", [64, 1])          # a BatchWorld's cars, a World's one car
@pytest.mark.parametrize("epsilon", [1.0, 0.3, 0.0])
def test_act_batch_draws_as_written_out_tie_breaking_and_epsilon_greedy_draws(epsilon, n_cars):
    agent = QTable(3, 4, epsilon=epsilon, epsilon_end=None, seed=5)   # a constant epsilon
    agent.q[:] = [[0.0, 0.0, 0.0, 0.0], [1.0, 3.0, 3.0, -1.0], [0.0, 0.0, 2.0, 0.0]]  # ties, two, none
    states = np.random.default_rng(1).integers(3, size=n_cars)
    rng = np.random.default_rng()
    for _ in range(20):
        rng.bit_generator.state = agent.rng.bit_generator.state   # the same stream, drawn by hand
        keys = rng.random((n_cars, 4))     # a random key per action; the largest best action wins
        expected = np.array([max(np.flatnonzero(agent.q[s] == agent.q[s].max()), key=lambda a: keys[i, a])
                             for i, s in enumerate(states)])
        explore = rng.random(n_cars) < epsilon
        expected[explore] = rng.integers(4, size=int(explore.sum()))
        actions = agent.act_batch(states)
        assert actions.dtype == np.int64 and actions.shape == (n_cars,)
        np.testing.assert_array_equal(actions, expected)
        assert agent.rng.bit_generator.state == rng.bit_generator.state


def test_discretiser_gives_repeated_and_changed_single_observations_the_brute_force_state():
    edges = [(2.0, 5.0, 10.0), (3.0,), (1.0, 4.0)]
    disc = Discretiser(3, edges, max_range=30.0)
    rng = np.random.default_rng(2)
    # readings from a few values per sensor, either side of its edges: many rows share all but one
    values = np.array([0.5, 1.5, 2.5, 3.5, 6.0, 12.0]) / 30
    obs = values[rng.integers(len(values), size=(200, 3))].astype(np.float32)
    row = obs[0].copy()
    for o in obs[rng.integers(200, size=600)]:         # repeats, as one car's training asks
        expected = brute_force_state(o, edges, 30.0)
        assert disc(o) == expected and disc(o[None]).tolist() == [expected]
        assert disc(o.astype(np.float64)) == expected
        row[:] = o                                       # the same array, changed in place
        assert disc(row) == expected
    with pytest.raises(ValueError, match="finite"):
        disc(np.array([0.1, np.nan, 0.2]))
    with pytest.raises(ValueError, match="finite"):      # asked again: still refused, never kept
        disc(np.array([0.1, np.nan, 0.2]))


def test_epsilon_decays_linearly_and_explores_at_that_rate():
    agent = QTable(1, 4, epsilon=1.0, epsilon_end=0.1, epsilon_decay_steps=10, seed=0)
    values = []
    for _ in range(12):
        values.append(agent.epsilon)
        agent.update(0, 0, 0.0, 0, False)
    np.testing.assert_allclose(values, [1.0 - 0.09 * k for k in range(10)] + [0.1, 0.1])
    agent.q[0] = [1.0, 0.0, 0.0, 0.0]
    non_greedy = np.mean([agent.act(0) != 0 for _ in range(6000)])
    assert non_greedy == pytest.approx(0.1 * 3 / 4, abs=0.015)
    assert QTable(1, 4, epsilon=0.2, epsilon_end=None).epsilon == 0.2


@pytest.mark.parametrize("args", [(5, 0, 0.0, 0, False), (-1, 0, 0.0, 0, False), (0, 0, 0.0, 5, False),
                                  (0, 2, 0.0, 0, False), (0, -1, 0.0, 0, False)])
def test_out_of_range_states_and_actions_raise_naming_the_accepted_range(args):
    agent = QTable(5, 2)
    with pytest.raises(ValueError, match=r"(state|action) must be (an integer )?in 0\.\.[14], got -?\d"):
        agent.update(*args)


def test_non_integer_states_raise_a_helpful_type_error():
    agent = QTable(5, 2)
    with pytest.raises(TypeError, match="for_world"):
        agent.act(np.zeros(7, dtype=np.float32))
    with pytest.raises(ValueError, match="state must be in 0..4, got 99"):
        agent.greedy(99)
    with pytest.raises(ValueError, match="alpha"):
        QTable(5, 2, alpha=1.5)


# ---- discretiser -------------------------------------------------------------------------
def brute_force_state(obs, edges_m, max_range):
    bins = []
    for i, edges in enumerate(edges_m):
        d = obs[i] * max_range
        b = 0
        for e in edges:
            if d >= e - 1e-9:  # d at an edge belongs to the bin above it
                b += 1
        bins.append(b)
    combos = list(itertools.product(*[range(len(e) + 1) for e in edges_m]))
    return combos.index(tuple(bins))


def test_discretiser_matches_a_brute_force_loop_on_a_batch():
    edges = [(2.0, 5.0, 10.0), (3.0,), (1.0, 4.0), (2.0, 5.0, 10.0)]
    disc = Discretiser(4, edges, max_range=30.0)
    assert disc.n_states == 4 * 2 * 3 * 4
    rng = np.random.default_rng(0)
    obs = rng.random((300, 6))
    obs[:10, :4] = np.array([0.0, 1.0, 2 / 30, 10 / 30])  # the range ends and exact edges
    states = disc(obs)
    assert states.shape == (300,) and states.dtype == np.int64
    expected = [brute_force_state(o, edges, 30.0) for o in obs]
    assert states.tolist() == expected
    assert disc(obs[17]) == expected[17] and isinstance(disc(obs[17]), int)
    assert len(set(expected)) > 40  # the batch covers many states, not a lucky few


def test_discretiser_describes_bins_in_metres_and_rejects_bad_edges():
    disc = Discretiser(3, (2.0, 5.0, 10.0))
    obs = np.array([1.0 / 30, 6.0 / 30, 29.0 / 30], dtype=np.float32)
    assert disc.describe(disc(obs)) == "<2 | 5-10 | >=10"
    with pytest.raises(ValueError, match="increasing"):
        Discretiser(3, (5.0, 2.0))
    with pytest.raises(ValueError, match="one per sensor"):
        Discretiser(3, [(1.0,), (2.0,)])
    with pytest.raises(ValueError, match=r"obs must be a number array of shape \(obs_dim,\)"):
        disc(np.zeros(2))


def fake_world(n_sensors=3):
    return types.SimpleNamespace(sensor_angles=np.zeros(n_sensors), max_range=30.0, n_actions=4,
                                 obs_dim=n_sensors)


def test_for_world_takes_observations_and_learns_through_them():
    agent = QTable.for_world(fake_world(), bins=(2.0, 5.0), alpha=1.0, gamma=0.5, seed=0)
    assert agent.q.shape == (27, 4)
    near = np.array([1 / 30, 1.0, 1.0], dtype=np.float32)
    clear = np.ones(3, dtype=np.float32)
    agent.observe(near, 0, -500.0, near, True)
    agent.observe(near, 2, 5.0, clear, False)
    s = agent.discretiser(near)
    assert agent.q[s, 0] == -500.0 and agent.q[s, 2] == 5.0
    assert agent.act(near, explore=False) == 2
    assert agent.act_batch(np.stack([near, near]), explore=False).tolist() == [2, 2]
    text = agent.policy_text()
    assert text.splitlines()[0].startswith("<2 | >=5 | >=5 -> LEFT") and "2 visits" in text
    assert len(text.splitlines()) == 1  # only the one visited state


def test_save_load_round_trip_keeps_table_discretiser_and_rng(tmp_path):
    agent = QTable.for_world(fake_world(), bins=[(2.0, 5.0), (3.0,), (1.0, 4.0, 8.0)], seed=4)
    agent.q[...] = np.random.default_rng(0).normal(size=agent.q.shape)
    agent.update(3, 1, 1.0, 5, False)
    path = tmp_path / "q.npz"
    agent.save(path)
    loaded = QTable.load(path)
    np.testing.assert_array_equal(loaded.q, agent.q)
    np.testing.assert_array_equal(loaded.visits, agent.visits)
    assert loaded.discretiser.edges_m == agent.discretiser.edges_m
    assert loaded.steps == agent.steps and loaded.epsilon == agent.epsilon
    obs = np.random.default_rng(1).random((64, 3)).astype(np.float32)
    assert loaded.act_batch(obs).tolist() == agent.act_batch(obs).tolist()  # same RNG stream too


def test_load_rejects_a_table_of_the_wrong_shape(tmp_path):
    from qavoid.io import save_npz
    agent = QTable(6, 4)
    config = {"agent": agent.config_dict(), "state": {"steps": 0, **generator_state.flatten(agent.rng)}}
    path = tmp_path / "bad.npz"
    save_npz(path, "qtable", QTable.format_version, {"q": np.zeros((5, 4)), "visits": np.zeros(6, int)}, config)
    with pytest.raises(ValueError, match=r"state\['q'\] must be numbers of shape \(6, 4\), got dtype float64 "
                                         r"with shape \(5, 4\)"):
        QTable.load(path)
    save_npz(path, "mlpq", 1, {"q": np.zeros((6, 4))}, config)
    with pytest.raises(ValueError, match="holds a 'mlpq', expected 'qtable'"):
        QTable.load(path)


def test_train_qtable_example_runs_fast_and_writes_its_files(tmp_path):
    import pathlib
    import runpy
    import sys
    pytest.importorskip("qavoid.world")
    script = pathlib.Path(__file__).resolve().parent.parent / "examples" / "train_qtable.py"
    argv, sys.argv = sys.argv, [str(script), "--fast", "--out", str(tmp_path)]
    try:
        runpy.run_path(str(script), run_name="__main__")
    finally:
        sys.argv = argv
    assert QTable.load(tmp_path / "qtable.npz").q.shape == (3 ** 7, 4)  # default edges (3, 8): 3 bins per sensor
    assert (tmp_path / "loss.png").stat().st_size > 1000 and (tmp_path / "history.npz").exists()
