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
import dataclasses
import json
import os
import sys
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from qavoid import checks
from qavoid.io import check_writable, load_npz, save_npz, split_state
from qavoid.actions import CRASH_BORDER, CRASH_OBSTACLE, CRASH_PEDESTRIAN, CRASH_VEHICLE, COLLISION_NAMES, Action



@dataclass
class History:
    """What happened during training, as numpy arrays.

    Per iteration (one car transition), length ``iterations``:
        loss: float64, the loss (MLPQ) or TD error (QTable) returned by ``observe``; NaN
            where the agent did not learn.
    Per finished episode, in the order they ended (crash or time limit):
        episode_return: float64, sum of rewards;  episode_length: int64, steps;
        episode_end: int64, the iteration at which it ended;  episode_crashed: bool.
    Per window of ``window`` iterations:
        crashes_obstacle, crashes_border: int64 crash counts;  epsilon: float64,
        the exploration rate at the window's end;  crashes_vehicle, crashes_pedestrian:
        int64 counts of crashes into other cars and pedestrians (World options traffic,
        pedestrians; zeros without them).
    Per greedy check (``train(..., curve_every=k)``: every k iterations the greedy policy
    drives ``curve_steps`` steps on ``curve_world``; empty arrays when not asked for):
        curve_iteration: int64, the iteration of the check;  curve_crashes_per_km,
        curve_net_km_per_1000 (net forward km per 1,000 steps: 1.0 is driving straight on
        all the time, 0.0 is rocking on the spot), curve_reverse_share,
        curve_cells_visited: float64/int64, the :class:`~qavoid.evaluation.Report` metrics.
    """

    window: int
    loss: np.ndarray
    episode_return: np.ndarray
    episode_length: np.ndarray
    episode_end: np.ndarray
    episode_crashed: np.ndarray
    crashes_obstacle: np.ndarray
    crashes_border: np.ndarray
    epsilon: np.ndarray
    curve_iteration: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))
    curve_crashes_per_km: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    curve_net_km_per_1000: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    curve_reverse_share: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    curve_cells_visited: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))
    crashes_vehicle: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))
    crashes_pedestrian: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))

    @property
    def crashes(self):
        """Crashes of any kind per window, int64 ``(n_windows,)``."""
        return self.crashes_obstacle + self.crashes_border + self.crashes_vehicle + self.crashes_pedestrian

    def to_dict(self):
        """The fields as ``{name: array}`` (``window`` as a 0-d array)."""
        return {f.name: np.asarray(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def save(self, path):
        """Write the history to ``path`` as an .npz file (atomic)."""
        save_npz(path, "history", 1, self.to_dict(), {})

    @classmethod
    def load(cls, path):
        """Read a history written by :meth:`save`."""
        arrays, _ = load_npz(path, "history", 1)
        return cls._from_arrays(arrays, path)

    @classmethod
    def _from_arrays(cls, arrays, path):
        # the curve_* fields are empty for a run without greedy checks
        names = [f.name for f in dataclasses.fields(cls) if f.name in arrays or not f.name.startswith("curve_")]
        missing = [n for n in names if n not in arrays]
        if missing:
            raise ValueError(f"file {os.fspath(path)!r} has no history array(s) {missing}")
        values = {n: arrays[n] for n in names}
        values["window"] = int(values["window"])
        return cls(**values)


class Episode(NamedTuple):
    """One finished episode: its return, length (steps), the iteration it ended at, and
    whether it ended in a crash (else a time-limit truncation)."""

    ret: float
    length: int
    end: int
    crashed: bool


class CurvePoint(NamedTuple):
    """One greedy check of the driving curve (``train(..., curve_every=k)``)."""

    iteration: int
    crashes_per_km: float
    net_km_per_1000: float
    reverse_share: float
    cells_visited: int


@dataclass
class _Loop:
    """Everything the training loop carries from one iteration to the next (a checkpoint holds it all)."""

    it: int
    obs: np.ndarray
    ep_return: np.ndarray
    ep_length: np.ndarray
    loss: np.ndarray
    crashes: np.ndarray          # (windows, collision codes): crashes per window, by kind
    epsilon: np.ndarray
    episodes: list = dataclasses.field(default_factory=list)
    curve: list = dataclasses.field(default_factory=list)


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
    learn_batch = getattr(agent, "observe_batch", None)
    # a BatchWorld (or any env with n_cars) is stepped as it is; a World as a batch of one car
    batched = hasattr(world, "n_cars")
    reset_batch = world.reset if batched else world.reset_batch
    step_batch = world.step if batched else world.step_batch
    if resume is not None:
        loop = _restore_checkpoint(resume, agent, world, iterations, log_every)
    else:
        loop = _new_loop(reset_batch, iterations, log_every, n_cars, seed)
    start_it = loop.it

    while loop.it < iterations:
        it = loop.it
        # 1. act: epsilon-greedy, one action per car
        actions = agent.act_batch(loop.obs, explore=True)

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
            _write_checkpoint(checkpoint_path, loop, agent, world, log_every)

    if checkpoint_path:  # the end, before the last partial window is filled in: a run to extend
        _write_checkpoint(checkpoint_path, loop, agent, world, log_every)
    if len(loop.epsilon) and np.isnan(loop.epsilon[-1]):
        loop.epsilon[-1] = agent.epsilon  # a last, partial window
    return _history(log_every, loop)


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


def _new_loop(reset_batch, iterations, log_every, n_cars, seed):
    obs, _ = reset_batch(seed=seed)
    n_windows = -(-iterations // log_every)
    return _Loop(it=0, obs=obs, ep_return=np.zeros(n_cars), ep_length=np.zeros(n_cars, dtype=np.int64),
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


def _history(log_every, loop):
    ep = np.array(loop.episodes, dtype=np.float64).reshape(-1, 4)
    c = np.array(loop.curve, dtype=np.float64).reshape(-1, 5)
    crashes = loop.crashes
    return History(window=log_every, loss=loop.loss, episode_return=ep[:, 0],
                   episode_length=ep[:, 1].astype(np.int64), episode_end=ep[:, 2].astype(np.int64),
                   episode_crashed=ep[:, 3].astype(bool), crashes_obstacle=crashes[:, CRASH_OBSTACLE].copy(),
                   crashes_border=crashes[:, CRASH_BORDER].copy(), crashes_vehicle=crashes[:, CRASH_VEHICLE].copy(),
                   crashes_pedestrian=crashes[:, CRASH_PEDESTRIAN].copy(), epsilon=loop.epsilon,
                   curve_iteration=c[:, 0].astype(np.int64), curve_crashes_per_km=c[:, 1],
                   curve_net_km_per_1000=c[:, 2], curve_reverse_share=c[:, 3],
                   curve_cells_visited=c[:, 4].astype(np.int64))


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


# ---- checkpoints ---------------------------------------------------------------------------
# A checkpoint is one .npz built from plain state: the agent's state_dict under "agent.*",
# the World's under "world.*", the loop's arrays, and in its config what they belong to (the
# agent's kind, sizes and hyperparameters, the World's layout, sensors and options).

def _write_checkpoint(path, loop, agent, env, log_every):
    agent_arrays, agent_meta = split_state(agent.state_dict())
    world_arrays, world_meta = split_state(env.state_dict())
    arrays = {f"agent.{k}": v for k, v in agent_arrays.items()}
    arrays.update({f"world.{k}": v for k, v in world_arrays.items()})
    arrays.update(obs=loop.obs, ep_return=loop.ep_return, ep_length=loop.ep_length, loss=loop.loss[:loop.it],
                  crashes=loop.crashes, epsilon=loop.epsilon,
                  episodes=np.array(loop.episodes, dtype=np.float64).reshape(-1, 4),
                  curve=np.array(loop.curve, dtype=np.float64).reshape(-1, 5))
    config = {"iteration": loop.it, "log_every": log_every,
              "agent": {"kind": agent.kind, **agent.config_dict()}, "agent_state": agent_meta,
              "world": _world_config(env), "world_state": world_meta}
    save_npz(path, "checkpoint", 2, arrays, config)


def _restore_checkpoint(path, agent, env, iterations, log_every):
    """The loop's state of a checkpoint, with ``agent`` and ``env`` restored from it (checked first)."""
    arrays, config = load_npz(path, "checkpoint", 2)
    where = f"checkpoint {os.fspath(path)!r}"
    _same(where, "World", config["world"], _world_config(env))
    _same(where, "agent", config["agent"], {"kind": agent.kind, **agent.config_dict()})
    it = int(config["iteration"])
    if config["log_every"] != log_every:
        raise ValueError(f"{where} was written with log_every={config['log_every']}, this run has {log_every}")
    if it > iterations:
        raise ValueError(f"{where} is at iteration {it:,}, past this run's iterations={iterations:,}")
    loop = _Loop(it=it, obs=arrays["obs"], ep_return=arrays["ep_return"], ep_length=arrays["ep_length"],
                 loss=np.full(iterations, np.nan), crashes=None, epsilon=None)
    n_windows = -(-iterations // log_every)
    loop.crashes = np.zeros((n_windows, len(COLLISION_NAMES)), dtype=np.int64)
    loop.epsilon = np.full(n_windows, np.nan)
    # the run may be longer than the checkpointed one (extending it): fill the prefix
    loop.loss[:it] = arrays["loss"]
    n = min(len(arrays["crashes"]), n_windows)
    loop.crashes[:n], loop.epsilon[:n] = arrays["crashes"][:n], arrays["epsilon"][:n]
    agent.load_state_dict({**config["agent_state"], **_sub(arrays, "agent.")})
    env.load_state_dict({**config["world_state"], **_sub(arrays, "world.")})
    loop.episodes = [Episode(float(r), int(n), int(e), bool(c)) for r, n, e, c in arrays["episodes"]]
    loop.curve = [CurvePoint(int(i), c, k, r, int(v)) for i, c, k, r, v in arrays["curve"].tolist()]
    return loop


def _same(where, what, saved, current):
    """Refuse to restore into a set-up other than the one saved (compared as JSON)."""
    saved, current = json.loads(json.dumps(saved)), json.loads(json.dumps(current, default=str))
    if saved != current:
        keys = sorted(k for k in set(saved) | set(current) if saved.get(k) != current.get(k))
        diffs = "; ".join(f"{k}: saved {saved.get(k)!r}, given {current.get(k)!r}" for k in keys)
        raise ValueError(f"{where} belongs to another {what}: {diffs}")


def _sub(state, prefix):
    return {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}


def _world_config(world):
    """What the World is: layout, sensors, options and number of cars (JSON-able)."""
    return {"type": type(world).__name__, "layout": world.layout_name,
            "sensor_angles": [float(a) for a in world.sensor_angles],
            "options": {k: v for k, v in sorted(world.options.items())},
            "n_cars": getattr(world, "n_cars", 1)}
