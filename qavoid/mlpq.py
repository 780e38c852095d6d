"""Q-learning with an MLP, experience replay and minibatch updates (the paper's Algorithm 2).

Every transition the car makes goes into a replay buffer. Every ``train_every`` of them
(once ``learning_starts`` are stored) a minibatch is drawn and the network takes one
gradient step towards the one-step TD target, on the actions actually taken:

    td_target = reward_scale * r + gamma * (1 - terminated) * max_a' Q_target(s', a')
    loss      = mean over the batch of  L(Q(s, a) - td_target)      (L = Huber, squared or |.|)

``Q_target`` is a slowly updated copy of the network (hard copy every
``target_update_every`` learning steps, or Polyak averaging with ``tau``); with
``double_dqn`` the next action is chosen by the online network and valued by the target
network (van Hasselt et al. 2016), which curbs the overestimation of ``max``.

Rewards enter the network multiplied by ``reward_scale`` so that the TD errors fit the Huber
loss's quadratic zone; :meth:`MLPQ.q_values` divides it out again, so its values are in the
environment's reward units. The default, 1, suits rewards of about unit size (a bandit's 0 / 1);
the World's -500 / +5 need :data:`WORLD_REWARD_SCALE` = 0.01 (to -5 / +0.05), which
:meth:`MLPQ.for_world` sets.
"""
import dataclasses
from collections.abc import Mapping

import numpy as np

from qavoid import checks, generator_state
from qavoid.blas_threads import one_blas_thread
from qavoid.io import load_npz, save_npz, split_state
from qavoid.learning_step import LearningStep
from qavoid.mlpq_config import (DRIVER_FIELDS, GENERIC_REWARD_SCALE, TARGET_UPDATES,  # noqa: F401 (re-exported)
                                WORLD_REWARD_SCALE, MLPQConfig, driver_fields, mirror_tables)
from qavoid.mlp import LOSSES, MLP
from qavoid.optim import OPTIMIZERS
from qavoid.replay import STATE_KEYS as REPLAY_STATE_KEYS
from qavoid.replay import ReplayBuffer

__all__ = ["MLPQ", "MLPQConfig", "WORLD_REWARD_SCALE", "DRIVER_FIELDS", "TARGET_UPDATES", "driver_fields"]

