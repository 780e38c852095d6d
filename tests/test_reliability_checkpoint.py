"""A training checkpoint taken at any point of a run resumes to the uninterrupted run's result.

Hypothesis picks the agent, the World (one car or a batch), the seeds, the run's length and
the iteration at which the run is killed; the killed run's last checkpoint, resumed on a
fresh agent and World, must give the History and the agent of the run that was never
interrupted, bit for bit. The reference is that uninterrupted run, which never touches a
checkpoint.
"""
import os
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qavoid.mlpq import MLPQ
from qavoid.qtable import QTable
from qavoid.training import train
from qavoid.world import BatchWorld, World


class Killed(Exception):
    """The run's process died here (raised from inside World.step)."""


def killed_after(world, calls):
    """``world``, whose stepping raises :class:`Killed` once it has stepped ``calls`` times.

    The instance's own step is replaced (a wrapper class would be "another World" to the
    checkpoint, which records the World's type).
    """
    name = "step" if hasattr(world, "n_cars") else "step_batch"  # what train() calls
    step, left = getattr(world, name), [calls]

    def countdown(actions):
        if left[0] == 0:
            raise Killed
        left[0] -= 1
        return step(actions)

    setattr(world, name, countdown)
    return world


def make(kind, n_cars, seed):
    world = (World(layout="train", sensors=3, seed=seed, max_steps=60) if n_cars == 1 else
             BatchWorld(n_cars=n_cars, layout="train", sensors=3, seed=seed, max_steps=60))
    if kind == "qtable":
        agent = QTable.for_world(world, seed=seed, epsilon_decay_steps=200)
    else:
        agent = MLPQ.for_world(world, hidden=(8,), batch_size=8, buffer_size=150, learning_starts=20,
                               epsilon_decay_steps=200, target_update_every=5, seed=seed)
    return agent, world


def same_agents(a, b):
    sa, sb = a.state_dict(), b.state_dict()
    assert sorted(sa) == sorted(sb)
    for key in sa:
        if isinstance(sa[key], np.ndarray):
            np.testing.assert_array_equal(sa[key], sb[key], err_msg=key)
        else:
            assert sa[key] == sb[key], key


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(["qtable", "mlpq"]), n_cars=st.sampled_from([1, 3]), seed=st.integers(0, 10_000),
       windows=st.integers(2, 5), every_steps=st.integers(1, 40), extra_steps=st.integers(0, 40))
def test_a_run_killed_after_any_checkpoint_resumes_to_the_uninterrupted_result(tmp_path, kind, n_cars, seed, windows,
                                                                                every_steps, extra_steps):
    iterations = 60 * windows * n_cars
    every = every_steps * n_cars
    agent, world = make(kind, n_cars, seed)
    full = train(agent, world, iterations, seed=seed, log_every=30, progress=False)

    checkpoints = [k for k in range(every, iterations, every)]
    if not checkpoints:
        return
    ckpt = tmp_path / f"ck-{kind}-{n_cars}-{seed}-{windows}-{every_steps}-{extra_steps}.npz"
    doomed, world1 = make(kind, n_cars, seed)
    kill_at = min(checkpoints[-1] // n_cars + extra_steps, iterations // n_cars - 1)  # steps before the kill
    with pytest.raises(Killed):
        train(doomed, killed_after(world1, kill_at), iterations, seed=seed, log_every=30, progress=False,
              checkpoint_every=every, checkpoint_path=ckpt)
    resumed_agent, world2 = make(kind, n_cars, seed)
    resumed = train(resumed_agent, world2, iterations, seed=seed, log_every=30, progress=False, resume=ckpt)
    for name, value in full.to_dict().items():
        np.testing.assert_array_equal(value, resumed.to_dict()[name], err_msg=name)
    same_agents(agent, resumed_agent)


@pytest.mark.parametrize("kind", ["qtable", "mlpq"])
def test_a_finished_run_extended_from_its_final_checkpoint_equals_the_longer_run(tmp_path, kind):
    agent, world = make(kind, 1, 5)
    full = train(agent, world, 400, seed=5, log_every=100, progress=False)
    first, world1 = make(kind, 1, 5)
    train(first, world1, 250, seed=5, log_every=100, progress=False, checkpoint_path=tmp_path / "ck.npz")
    longer, world2 = make(kind, 1, 5)
    extended = train(longer, world2, 400, seed=5, log_every=100, progress=False, resume=tmp_path / "ck.npz")
    for name, value in full.to_dict().items():
        np.testing.assert_array_equal(value, extended.to_dict()[name], err_msg=name)
    same_agents(agent, longer)


@pytest.mark.parametrize("path", ["missing_dir/ck.npz", "."])
def test_a_checkpoint_path_that_cannot_be_written_is_refused_before_training(tmp_path, path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    agent, world = make("qtable", 1, 0)
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=r"checkpoint_path '(missing_dir/ck\.npz|\.)'") as info:
        train(agent, world, 100_000, checkpoint_path=path, progress=False)
    assert time.perf_counter() - t0 < 2.0 and agent.steps == 0  # before the first step
    assert "\n" not in str(info.value)
    assert not os.path.exists("missing_dir")


def test_a_checkpoint_whose_world_part_is_refused_leaves_the_agent_as_it_was(tmp_path):
    from qavoid.io import load_npz, save_npz

    path = tmp_path / "ckpt.npz"
    agent, world = make("mlpq", 1, 0)
    train(agent, world, 200, seed=0, log_every=100, progress=False, checkpoint_path=path)
    arrays, config = load_npz(path, "checkpoint")
    arrays["world.distances"] = np.full_like(arrays["world.distances"], -5.0)   # no sensor reads that
    save_npz(path, "checkpoint", 3, arrays, config)
    other, other_world = make("mlpq", 1, 0)
    train(other, other_world, 60, seed=5, log_every=20, progress=False)   # a state of its own
    before = other.state_dict()
    with pytest.raises(ValueError, match="distances"):
        train(other, other_world, 400, log_every=100, progress=False, resume=path)
    after = other.state_dict()
    assert sorted(before) == sorted(after)
    for key in before:
        np.testing.assert_array_equal(np.asarray(before[key]), np.asarray(after[key]), err_msg=key)
