"""The training loop: drive a World with an agent, learn from every transition, record a History.

One loop serves both agents (:class:`~qavoid.qtable.QTable`, :class:`~qavoid.mlpq.MLPQ`)
and both environments: a :class:`~qavoid.world.World` (one car) or a
:class:`~qavoid.world.BatchWorld` (many cars stepped at once, which is how fast training
collects experience). An *iteration* is one transition of one car, so 100,000 iterations
on a BatchWorld of 16 cars are 6,250 calls of ``step``.

The module is called ``training`` (not ``train``) so that ``from qavoid import train``
always gives the function: a submodule named ``train`` would replace the package
attribute once anything imported it.

Example::

    from qavoid import World, MLPQ, train
    world = World(layout="train", sensors=7, seed=0)
    agent = MLPQ.for_world(world, seed=0)
    history = train(agent, world, iterations=100_000, seed=0)
    print(history.episode_return[-10:].mean(), history.crashes.sum())
"""
import functools
import inspect
import sys
import time

import numpy as np

from qavoid import checks
from qavoid.checkpoints import restore_checkpoint, write_checkpoint
from qavoid.history import CurvePoint, Episode, History, LoopState, history_of  # noqa: F401 (History: re-exported)
from qavoid.io import check_writable
from qavoid.actions import COLLISION_NAMES, Action
from qavoid.blas_threads import one_thread
from qavoid.engine import Engine

__all__ = ["train", "History", "duration_text"]



def train(agent, world, iterations, *, seed=None, log_every=1000, progress=None, checkpoint_every=None,
          checkpoint_path=None, resume=None, curve_every=None, curve_world=None, curve_steps=1_000):
    """Train ``agent`` on ``world`` for ``iterations`` car transitions; returns a :class:`History`.

    Args:
        agent: a QTable (made with ``QTable.for_world``) or an MLPQ: anything with
            ``act_batch(obs, explore)`` and ``observe_batch(...)`` (or ``observe``).
        world: a World, or a BatchWorld (``iterations`` must then be a multiple of ``n_cars``).
            A World is driven as a batch of one car that restarts when its episode ends,
            through the same engine step as ``World.step``.
        iterations: total number of transitions, counted over all cars.
        seed: seeds the World's reset (the agent is seeded when it is made). Same seeds,
            same History, bit for bit.
        log_every: window length, in iterations, of the per-window counts in the History.
        progress: print a progress line to stderr (iterations/s, elapsed time and ETA,
            epsilon, recent return, crashes); ``None`` prints on runs of 20,000 iterations or more.
        checkpoint_every, checkpoint_path: every ``checkpoint_every`` iterations, and once
            more at the end, write the agent's state (with its replay buffer), the History so
            far, the World's configuration and state and the loop's state to
            ``checkpoint_path`` (.npz, atomic). A path without ``checkpoint_every`` writes only
            the final one, from which a finished run can be extended. The path's folder must
            exist: it is checked before the run starts.
        resume: a checkpoint file: restore ``agent`` and ``world`` from it (in place) and
            continue up to ``iterations`` (the total, not the number still to run; ``seed``
            is then not used; it may be more than the checkpointed run's, to extend it). The
            result equals the uninterrupted run's. The World must have the checkpoint's
            layout, sensors and options and the agent its kind, sizes and hyperparameters;
            anything else is a ``ValueError``, never a silent rewrite.
        curve_every, curve_world, curve_steps: every ``curve_every`` iterations, drive the
            greedy policy ``curve_steps`` steps on ``curve_world`` (a World, reseeded with
            seed 0 at each check so that checks differ only by what the agent learned) and
            record its crashes per km, net km per 1,000 steps, reverse share and cells in the
            History's ``curve_*`` fields: the learning curve of *driving*, which the loss
            curve is not. It does not change training (the agent's generator is restored).
    """
    n_cars = _check_train_arguments(world, iterations, log_every, checkpoint_every, checkpoint_path,
                                    curve_every, curve_world)
    iterations = int(iterations)
    if progress is None:
        progress = iterations >= 20_000
    printer = _Progress(iterations) if progress else None
    # a BatchWorld (or any env with n_cars) is stepped as it is; a World as a batch of one car
    batched = hasattr(world, "n_cars")
    reset_batch = world.reset if batched else world.reset_batch
    act_batch, step_batch, learn_batch = _loop_calls(agent, world, batched)
    if resume is not None:
        loop = restore_checkpoint(resume, agent, world, iterations, log_every)
    else:
        loop = _new_loop(reset_batch, iterations, log_every, n_cars, seed)
    start_it = loop.it
    # the small products of acting and learning run on one BLAS thread (qavoid.blas_threads)
    with one_thread():
        while loop.it < iterations:
            it = loop.it
            # 1. act: epsilon-greedy, one action per car
            actions = act_batch(loop.obs, explore=True)

            # 2. step every car; cars that ended are reset inside the step (same-step autoreset)
            next_obs, rewards, terminated, truncated, info = step_batch(actions)
            # the true next observation of every car, also of those just reset: learn from it,
            # never from the new start in next_obs (that transition crosses a reset)
            final_obs = info["final_obs"]

            # 3. learn from each car's transition. Bootstrap unless the car *terminated*:
            # a crash has no future, a time-limit truncation does, so pass `terminated`, not
            # `terminated | truncated`
            if learn_batch is not None:
                loop.loss[it:it + n_cars] = learn_batch(loop.obs, actions, rewards, final_obs, terminated)
            else:
                for i in range(n_cars):
                    value = agent.observe(loop.obs[i], int(actions[i]), float(rewards[i]), final_obs[i],
                                          bool(terminated[i]))
                    loop.loss[it + i] = np.nan if value is None else value

            # 4. bookkeeping: episode returns and lengths, crashes per window by kind
            _count(loop, rewards, terminated, truncated, info["collision"], log_every)
            if printer:
                printer.actions(actions)

            # 5. the easy-to-miss line: carry on from the new observation (reset starts included)
            loop.obs = next_obs
            loop.it += n_cars

            # 6. logging, greedy checks and checkpoints
            _record_epsilon(loop, agent, n_cars, log_every)
            if printer:
                printer.maybe_print(loop, start_it, agent)
            if curve_every and loop.it % curve_every == 0:
                loop.curve.append(_greedy_check(agent, curve_world, curve_steps, loop.it))
            if checkpoint_every and loop.it % checkpoint_every == 0 and loop.it < iterations:
                write_checkpoint(checkpoint_path, loop, agent, world, log_every)

    if checkpoint_path:  # the end, before the last partial window is filled in: a run to extend
        write_checkpoint(checkpoint_path, loop, agent, world, log_every)
    if len(loop.epsilon) and np.isnan(loop.epsilon[-1]):
        loop.epsilon[-1] = agent.epsilon  # a last, partial window
    return history_of(log_every, loop)