class MLPQ:
    """Deep Q-learning agent: an :class:`~qavoid.mlp.MLP` from observations to one Q-value per action.

    ``MLPQ(obs_dim, n_actions, hidden=(256,), batch_size=100, buffer_size=50_000, **fields)``
    takes any :class:`MLPQConfig` field as a keyword, or a whole ``config=MLPQConfig(...)``
    (keywords given beside it override its fields).

    Attributes:
        online, target: the online and target :class:`~qavoid.mlp.MLP` (``obs_dim`` ->
            ``hidden`` -> ``n_actions``); ``target is online`` when ``target_update="none"``.
        replay: the :class:`~qavoid.replay.ReplayBuffer`.
        optimiser: the optimiser over ``online.params``.
        steps: transitions observed; updates: learning steps taken.
    """

    kind = "mlpq"
    format_version = 3  # 2: config and state_dict() in separate entries; 3: the generators as flat rng.* entries

    def __init__(self, obs_dim, n_actions, hidden=None, batch_size=None, buffer_size=None, *, config=None,
                 **fields):
        # hidden, batch_size, buffer_size (the paper's Table 1 knobs) may be given by position;
        # None keeps the config's value: (256,), 100, 50_000 by default
        named = {"hidden": hidden, "batch_size": batch_size, "buffer_size": buffer_size}
        fields.update({k: v for k, v in named.items() if v is not None})
        config = MLPQConfig(**fields) if config is None else dataclasses.replace(config, **fields)
        self.config = config
        self.obs_dim = checks.integer("obs_dim", obs_dim, 1)
        self.n_actions = checks.integer("n_actions", n_actions, 1)
        c = config
        # one seed, three independent streams: weights, replay sampling, exploration
        net_seed, replay_seed, act_seed = np.random.SeedSequence(c.seed).spawn(3)
        self.online = MLP((self.obs_dim, *c.hidden, self.n_actions), seed=np.random.default_rng(net_seed),
                          dtype=np.dtype(c.dtype).type)
        self.target = self.online if c.target_update == "none" else self.online.copy()
        # Speed: every parameter (and gradient) array is a view into one flat vector, so
        # the optimiser, the gradient clipping and the target update are one vectorised
        # operation each instead of one per array (numpy's per-call cost dominates at
        # these sizes). The maths is the same, element by element.
        self._flat_params, self._flat_grads = _flatten(self.online)
        self._target_flat = self._flat_params if self.target is self.online else _flatten(self.target)[0]
        self.replay = ReplayBuffer(c.buffer_size, self.obs_dim, seed=np.random.default_rng(replay_seed))
        self.rng = np.random.default_rng(act_seed)
        self.optimiser = OPTIMIZERS[c.optimiser]([self._flat_params], lr=c.lr)
        self.loss_fn = LOSSES[c.loss]
        self.steps = 0
        self.updates = 0
        self.mirror_tables = mirror_tables(self.obs_dim, self.n_actions, c.mirror)  # (order, swap) or None
        self._learning_step = None  # LearningStep's arrays, made at the first learning step

    @classmethod
    def for_world(cls, world, *, config=None, **fields):
        """The library's driver for ``world``: an MLPQ sized for it, with the recipe's settings.

        Without ``config``: :class:`MLPQConfig`'s defaults plus :func:`driver_fields` of the
        World's sensors: the World's reward scale :data:`WORLD_REWARD_SCALE` (0.01: the World
        pays -500 for a crash and +5 a step), :data:`DRIVER_FIELDS` (gamma 0.98, the step size
        falling to 0 over 100,000 transitions) and, for a fan of sensors symmetric about the
        heading (the presets), ``mirror`` (half of each minibatch seen in a mirror). ``fields``
        override any of them. With ``config``: that config as it is, but on the World's reward
        scale unless the caller chose one (``reward_scale`` as a keyword always wins, and so
        does a config whose ``reward_scale`` is not the generic default 1.0; ask for 1.0 with
        the keyword).
        """
        for name in ("obs_dim", "n_actions"):
            if not isinstance(getattr(world, name, None), (int, np.integer)):
                raise TypeError(f"world must be a World or BatchWorld (with int obs_dim and n_actions), got "
                                f"{type(world).__name__} {world!r:.80}")
        if config is not None and not isinstance(config, MLPQConfig):
            raise TypeError(f"config must be an MLPQConfig, got {type(config).__name__} {config!r:.80}")
        if config is None:
            return cls(world.obs_dim, world.n_actions, **{**driver_fields(world.sensor_angles), **fields})
        default_scale = config.reward_scale == GENERIC_REWARD_SCALE
        if "reward_scale" not in fields and default_scale:
            fields["reward_scale"] = WORLD_REWARD_SCALE
        return cls(world.obs_dim, world.n_actions, config=config, **fields)

    # ---- acting -------------------------------------------------------------------------
    @property
    def epsilon(self):
        """Current exploration rate: linear from epsilon_start to epsilon_end over epsilon_decay_steps."""
        c = self.config
        frac = min(1.0, self.steps / c.epsilon_decay_steps) if c.epsilon_decay_steps > 0 else 1.0
        return c.epsilon_start + frac * (c.epsilon_end - c.epsilon_start)

    def q_values(self, obs):
        """Q-values in reward units: obs ``(obs_dim,)`` -> ``(n_actions,)``, ``(B, obs_dim)`` -> ``(B, n_actions)``."""
        return self.online(obs) / self.config.reward_scale

    def act(self, obs, explore=True):
        """Epsilon-greedy action for one observation ``(obs_dim,)`` (``explore=False``: greedy)."""
        obs = checks.observation("obs", obs, self.obs_dim)
        if explore and self.rng.random() < self.epsilon:
            return int(self.rng.integers(self.n_actions))
        return int(np.argmax(self.online(obs)))

    @one_blas_thread  # small products: one BLAS thread is faster (qavoid.blas_threads)
    def act_batch(self, obs, explore=True, check=True):
        """Epsilon-greedy actions for a batch: obs ``(N, obs_dim)`` -> int64 ``(N,)``.

        ``check=False`` skips the check of ``obs``: for observations a World made (``train``
        passes its World's so).
        """
        if check:
            obs = checks.observation("obs", obs, self.obs_dim, batch=True)
        if explore and len(obs) == 1:   # one car: scalar draws, the same numbers as arrays of one, a third of the cost
            if self.rng.random() < self.epsilon:
                return np.array([self.rng.integers(self.n_actions)], dtype=np.int64)
            explore = False
        if not explore:
            return np.argmax(self.online(obs), axis=1).astype(np.int64)
        explore_mask = self.rng.random(len(obs)) < self.epsilon
        n_random = int(np.count_nonzero(explore_mask))
        if n_random == len(obs):      # every car explores: no need for the network's values
            return self.rng.integers(self.n_actions, size=n_random)
        actions = np.argmax(self.online(obs), axis=1).astype(np.int64)
        if n_random:
            actions[explore_mask] = self.rng.integers(self.n_actions, size=n_random)
        return actions

    # ---- learning -----------------------------------------------------------------------
    def observe(self, obs, action, reward, next_obs, terminated):
        """Store one transition; learn if one is due. Returns the minibatch loss, or None.

        ``terminated``: the episode really ended at ``next_obs`` (a crash), so its value is 0.
        Pass False for a time-limit truncation: the car could have gone on.
        ``obs``, ``next_obs``: finite ``(obs_dim,)``; ``action``: an int in 0..n_actions-1;
        ``reward``: a finite number. Anything else raises before it is stored.
        """
        action = checks.action("action", action, self.n_actions)
        self.replay.add(obs, action, reward, next_obs, terminated)
        self.steps += 1
        if self._learning_due(self.steps):
            return self.learn()
        return None

    @one_blas_thread  # small products: one BLAS thread is faster (qavoid.blas_threads)
    def observe_batch(self, obs, actions, rewards, next_obs, terminated, check=True):
        """Store N transitions (one per car) and take the learning steps they make due.

        Arrays as :meth:`~qavoid.replay.ReplayBuffer.add_batch`. Returns ``(N,)`` float64:
        the loss of the learning step due at each transition, NaN where none was due.
        All N are stored before the first of these steps (one ``add_batch`` instead of N
        ``add`` calls), so its minibatch may already hold the other cars' transitions.
        ``check=False`` skips the checks of the arrays: for transitions a World made and
        actions of this agent's ``act_batch`` (``train`` passes them so).
        """
        if check:
            actions = checks.actions("actions", actions, self.n_actions)
        n = len(actions)
        self.replay.add_batch(obs, actions, rewards, next_obs, terminated, check=check)
        losses = np.full(n, np.nan)
        for i, step in enumerate(range(self.steps + 1, self.steps + n + 1)):
            if self._learning_due(step):
                losses[i] = self.learn()
        self.steps += n
        return losses

    def _learning_due(self, step):
        c = self.config
        return step >= c.learning_starts and step % c.train_every == 0

    def td_target(self, reward, next_obs, terminated):
        """One-step TD targets (in network units): ``(B,)`` rewards, ``(B, obs_dim)``, ``(B,)`` -> ``(B,)``.

            td_target = reward_scale * r + gamma * (1 - terminated) * Q_target(s', a*)
            a* = argmax_a' Q_target(s', a')       (DQN)
            a* = argmax_a' Q_online(s', a')       (double DQN)
        """
        c = self.config
        # in the network's dtype (the replay stores float32): float64 networks compute in float64
        reward = np.asarray(reward, self.online.dtype)
        terminated = np.asarray(terminated, self.online.dtype)
        next_q = self.target(next_obs)                                   # (B, n_actions)
        if c.double_dqn:
            next_action = np.argmax(self.online(next_obs), axis=1)       # chosen by the online net
            next_value = next_q[np.arange(len(next_q)), next_action]     # valued by the target net
        else:
            next_value = next_q.max(axis=1)
        # no bootstrap past a crash: (1 - terminated) zeroes the future
        return c.reward_scale * reward + c.gamma * (1.0 - terminated) * next_value

    @one_blas_thread  # small products: one BLAS thread is faster (qavoid.blas_threads)
    def learn(self):
        """One minibatch gradient step of Algorithm 2; returns the loss (float).

        The step is the textbook one of chapter 4, line by line::

            batch = replay.sample(batch_size)
            td_target = self.td_target(batch.reward, batch.next_obs, batch.terminated)
            q = online.forward(batch.obs);  loss, dq_taken = loss_fn(q[rows, batch.action], td_target)
            dq = zeros_like(q);  dq[rows, batch.action] = dq_taken     # other actions: no gradient
            grads = online.backward(dq);  clip_grad_norm(grads, grad_clip);  optimiser.step(grads)

        then the target update. :class:`~qavoid.learning_step.LearningStep` computes it with
        preallocated arrays and the fewest numpy passes (same numbers to float32 rounding).
        """
        if self.replay.size == 0:
            raise ValueError("cannot sample from an empty ReplayBuffer: add transitions first")
        step = self._learning_step
        if step is None or step.batch_size != self.config.batch_size:
            step = self._learning_step = LearningStep(self, self.config.batch_size)
        loss = step.run()
        self.updates += 1
        self._update_target()
        return loss

    def _update_target(self):
        c = self.config
        if c.target_update == "hard":
            if self.updates % c.target_update_every == 0:
                np.copyto(self._target_flat, self._flat_params)          # target <- online
        elif c.target_update == "polyak":
            self._target_flat *= 1.0 - c.tau                             # target <- (1 - tau) target
            self._target_flat += c.tau * self._flat_params               #           + tau online

    # ---- state and saving ----------------------------------------------------------------
    def state_dict(self, include_replay=True):
        """Everything that changes while learning, as a flat plain dict (copies).

        ``"online.<i>"`` / ``"target.<i>"``: the networks' W and b arrays (no target entries
        with ``target_update="none"``); ``"optim.<key>"``: the optimiser's
        :meth:`~qavoid.optim.Optimizer.state_dict`; ``"replay.<key>"`` the replay buffer's
        (with ``include_replay``, its sampler's generator as ``"replay.rng.*"``); ``"steps"``,
        ``"updates"``: ints; ``"rng.*"``: the exploration generator's state as flat entries
        (strings; see :mod:`qavoid.generator_state`). Every value is an array, a number or a
        string: ``np.savez(path, **state)`` saves it, ``np.load(path, allow_pickle=False)``
        reads it back.
        """
        state = {f"online.{i}": p.copy() for i, p in enumerate(self.online.params)}
        if self.target is not self.online:
            state.update({f"target.{i}": p.copy() for i, p in enumerate(self.target.params)})
        state.update({f"optim.{k}": v for k, v in self.optimiser.state_dict().items()})
        if include_replay:
            state.update({f"replay.{k}": v for k, v in self.replay.state_dict().items()})
        state.update(steps=self.steps, updates=self.updates, **generator_state.flatten(self.rng))
        return state

    def check_state(self, state):
        """The checked values of a :meth:`state_dict` for this agent; raises before anything changes.

        Every key is known (``online.<i>``, ``target.<i>`` unless ``target_update="none"``,
        ``optim.*``, optionally all of ``replay.*``, ``steps``, ``updates``, the generator's
        ``rng.*``; anything else is refused, naming it); weights have this agent's shapes and
        are finite in the network's dtype (a NaN network acts as action 0 everywhere and would
        still score well on the paper's F1; 1e300 is ``inf`` in float32); the optimiser's and
        the buffer's parts pass their own ``check_state`` (replayed actions in
        ``0..n_actions-1``); the generator is one of numpy's
        (:func:`qavoid.generator_state.restore`). ``state`` may be what ``np.load`` read back
        of it (0-d arrays).
        """
        nets = [("online", self.online)] + ([("target", self.target)] if self.target is not self.online else [])
        weight_keys = [f"{prefix}.{i}" for prefix, net in nets for i in range(len(net.params))]
        optim_keys = [f"optim.{k}" for k in self.optimiser.state_keys()]
        replay_keys = [f"replay.{k}" for k in REPLAY_STATE_KEYS]
        if isinstance(state, Mapping) and ("replay.rng" in state or "replay.rng.bit_generator" in state):
            replay_keys += generator_state.entry_keys(state, "replay.rng")
        state = checks.state_keys("MLPQ state", state, ["steps", "updates"] + weight_keys + optim_keys,
                                  optional=replay_keys, exact=True, generators=("rng",))
        values = {"weights": {}}
        for prefix, net in nets:
            for i, p in enumerate(net.params):
                key = f"{prefix}.{i}"
                values["weights"][key] = checks.stored_numbers(f"weights {key!r}", state[key],
                                                               p.dtype, p.shape)
        for key in ("steps", "updates"):
            value = state[key]
            values[key] = checks.integer(f"state[{key!r}]", value[()] if isinstance(value, np.ndarray) else value, 0)
        values["optim"] = self.optimiser.check_state(_sub(state, "optim."))
        replay = _sub(state, "replay.")
        if replay:
            generator_state.restore(state, "replay.rng")  # its errors name the key as this state has it
        values["replay"] = self.replay.check_state(replay, n_actions=self.n_actions) if replay else None
        values["rng"] = generator_state.restore(state)
        return values

    def load_state_dict(self, state):
        """Restore what :meth:`state_dict` returned; without ``"replay.*"`` keys the buffer is kept.

        All or nothing: the whole state is checked (:meth:`check_state`) before anything is
        assigned, so a refused state leaves the agent, its networks, optimiser and buffer as
        they were. ``rng`` (and ``replay.rng``, with ``"replay.*"`` keys) becomes the state's
        generator (a new one, of the bit generator class the state names).
        """
        values = self.check_state(state)
        self.optimiser.assign_state(values["optim"])
        if values["replay"] is not None:
            self.replay.assign_state(values["replay"])
        nets = [("online", self.online)] + ([("target", self.target)] if self.target is not self.online else [])
        for prefix, net in nets:
            net.load_params([values["weights"][f"{prefix}.{i}"] for i in range(len(net.params))])
        self.steps, self.updates = values["steps"], values["updates"]
        self.rng = values["rng"]

    def config_dict(self):
        """What it takes to build this agent again (JSON-able): sizes and the config."""
        return {"obs_dim": self.obs_dim, "n_actions": self.n_actions, "config": self.config.to_dict()}

    @classmethod
    def from_config_dict(cls, meta):
        """A fresh agent from :meth:`config_dict` (``ValueError`` if it is incomplete)."""
        try:
            return cls(meta["obs_dim"], meta["n_actions"], config=MLPQConfig(**meta["config"]))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"incomplete mlpq config: {exc!r}") from exc

    def save(self, path, include_replay=False):
        """Write the config and :meth:`state_dict` to ``path`` (.npz, atomic).

        ``include_replay=True`` also stores the replay buffer, so that training resumed from
        the file continues exactly (a model file for acting does not need it).
        """
        arrays, meta = split_state(self.state_dict(include_replay))
        save_npz(path, self.kind, self.format_version, arrays, {"agent": self.config_dict(), "state": meta})

    @classmethod
    def load(cls, path):
        """A new MLPQ from a file written by :meth:`save` (``ValueError`` on a bad file)."""
        arrays, meta = load_npz(path, cls.kind, cls.format_version)
        try:
            agent = cls.from_config_dict(meta["agent"])
            agent.load_state_dict({**meta["state"], **arrays})
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"file {str(path)!r}: {exc}") from exc
        return agent


def _sub(state, prefix):
    """The entries of ``state`` under ``prefix``, with the prefix taken off their keys."""
    return {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}

def _flatten(net):
    """Make ``net.params`` and ``net.grads`` views into one flat vector each; returns the two vectors.

    ``W1, b1, W2, ...`` keep their shapes and values; ``flat_params[k]`` and the views share
    memory, so an in-place update of one is an update of the other. Call it before an
    optimiser is built on the params.
    """
    flat_params = np.concatenate([p.ravel() for p in net.params])
    flat_grads = np.zeros_like(flat_params)
    params, grads, offset = [], [], 0
    for p in net.params:
        params.append(flat_params[offset:offset + p.size].reshape(p.shape))
        grads.append(flat_grads[offset:offset + p.size].reshape(p.shape))
        offset += p.size
    net.params, net.grads = params, grads
    return flat_params, flat_grads
