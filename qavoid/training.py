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

import numpy as np

from qavoid import checks
from qavoid.io import check_writable, load_npz, save_npz, split_state
from qavoid.world import CRASH_BORDER, CRASH_OBSTACLE, CRASH_PEDESTRIAN, CRASH_VEHICLE, COLLISION_NAMES, Action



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
    crashes_vehicle: np.ndarray = None
    crashes_pedestrian: np.ndarray = None

    def __post_init__(self):
        for name in ("crashes_vehicle", "crashes_pedestrian"):   # histories saved before traffic
            if getattr(self, name) is None:
                setattr(self, name, np.zeros_like(self.crashes_border))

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
        # the curve_* and crashes_vehicle/pedestrian fields are optional: files written
        # before they existed have none
        names = [f.name for f in dataclasses.fields(cls)
                 if f.name in arrays or f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
        missing = [n for n in names if n not in arrays]
        if missing:
            raise ValueError(f"file {os.fspath(path)!r} has no history array(s) {missing}")
        values = {n: arrays[n] for n in names}
        values["window"] = int(values["window"])
        return cls(**values)


def train(agent, world, iterations, *, seed=None, log_every=1000, progress=None, checkpoint_every=None,
          checkpoint_path=None, resume=None, curve_every=None, curve_world=None, curve_steps=1_000):
    """Train ``agent`` on ``world`` for ``iterations`` car transitions; returns a :class:`History`.

    Args:
        agent: a QTable (made with ``QTable.for_world``) or an MLPQ: anything with
            ``act_batch(obs, explore)`` and ``observe(...)`` (or ``observe_batch``).
        world: a World, or a BatchWorld (``iterations`` must then be a multiple of ``n_cars``).
        iterations: total number of transitions, counted over all cars.
        seed: seeds the World's reset (the agent is seeded when it is made). Same seeds,
            same History, bit for bit.
        log_every: window length, in iterations, of the per-window counts in the History.
        progress: print a progress line to stderr (iterations/s, epsilon, recent return,
            crashes); ``None`` prints on runs of 20,000 iterations or more.
        checkpoint_every, checkpoint_path: every ``checkpoint_every`` iterations, and once
            more at the end, write the agent's state (with its replay buffer), the History so
            far, the World's configuration and state and the loop's state to
            ``checkpoint_path`` (.npz, atomic). A path without ``checkpoint_every`` writes only
            the final one, from which a finished run can be extended.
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
    iterations = checks.integer("iterations", iterations, 1)
    log_every = checks.integer("log_every", log_every, 1)
    if checkpoint_every is not None:
        checkpoint_every = checks.integer("checkpoint_every", checkpoint_every, 1)
    # a BatchWorld (or any env with n_cars) is stepped as it is; a World is a batch of one
    # car, stepped through the same batched core (reset_batch / step_batch)
    env = world
    if hasattr(world, "n_cars"):
        n_cars, env_reset, env_step = world.n_cars, world.reset, world.step
    else:
        n_cars, env_reset, env_step = 1, world.reset_batch, world.step_batch
    if iterations % n_cars:
        raise ValueError(f"iterations must be a multiple of the BatchWorld's n_cars={n_cars}, got {iterations}")
    if checkpoint_every and not checkpoint_path:
        raise ValueError("checkpoint_every needs a checkpoint_path to write to")
    if checkpoint_path:
        check_writable("checkpoint_path", checkpoint_path)  # now, not after the whole run
    if checkpoint_every and checkpoint_every % n_cars:
        raise ValueError(f"checkpoint_every must be a multiple of n_cars={n_cars}, got {checkpoint_every}")
    if progress is None:
        progress = iterations >= 20_000
    if curve_every is not None:
        curve_every = checks.integer("curve_every", curve_every, 1)
        if curve_every % n_cars:
            raise ValueError(f"curve_every must be None or a positive multiple of n_cars={n_cars}, "
                             f"got {curve_every!r}")
        if curve_world is None or hasattr(curve_world, "n_cars") or not hasattr(curve_world, "step"):
            raise ValueError(f"curve_every needs curve_world, a one-car World to drive the checks on, "
                             f"got {curve_world!r}")
    curve = []  # (iteration, crashes per km, net km per 1000 steps, reverse share, cells)
    n_windows = -(-iterations // log_every)
    learn_batch = getattr(agent, "observe_batch", None)

    # ---- state of the loop (all of it goes into a checkpoint) ---------------------------
    loss = np.full(iterations, np.nan)
    crashes = np.zeros((n_windows, len(COLLISION_NAMES)), dtype=np.int64)   # columns by collision code (0 unused)
    epsilon = np.full(n_windows, np.nan)
    episodes = []                                        # (return, length, end iteration, crashed)
    ep_return = np.zeros(n_cars)
    ep_length = np.zeros(n_cars, dtype=np.int64)
    it = 0
    if resume is not None:
        it, obs, ep_return, ep_length, episodes, curve = _restore_checkpoint(
            resume, agent, env, log_every, loss, crashes, epsilon)
    else:
        obs, _ = env_reset(seed=seed)

    start_time, start_it = time.perf_counter(), it
    reversed_since, printed_it = 0, it
    last_print = start_time
    while it < iterations:
        # 1. act: epsilon-greedy, one action per car
        actions = agent.act_batch(obs, explore=True)

        # 2. step every car; cars that ended are reset inside step (same-step autoreset)
        next_obs, rewards, terminated, truncated, info = env_step(actions)
        # the true next observation of every car, also of those just reset: learn from it,
        # never from the new start in next_obs (that transition crosses a reset)
        final_obs = info["final_obs"]

        # 3. learn from each car's transition. Bootstrap unless the car *terminated*:
        # a crash has no future, a time-limit truncation does, so pass `terminated`, not
        # `terminated | truncated`
        if learn_batch is not None:
            loss[it:it + n_cars] = learn_batch(obs, actions, rewards, final_obs, terminated)
        else:
            for i in range(n_cars):
                value = agent.observe(obs[i], int(actions[i]), float(rewards[i]), final_obs[i], bool(terminated[i]))
                if value is not None:
                    loss[it + i] = value

        # 4. bookkeeping: episode returns, crashes per window, reverse steps for the progress line
        reversed_since += int(np.count_nonzero(actions == Action.REVERSE))
        ep_return += rewards
        ep_length += 1
        window = (it + np.arange(n_cars)) // log_every
        np.add.at(crashes, (window, info["collision"]), 1)
        for i in np.flatnonzero(terminated | truncated):
            episodes.append((ep_return[i], ep_length[i], it + i, bool(terminated[i])))
            ep_return[i], ep_length[i] = 0.0, 0

        # 5. the easy-to-miss line: carry on from the new observation (reset starts included)
        obs = next_obs
        it += n_cars

        # 6. logging and checkpoints
        for w in range((it - n_cars) // log_every, it // log_every):
            epsilon[w] = agent.epsilon  # windows that ended during this step
        if progress and (time.perf_counter() - last_print > 2.0 or it >= iterations):
            last_print = time.perf_counter()
            _print_progress(it, iterations, start_it, start_time, agent, episodes, crashes[:, 1:].sum(),
                            reversed_since / max(it - printed_it, 1), curve[-1] if curve else None)
            reversed_since, printed_it = 0, it
        if curve_every and it % curve_every == 0:
            curve.append(_greedy_check(agent, curve_world, curve_steps, it))
        if checkpoint_every and it % checkpoint_every == 0 and it < iterations:
            _write_checkpoint(checkpoint_path, it, agent, env, log_every, obs, ep_return, ep_length, episodes,
                              loss, crashes, epsilon, curve)

    if checkpoint_path:  # the end, before the last partial window is filled in: a run to extend
        _write_checkpoint(checkpoint_path, it, agent, env, log_every, obs, ep_return, ep_length, episodes,
                          loss, crashes, epsilon, curve)

    if n_windows and np.isnan(epsilon[-1]):
        epsilon[-1] = agent.epsilon  # a last, partial window
    return _history(log_every, loss, crashes, epsilon, episodes, curve)


def _greedy_check(agent, world, steps, it):
    """One point of the driving curve: the greedy policy's Report metrics after ``it`` iterations."""
    from qavoid.evaluation import evaluate

    report = evaluate(agent, world, steps=steps, seed=0)
    return (it, report.crashes_per_km, 1000.0 * report.net_forward_km / steps, report.reverse_share,
            report.cells_visited)


def _history(log_every, loss, crashes, epsilon, episodes, curve=()):
    ep = np.array(episodes, dtype=np.float64).reshape(-1, 4)
    c = np.array(curve, dtype=np.float64).reshape(-1, 5)
    return History(window=log_every, loss=loss, episode_return=ep[:, 0], episode_length=ep[:, 1].astype(np.int64),
                   episode_end=ep[:, 2].astype(np.int64), episode_crashed=ep[:, 3].astype(bool),
                   crashes_obstacle=crashes[:, CRASH_OBSTACLE].copy(), crashes_border=crashes[:, CRASH_BORDER].copy(),
                   epsilon=epsilon, curve_iteration=c[:, 0].astype(np.int64), curve_crashes_per_km=c[:, 1],
                   curve_net_km_per_1000=c[:, 2], curve_reverse_share=c[:, 3],
                   curve_cells_visited=c[:, 4].astype(np.int64),
                   crashes_vehicle=crashes[:, CRASH_VEHICLE].copy(),
                   crashes_pedestrian=crashes[:, CRASH_PEDESTRIAN].copy())


def _print_progress(it, iterations, start_it, start_time, agent, episodes, n_crashes, reverse_share, check):
    """One line: speed, exploration, return and crashes, and what the car does (reversing, driving)."""
    rate = (it - start_it) / max(time.perf_counter() - start_time, 1e-9)
    recent = np.mean([e[0] for e in episodes[-20:]]) if episodes else float("nan")
    line = (f"[train] {it:>9,}/{iterations:,} it  {rate:8.0f} it/s  epsilon {agent.epsilon:.3f}  "
            f"return(last 20 ep) {recent:9.1f}  crashes {n_crashes:,}  reversing {100 * reverse_share:3.0f}%")
    if check is not None:  # the last greedy check (curve_every)
        line += (f"  | greedy at {int(check[0]):,}: {check[1]:.2f} crashes/km, "
                 f"net {check[2]:.2f} km/1000 steps, reversing {100 * check[3]:.0f}%, {int(check[4])} cells")
    print(line, file=sys.stderr, flush=True)


# ---- checkpoints ---------------------------------------------------------------------------
# A checkpoint is one .npz built from plain state: the agent's state_dict under "agent.*",
# the World's under "world.*", the loop's arrays, and in its config what they belong to (the
# agent's kind, sizes and hyperparameters, the World's layout, sensors and options).

def _write_checkpoint(path, it, agent, env, log_every, obs, ep_return, ep_length, episodes, loss, crashes,
                      epsilon, curve):
    agent_arrays, agent_meta = split_state(agent.state_dict())
    world_arrays, world_meta = split_state(env.state_dict())
    arrays = {f"agent.{k}": v for k, v in agent_arrays.items()}
    arrays.update({f"world.{k}": v for k, v in world_arrays.items()})
    arrays.update(obs=obs, ep_return=ep_return, ep_length=ep_length, loss=loss[:it], crashes=crashes,
                  epsilon=epsilon, episodes=np.array(episodes, dtype=np.float64).reshape(-1, 4),
                  curve=np.array(curve, dtype=np.float64).reshape(-1, 5))
    config = {"iteration": it, "log_every": log_every,
              "agent": {"kind": agent.kind, **agent.config_dict()}, "agent_state": agent_meta,
              "world": _world_config(env), "world_state": world_meta}
    save_npz(path, "checkpoint", 2, arrays, config)


def _restore_checkpoint(path, agent, env, log_every, loss, crashes, epsilon):
    arrays, config = load_npz(path, "checkpoint", 2)
    where = f"checkpoint {os.fspath(path)!r}"
    _same(where, "World", config["world"], _world_config(env))
    _same(where, "agent", config["agent"], {"kind": agent.kind, **agent.config_dict()})
    it = int(config["iteration"])
    if config["log_every"] != log_every:
        raise ValueError(f"{where} was written with log_every={config['log_every']}, this run has {log_every}")
    if it > len(loss):
        raise ValueError(f"{where} is at iteration {it:,}, past this run's iterations={len(loss):,}")
    # the run may be longer than the checkpointed one (extending it): fill the prefix
    loss[:it] = arrays["loss"]
    n = min(len(arrays["crashes"]), len(crashes))
    old = arrays["crashes"]   # a checkpoint from before traffic has 3 columns, not 5
    crashes[:n, :old.shape[1]], epsilon[:n] = old[:n], arrays["epsilon"][:n]
    agent.load_state_dict({**config["agent_state"], **_sub(arrays, "agent.")})
    env.load_state_dict({**config["world_state"], **_sub(arrays, "world.")})
    episodes = [(float(r), int(n), int(e), bool(c)) for r, n, e, c in arrays["episodes"]]
    curve = [tuple(row) for row in arrays["curve"].tolist()]
    return it, arrays["obs"], arrays["ep_return"], arrays["ep_length"], episodes, curve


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