def _check_train_arguments(world, iterations, log_every, checkpoint_every, checkpoint_path, curve_every,
                           curve_world):
    """Check train's arguments before anything runs; returns the number of cars."""
    iterations = checks.integer("iterations", iterations, 1)
    checks.integer("log_every", log_every, 1)
    if not hasattr(world, "step_batch") and not hasattr(world, "n_cars"):
        raise TypeError(f"world must be a World or a BatchWorld, got {type(world).__name__}")
    n_cars = getattr(world, "n_cars", 1)
    if iterations % n_cars:
        raise ValueError(f"iterations must be a multiple of the BatchWorld's n_cars={n_cars}, got {iterations}")
    if checkpoint_every is not None:
        checkpoint_every = checks.integer("checkpoint_every", checkpoint_every, 1)
        if not checkpoint_path:
            raise ValueError("checkpoint_every needs a checkpoint_path to write to")
        if checkpoint_every % n_cars:
            raise ValueError(f"checkpoint_every must be a multiple of n_cars={n_cars}, got {checkpoint_every}")
    if checkpoint_path:
        check_writable("checkpoint_path", checkpoint_path)  # now, not after the whole run
    if curve_every is not None:
        curve_every = checks.integer("curve_every", curve_every, 1)
        if curve_every % n_cars:
            raise ValueError(f"curve_every must be None or a positive multiple of n_cars={n_cars}, "
                             f"got {curve_every!r}")
        if curve_world is None or hasattr(curve_world, "n_cars") or not hasattr(curve_world, "step"):
            raise ValueError(f"curve_every needs curve_world, a one-car World to drive the checks on, "
                             f"got {curve_world!r}")
    return n_cars


def _loop_calls(agent, world, batched):
    """The loop's act, step and learn calls: ``agent.act_batch``, the World's step and
    ``agent.observe_batch`` (None for an agent without it).

    When the World is qavoid's and the agent's methods take ``check`` (MLPQ's do), they are
    called with ``check=False``: the observations are the World's own and the actions the
    agent's, right by construction, so checking them again at every step is only cost.
    """
    from qavoid.world import BatchWorld

    # BatchWorld.step is step_batch under its public name: call the engine's, which takes check
    plain = batched and type(world).step is BatchWorld.step and "step" not in vars(world)
    step = world.step if batched and not plain else world.step_batch
    calls = (agent.act_batch, step, getattr(agent, "observe_batch", None))
    if not isinstance(world, Engine) or calls[2] is None or "check" not in _parameters(calls[0]) \
            or "check" not in _parameters(calls[2]):
        return calls
    return tuple(functools.partial(f, check=False) if "check" in _parameters(f) else f for f in calls)


