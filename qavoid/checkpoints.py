"""Training checkpoints: the agent, the World and the loop's state in one .npz, and back.

A checkpoint is one .npz built from plain state: the agent's state_dict under "agent.*",
the World's under "world.*", the loop's arrays, and in its config what they belong to (the
agent's kind, sizes and hyperparameters, the World's layout, sensors and options). Restoring
refuses, naming what differs, a checkpoint of another set-up.
"""
import json
import os

import numpy as np

from qavoid.actions import COLLISION_NAMES
from qavoid.history import CurvePoint, Episode, LoopState
from qavoid.io import load_npz, save_npz, split_state

#: the checkpoint file's format version (3: the agent's generators as flat rng.* entries, as the World's)
FORMAT_VERSION = 3


def write_checkpoint(path, loop, agent, env, log_every):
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
    save_npz(path, "checkpoint", FORMAT_VERSION, arrays, config)


def restore_checkpoint(path, agent, env, iterations, log_every):
    """The loop's state of a checkpoint, with ``agent`` and ``env`` restored from it (checked first)."""
    arrays, config = load_npz(path, "checkpoint", FORMAT_VERSION)
    where = f"checkpoint {os.fspath(path)!r}"
    _same(where, "World", config["world"], _world_config(env))
    _same(where, "agent", config["agent"], {"kind": agent.kind, **agent.config_dict()})
    it = int(config["iteration"])
    if config["log_every"] != log_every:
        raise ValueError(f"{where} was written with log_every={config['log_every']}, this run has {log_every}")
    if it > iterations:
        raise ValueError(f"{where} is at iteration {it:,}, past this run's iterations={iterations:,}")
    loop = LoopState(it=it, obs=arrays["obs"], ep_return=arrays["ep_return"], ep_length=arrays["ep_length"],
                 loss=np.full(iterations, np.nan), crashes=None, epsilon=None)
    n_windows = -(-iterations // log_every)
    loop.crashes = np.zeros((n_windows, len(COLLISION_NAMES)), dtype=np.int64)
    loop.epsilon = np.full(n_windows, np.nan)
    # the run may be longer than the checkpointed one (extending it): fill the prefix
    loop.loss[:it] = arrays["loss"]
    n = min(len(arrays["crashes"]), n_windows)
    loop.crashes[:n], loop.epsilon[:n] = arrays["crashes"][:n], arrays["epsilon"][:n]
    before = agent.state_dict()
    agent.load_state_dict({**config["agent_state"], **_sub(arrays, "agent.")})
    try:
        env.load_state_dict({**config["world_state"], **_sub(arrays, "world.")})
    except Exception:
        agent.load_state_dict(before)      # all or nothing: a refused World leaves the agent as it was
        raise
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
