"""train(): one loop for World and BatchWorld, correct transitions across resets, determinism, resume."""
import numpy as np
import pytest

from qavoid import generator_state
from qavoid.mlpq import MLPQ
from qavoid.qtable import QTable
from qavoid.training import History, train


class BatchCorridor:
    """A toy BatchWorld: n_cars cars on a 1-D road of 10 m, sensors looking back and ahead.

    FORWARD +1 m, REVERSE -1 m, LEFT/RIGHT stay put; leaving the road (x < 0 or x > 10) is
    a crash (-500, terminated, code 2 "border" behind or 1 "obstacle" ahead); otherwise +5.
    Truncated after max_steps; BatchWorld's same-step autoreset and info.
    """

    max_range, n_actions, obs_dim = 10.0, 4, 2
    sensor_angles = np.array([np.pi, 0.0])

    def __init__(self, n_cars, seed=None, max_steps=12):
        self.n_cars, self.max_steps = n_cars, max_steps
        self.rng = np.random.default_rng(seed)
        self.x = np.zeros(n_cars)
        self.steps = np.zeros(n_cars, dtype=np.int64)
        self.layout_name, self.options = "corridor", {"max_steps": max_steps}

    def state_dict(self):  # the generator as flat rng.* entries, as every state_dict of the library
        return {"x": self.x.copy(), "steps": self.steps.copy(), **generator_state.flatten(self.rng)}

    def load_state_dict(self, state):
        self.x, self.steps = state["x"].copy(), state["steps"].copy()
        self.rng = generator_state.restore(state)

    def _obs(self, x):
        return (np.stack([x, 10.0 - x], axis=1) / 10.0).astype(np.float32)

    def reset(self, seed=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.x = self.rng.integers(2, 9, size=self.n_cars).astype(float)
        self.steps[:] = 0
        return self._obs(self.x), {}

    def step(self, actions):
        self.x += np.array([1.0, -1.0, 0.0, 0.0])[actions]
        self.steps += 1
        collision = np.where(self.x < 0, 2, np.where(self.x > 10, 1, 0)).astype(np.int8)
        self.x = np.clip(self.x, 0.0, 10.0)
        terminated = collision != 0
        truncated = ~terminated & (self.steps >= self.max_steps)
        final_obs = self._obs(self.x)
        done = terminated | truncated
        self.x[done] = self.rng.integers(2, 9, size=int(done.sum()))
        self.steps[done] = 0
        rewards = np.where(terminated, -500.0, 5.0)
        return self._obs(self.x), rewards, terminated, truncated, {"final_obs": final_obs, "collision": collision}


class Spy:
    """An agent that acts from a fixed script and records what train() lets it observe."""

    kind, epsilon = "spy", 0.0

    def __init__(self, actions):
        self.actions, self.seen = list(actions), []

    def act_batch(self, obs, explore=True):
        return np.array([self.actions.pop(0) for _ in range(len(obs))], dtype=np.int64)

    def observe(self, obs, action, reward, next_obs, terminated):
        self.seen.append((obs.copy(), action, reward, next_obs.copy(), terminated))
        return None


def test_transitions_across_a_crash_and_a_truncation_are_learned_correctly():
    world = BatchCorridor(1, seed=0, max_steps=3)      # one car, as train() steps a World
    start, _ = world.reset(seed=5)
    x0 = start[0, 0] * 10
    # walk forward 3 times: a truncation after 3 steps (no crash if x0 <= 7), then a new episode
    spy = Spy([0, 0, 0, 2])
    train(spy, world, 4, seed=5, progress=False)
    obs, _, _, next_obs, terminated = spy.seen[2]
    assert terminated is False  # truncated: still bootstraps
    np.testing.assert_allclose(next_obs * 10, [x0 + 3, 7 - x0], atol=1e-5)  # the real last obs...
    assert not np.allclose(spy.seen[3][0], next_obs)  # ...while the next transition starts anew
    for (_, _, _, n, _), (o, _, _, _, _) in zip(spy.seen[:2], spy.seen[1:3]):
        np.testing.assert_array_equal(n, o)  # within an episode obs = next_obs


def test_batch_world_crash_passes_final_obs_and_terminated():
    world = BatchCorridor(2, max_steps=100)
    obs, _ = world.reset(seed=1)
    steps_to_wall = int(round(10 - obs[0, 0] * 10)) + 1
    spy = Spy([0, 2] * (steps_to_wall + 1))
    history = train(spy, world, 2 * (steps_to_wall + 1), seed=1, progress=False, log_every=4)
    crash = spy.seen[2 * (steps_to_wall - 1)]
    assert crash[4] is True and crash[2] == -500.0
    np.testing.assert_allclose(crash[3], [1.0, 0.0])  # the final obs, at the wall
    after = spy.seen[2 * steps_to_wall]
    assert not np.allclose(after[0], [1.0, 0.0])  # the next transition starts from the reset
    assert history.crashes_obstacle.sum() == 1 and history.episode_crashed.tolist() == [True]
    assert history.episode_return.tolist() == [5.0 * (steps_to_wall - 1) - 500.0]


def make_mlpq(seed=0):
    return MLPQ(2, 4, hidden=(16,), batch_size=8, buffer_size=500, learning_starts=20, epsilon_decay_steps=300,
                target_update_every=50, seed=seed)


@pytest.mark.parametrize("batched", [False, True])
@pytest.mark.parametrize("kind", ["qtable", "mlpq"])
def test_same_seed_gives_the_same_history_bit_for_bit(kind, batched):
    def run():
        world = BatchCorridor(4 if batched else 1)
        agent = make_mlpq() if kind == "mlpq" else QTable.for_world(world, bins=(2.0, 5.0), seed=0)
        return train(agent, world, 600, seed=3, log_every=100, progress=False).to_dict()
    first, second = run(), run()
    for name in first:
        np.testing.assert_array_equal(first[name], second[name], err_msg=name)
    assert np.isfinite(first["loss"]).sum() > 100


def interrupt_after(world, n_calls):
    """Make the world's step raise KeyboardInterrupt on call ``n_calls + 1``: a run killed part-way.

    The step train() calls: ``step`` of a batch, ``step_batch`` of a one-car World.
    """
    name = "step" if hasattr(world, "n_cars") else "step_batch"
    step, calls = getattr(world, name), [0]

    def interrupted(action):
        calls[0] += 1
        if calls[0] > n_calls:
            raise KeyboardInterrupt
        return step(action)
    setattr(world, name, interrupted)
    return world


@pytest.mark.parametrize("batched", [False, True])
@pytest.mark.parametrize("kind", ["qtable", "mlpq"])
def test_resume_after_an_interrupted_run_equals_the_uninterrupted_run(kind, batched, tmp_path):
    def fresh():
        world = BatchCorridor(4 if batched else 1)
        agent = make_mlpq() if kind == "mlpq" else QTable.for_world(world, bins=(2.0, 5.0), seed=0)
        return agent, world
    ckpt = tmp_path / "ckpt.npz"
    agent, world = fresh()
    full = train(agent, world, 800, seed=3, log_every=100, progress=False)
    doomed, world1 = fresh()
    with pytest.raises(KeyboardInterrupt):  # killed after the checkpoint at 520, before the end
        train(doomed, interrupt_after(world1, 640 // (4 if batched else 1)), 800, seed=3,
              log_every=100, progress=False, checkpoint_every=520, checkpoint_path=ckpt)
    agent2, world2 = fresh()
    resumed = train(agent2, world2, 800, seed=3, log_every=100, progress=False, resume=ckpt)
    for name, value in full.to_dict().items():
        np.testing.assert_array_equal(value, resumed.to_dict()[name], err_msg=name)
    obs = np.random.default_rng(0).random((20, 2)).astype(np.float32)
    assert agent.act_batch(obs, explore=False).tolist() == agent2.act_batch(obs, explore=False).tolist()
    if kind == "mlpq":
        np.testing.assert_array_equal(agent.online.params[0], agent2.online.params[0])
    else:
        np.testing.assert_array_equal(agent.q, agent2.q)


@pytest.mark.parametrize("batched", [False, True])
@pytest.mark.parametrize("kind", ["qtable", "mlpq"])
def test_a_finished_run_extended_to_twice_the_iterations_equals_the_longer_run(kind, batched, tmp_path):
    def fresh():
        world = BatchCorridor(4 if batched else 1)
        agent = make_mlpq() if kind == "mlpq" else QTable.for_world(world, bins=(2.0, 5.0), seed=0)
        return agent, world
    ckpt = tmp_path / "ckpt.npz"
    straight = train(*fresh(), 800, seed=3, log_every=100, progress=False)
    agent, world = fresh()
    train(agent, world, 400, seed=3, log_every=100, progress=False, checkpoint_path=ckpt)
    extended = train(agent, world, 800, log_every=100, progress=False, resume=ckpt)
    for name, value in straight.to_dict().items():
        np.testing.assert_array_equal(value, extended.to_dict()[name], err_msg=name)


def test_resume_refuses_a_world_with_other_options_or_an_agent_with_other_settings(tmp_path):
    ckpt = tmp_path / "ckpt.npz"
    train(make_mlpq(), BatchCorridor(1, max_steps=12), 100, seed=3, progress=False, checkpoint_path=ckpt)
    with pytest.raises(ValueError, match=r"another World: options: saved \{'max_steps': 12\}, given \{'max_steps': 9\}"):
        train(make_mlpq(), BatchCorridor(1, max_steps=9), 200, progress=False, resume=ckpt)
    with pytest.raises(ValueError, match="another agent: config: .*'batch_size': 8.*'batch_size': 9"):
        train(MLPQ(2, 4, hidden=(16,), batch_size=9, buffer_size=500, learning_starts=20, epsilon_decay_steps=300,
                   target_update_every=50, seed=0), BatchCorridor(1), 200, progress=False, resume=ckpt)
    with pytest.raises(ValueError, match="another agent: .*kind: saved 'mlpq', given 'qtable'"):
        train(QTable.for_world(BatchCorridor(1), bins=(2.0, 5.0)), BatchCorridor(1), 200, progress=False, resume=ckpt)
    with pytest.raises(ValueError, match="another World: n_cars: saved 1, given 4"):
        train(make_mlpq(), BatchCorridor(4), 200, progress=False, resume=ckpt)


def test_history_records_windows_and_round_trips_through_a_file(tmp_path):
    world = BatchCorridor(1)
    agent = QTable.for_world(world, bins=(2.0, 5.0), seed=0)
    history = train(agent, world, 1000, seed=0, log_every=300, progress=False)
    assert history.loss.shape == (1000,) and history.crashes.shape == (4,) and history.epsilon.shape == (4,)
    assert history.episode_length.sum() <= 1000 and history.episode_end.max() < 1000
    assert np.all(np.diff(history.epsilon) <= 0)  # the exploration rate decays
    history.save(tmp_path / "h.npz")
    loaded = History.load(tmp_path / "h.npz")
    for name, value in history.to_dict().items():
        np.testing.assert_array_equal(value, loaded.to_dict()[name])


def test_progress_line_goes_to_stderr(capsys):
    train(QTable.for_world(BatchCorridor(1), bins=(5.0,), seed=0), BatchCorridor(1), 200, seed=0, progress=True)
    err = capsys.readouterr().err
    assert "200/200 it" in err and "it/s" in err and "epsilon" in err and "crashes" in err


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="multiple of"):
        train(make_mlpq(), BatchCorridor(4), 10, progress=False)
    with pytest.raises(ValueError, match="iterations must be an integer >= 1"):
        train(make_mlpq(), BatchCorridor(1), 0, progress=False)
    with pytest.raises(ValueError, match="checkpoint_path"):
        train(make_mlpq(), BatchCorridor(1), 10, checkpoint_every=5, progress=False)


def test_qtable_learns_to_stop_driving_into_the_wall():
    world = BatchCorridor(8, max_steps=30)
    agent = QTable.for_world(world, bins=(1.5, 3.0), alpha=0.5, gamma=0.9, epsilon_decay_steps=3000, seed=0)
    history = train(agent, world, 8000, seed=0, log_every=1000, progress=False)
    assert history.crashes[-1] < history.crashes[0] / 5, history.crashes


# ---- on the real World ----------------------------------------------------------------------
def world_or_skip(batched, **kwargs):
    world_module = pytest.importorskip("qavoid.world")
    if batched:
        return world_module.BatchWorld(layout="train", sensors=7, n_cars=16, seed=0, **kwargs)
    return world_module.World(layout="train", sensors=7, seed=0, **kwargs)


def test_training_on_the_world_cuts_crashes_and_raises_the_return():
    world = world_or_skip(batched=True)
    agent = QTable.for_world(world, epsilon_decay_steps=10_000, seed=0)
    history = train(agent, world, 40_000, seed=0, log_every=5_000, progress=False)
    first, last = history.episode_return[:50].mean(), history.episode_return[-50:].mean()
    assert history.crashes[-1] < history.crashes[0] / 3, history.crashes
    assert last > first + 200, (first, last)


def test_mlpq_on_the_world_learns_within_a_short_run():
    world = world_or_skip(batched=True)
    agent = MLPQ(world.obs_dim, world.n_actions, epsilon_decay_steps=4_000, learning_starts=500, seed=0)
    history = train(agent, world, 8_000, seed=0, log_every=2_000, progress=False)
    assert history.crashes[-1] < history.crashes[0] / 2, history.crashes  # seeds 0-2: 54 -> 13, 58 -> 6, 56 -> 7


@pytest.mark.parametrize("batched", [False, True])
def test_resume_on_the_world_equals_the_uninterrupted_run(batched, tmp_path):
    def fresh():
        world = world_or_skip(batched, max_steps=150)
        return MLPQ(world.obs_dim, world.n_actions, hidden=(32,), buffer_size=2000, learning_starts=100,
                    epsilon_decay_steps=1000, seed=1), world
    ckpt = tmp_path / "ckpt.npz"
    agent, world = fresh()
    full = train(agent, world, 1600, seed=2, log_every=400, progress=False)
    doomed, world1 = fresh()
    with pytest.raises(KeyboardInterrupt):  # killed between the checkpoint at 800 and the end
        train(doomed, interrupt_after(world1, 1200 // getattr(world1, "n_cars", 1)), 1600, seed=2,
              log_every=400, progress=False, checkpoint_every=800, checkpoint_path=ckpt)
    agent2, world2 = fresh()
    resumed = train(agent2, world2, 1600, seed=2, log_every=400, progress=False, resume=ckpt)
    for name, value in full.to_dict().items():
        np.testing.assert_array_equal(value, resumed.to_dict()[name], err_msg=name)
    np.testing.assert_array_equal(agent.online.params[0], agent2.online.params[0])
    assert full.episode_return.size > 5  # episodes did cross the checkpoint


def test_driving_curve_points_are_the_greedy_evaluation_at_that_iteration_and_leave_training_unchanged():
    from qavoid import QTable, World, evaluate

    def run(curve):
        world = World(layout="train", sensors=3, seed=0, reward="progress")
        agent = QTable.for_world(world, seed=0)
        kwargs = dict(curve_every=500, curve_world=World(layout="test", sensors=3, seed=1), curve_steps=300) \
            if curve else {}
        return agent, train(agent, world, 1_000, seed=0, progress=False, **kwargs)

    agent, history = run(curve=True)
    plain_agent, plain = run(curve=False)
    assert np.array_equal(agent.q, plain_agent.q) and np.array_equal(history.loss, plain.loss, equal_nan=True)
    assert history.curve_iteration.tolist() == [500, 1_000] and len(plain.curve_iteration) == 0
    report = evaluate(agent, World(layout="test", sensors=3, seed=1), steps=300, seed=0)
    assert history.curve_reverse_share[-1] == report.reverse_share
    assert history.curve_cells_visited[-1] == report.cells_visited
    assert history.curve_net_km_per_1000[-1] == 1000 * report.net_forward_km / 300


def test_a_seeded_run_on_the_world_gives_the_history_of_the_regression_fixture():
    # A regression fixture: crashes per window and every episode's length of this seeded run
    # (regenerate by printing history.crashes and history.episode_length below). Training
    # must not change what the World does.
    from qavoid import World
    lengths = [11, 8, 52, 6, 28, 48, 38, 18, 22, 9, 15, 37, 12, 33, 21, 47, 56, 29, 32, 19, 4, 39,
               48, 23, 38, 23, 16, 17, 27, 19, 61, 11, 28, 11, 11, 26, 12, 10, 16, 6, 17, 13, 67,
               85, 17, 29, 11, 16, 24, 38, 8, 27, 11, 49, 33, 39, 5, 14, 15, 16, 11, 25, 26, 26,
               35, 15, 13, 9, 11, 40, 11, 30, 39, 57, 21, 28, 38, 15]
    world = World(layout="train", sensors=3, seed=0)
    history = train(QTable.for_world(world, bins=(2.0, 5.0, 10.0), seed=0), world, 2000, seed=0, log_every=500, progress=False)
    assert history.crashes.tolist() == [18, 22, 18, 20]
    assert history.episode_length.tolist() == lengths


@pytest.mark.parametrize("n_cars", [None, 3])
def test_train_equals_the_loop_written_out_with_the_checked_calls(n_cars):
    """train calls the World and the agent without re-checking their own arrays: the same numbers."""
    from qavoid.world import BatchWorld, World
    made = []
    for _ in range(2):
        world = (World(layout="train", sensors=5, seed=0, max_steps=120) if n_cars is None else
                 BatchWorld(layout="train", sensors=5, n_cars=n_cars, seed=0, max_steps=120))
        made.append((MLPQ.for_world(world, hidden=(16,), buffer_size=500, learning_starts=50,
                                    epsilon_decay_steps=400, seed=4), world))
    (agent, world), (by_hand, world2) = made
    history = train(agent, world, 702, seed=2, log_every=117, progress=False)
    obs, _ = world2.reset_batch(seed=2)
    step = world2.step_batch if n_cars is None else world2.step    # what a user's loop calls
    losses = []
    for _ in range(702 // (n_cars or 1)):
        actions = by_hand.act_batch(obs, explore=True)
        next_obs, rewards, terminated, truncated, info = step(actions)
        losses.extend(by_hand.observe_batch(obs, actions, rewards, info["final_obs"], terminated))
        obs = next_obs
    np.testing.assert_array_equal(history.loss, np.array(losses))
    for a, b in zip(agent.online.params, by_hand.online.params):
        np.testing.assert_array_equal(a, b)
    assert agent.rng.bit_generator.state == by_hand.rng.bit_generator.state