def _parameters(function):
    return inspect.signature(function).parameters


def _new_loop(reset_batch, iterations, log_every, n_cars, seed):
    obs, _ = reset_batch(seed=seed)
    n_windows = -(-iterations // log_every)
    return LoopState(it=0, obs=obs, ep_return=np.zeros(n_cars), ep_length=np.zeros(n_cars, dtype=np.int64),
                 loss=np.full(iterations, np.nan),
                 crashes=np.zeros((n_windows, len(COLLISION_NAMES)), dtype=np.int64),
                 epsilon=np.full(n_windows, np.nan))


def _count(loop, rewards, terminated, truncated, collision, log_every):
    """Add a step to the episodes' returns and lengths and the crash counts; close ended episodes."""
    loop.ep_return += rewards
    loop.ep_length += 1
    n = len(rewards)
    if n == 1:                                  # one car: no need for add.at's machinery
        loop.crashes[loop.it // log_every, collision[0]] += 1
    else:
        window = (loop.it + np.arange(n)) // log_every
        np.add.at(loop.crashes, (window, collision), 1)
    ended = terminated | truncated
    if ended.any():
        for i in np.flatnonzero(ended):
            loop.episodes.append(Episode(float(loop.ep_return[i]), int(loop.ep_length[i]), loop.it + int(i),
                                         bool(terminated[i])))
            loop.ep_return[i], loop.ep_length[i] = 0.0, 0


def _record_epsilon(loop, agent, n_cars, log_every):
    """The exploration rate at the end of each window that ended during this step."""
    for w in range((loop.it - n_cars) // log_every, loop.it // log_every):
        loop.epsilon[w] = agent.epsilon


class _Progress:
    """The progress line, every 2 s: speed, elapsed time and ETA, exploration, returns, crashes."""

    def __init__(self, iterations):
        self.iterations = iterations
        self.start = self.last = time.perf_counter()
        self.reversed = 0
        self.counted = 0

    def actions(self, actions):
        self.reversed += int(np.count_nonzero(actions == Action.REVERSE))
        self.counted += len(actions)

    def maybe_print(self, loop, start_it, agent):
        now = time.perf_counter()
        if now - self.last > 2.0 or loop.it >= self.iterations:
            self.last = now
            _print_progress(loop, self.iterations, start_it, self.start, agent,
                            self.reversed / max(self.counted, 1))
            self.reversed = self.counted = 0


def _greedy_check(agent, world, steps, it):
    """One point of the driving curve: the greedy policy's Report metrics after ``it`` iterations."""
    from qavoid.evaluation import evaluate

    report = evaluate(agent, world, steps=steps, seed=0)
    return CurvePoint(it, report.crashes_per_km, 1000.0 * report.net_forward_km / steps, report.reverse_share,
                      report.cells_visited)


def duration_text(seconds):
    """'42 s', '3 min 05 s' or '1 h 02 min': a time a person reads at a glance."""
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds} s"
    if seconds < 3600:
        return f"{seconds // 60} min {seconds % 60:02d} s"
    return f"{seconds // 3600} h {seconds // 60 % 60:02d} min"


def _print_progress(loop, iterations, start_it, start_time, agent, reverse_share):
    """One line: speed, elapsed and remaining time, exploration, return and crashes, what the car does."""
    elapsed = time.perf_counter() - start_time
    rate = (loop.it - start_it) / max(elapsed, 1e-9)
    eta = (iterations - loop.it) / max(rate, 1e-9)
    recent = np.mean([e.ret for e in loop.episodes[-20:]]) if loop.episodes else float("nan")
    line = (f"[train] {loop.it:>9,}/{iterations:,} it  {rate:7.0f} it/s  elapsed {duration_text(elapsed)}  "
            f"ETA {duration_text(eta)}  epsilon {agent.epsilon:.3f}  return(last 20 ep) {recent:9.1f}  "
            f"crashes {int(loop.crashes[:, 1:].sum()):,}  reversing {100 * reverse_share:3.0f}%")
    if loop.curve:  # the last greedy check (curve_every)
        check = loop.curve[-1]
        line += (f"  | greedy at {check.iteration:,}: {check.crashes_per_km:.2f} crashes/km, "
                 f"net {check.net_km_per_1000:.2f} km/1000 steps, reversing {100 * check.reverse_share:.0f}%, "
                 f"{check.cells_visited} cells")
    print(line, file=sys.stderr, flush=True)


