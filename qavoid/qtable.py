"""Tabular Q-learning (the paper's Algorithm 1) on discretised sensor readings.

The Q-table is a ``(n_states, n_actions)`` array; one transition updates one entry:

    td_target = r + gamma * max_a' Q[s', a'] * (1 - terminated)
    td_error  = td_target - Q[s, a]
    Q[s, a]  += alpha * td_error

Sutton & Barto (2018), eq. 6.8. The paper's equation 1, ``Q(S,A) = R + gamma max Q(S',A')``,
is this update with ``alpha = 1``; its Algorithm 1 uses a learning rate of 0.1.

The World gives continuous sensor readings, so a :class:`~qavoid.discretiser.Discretiser`
(:mod:`qavoid.discretiser`, importable from here too) first cuts each sensor's distance into a
few bins (for example "closer than 3 m", "3-8 m", "farther") and numbers the combination of
bins as one state.
"""
import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from qavoid import checks, generator_state
from qavoid.actions import Action
from qavoid.discretiser import DEFAULT_EDGES_M, MAX_STATES, Discretiser
from qavoid.io import load_npz, save_npz, split_state

ACTION_NAMES = tuple(a.name for a in Action)  # the paper's order


def _field(default, help_text):
    """A dataclass field carrying its one-line description (``QTableConfig.help()`` reads it)."""
    return field(default=default, metadata={"help": help_text})


@dataclass
class QTableConfig:
    """Hyperparameters of :class:`QTable`, one per field; ``QTableConfig.help()`` lists them.

    The table's size is not here: it follows from the World (``QTable.for_world``) or is
    given as ``n_states``, ``n_actions``.
    """

    alpha: float = _field(0.1, "Learning rate of the TD update (paper, Algorithm 1: 0.1).")
    gamma: float = _field(0.9, "Discount factor in [0, 1].")
    epsilon: float = _field(1.0, "Exploration rate at the first update.")
    epsilon_end: float = _field(
        0.05, "Exploration rate after epsilon_decay_steps updates (None: keep epsilon constant).")
    epsilon_decay_steps: int = _field(20_000, "Updates over which epsilon falls linearly to epsilon_end.")
    bins: tuple = _field(DEFAULT_EDGES_M, "Distance bin edges in metres shared by every sensor "
                                          "(QTable.for_world).")
    seed: int = _field(None, "Seed of exploration and tie-breaking (None: fresh randomness).")

    def __post_init__(self):
        for name in ("alpha", "gamma", "epsilon"):
            setattr(self, name, checks.fraction(name, getattr(self, name)))
        if self.epsilon_end is not None:
            self.epsilon_end = checks.fraction("epsilon_end", self.epsilon_end)
        self.epsilon_decay_steps = checks.integer("epsilon_decay_steps", self.epsilon_decay_steps, 0)
        self.seed = checks.seed("seed", self.seed)

    @classmethod
    def help(cls):
        """``{field name: one-line description}`` for every hyperparameter."""
        return {f.name: f.metadata["help"] for f in dataclasses.fields(cls)}

    def to_dict(self):
        """The fields as a JSON-able dict."""
        d = dataclasses.asdict(self)
        d["bins"] = [list(b) if np.ndim(b) else b for b in self.bins]
        return d


class QTable:
    """Tabular Q-learning agent with epsilon-greedy exploration (the paper's Algorithm 1).

    Args:
        n_states, n_actions: table size; ``q`` is ``(n_states, n_actions)`` float64, zeros.
        discretiser: a :class:`Discretiser`; when given, :meth:`act` and :meth:`observe`
            take World observations instead of state indices (see :meth:`for_world`).
        config: a :class:`QTableConfig`; ``**fields`` are its fields by keyword (``alpha``
            the learning rate, ``gamma``, ``epsilon`` falling linearly to ``epsilon_end``
            over ``epsilon_decay_steps`` updates, ``seed`` of the exploration and
            tie-breaking generator), overriding ``config``'s.

    ``act`` picks a random action with probability epsilon, otherwise a greedy one; ties
    among greedy actions (all of a fresh table) are broken uniformly at random, so an
    untrained agent does not always pick action 0.
    """

    kind = "qtable"
    format_version = 3  # 2: config and state_dict() in separate entries; 3: the generator as flat rng.* entries

    def __init__(self, n_states, n_actions=4, discretiser=None, *, config=None, **fields):
        # every hyperparameter is a QTableConfig field: by keyword, or a whole config=
        config = QTableConfig(**fields) if config is None else dataclasses.replace(config, **fields)
        self.config = config
        self.n_states = checks.integer("n_states", n_states, 1)
        self.n_actions = checks.integer("n_actions", n_actions, 1)
        if discretiser is not None and discretiser.n_states != self.n_states:
            raise ValueError(f"discretiser has {discretiser.n_states} states but n_states={n_states}")
        self.alpha, self.gamma = config.alpha, config.gamma
        self.epsilon_start = config.epsilon
        self.epsilon_end = config.epsilon if config.epsilon_end is None else config.epsilon_end
        self.epsilon_decay_steps = config.epsilon_decay_steps
        self.seed = config.seed
        self.rng = np.random.default_rng(config.seed)
        self.discretiser = discretiser
        self.q = np.zeros((self.n_states, self.n_actions), dtype=np.float64)
        self.visits = np.zeros(self.n_states, dtype=np.int64)  # updates made from each state
        self.steps = 0  # number of updates so far; drives the epsilon schedule

    @classmethod
    def for_world(cls, world, bins=None, *, config=None, **fields):
        """A QTable over ``world``'s sensors, discretised by ``bins`` (edges in metres).

        ``bins`` is one increasing sequence of edges shared by all sensors, or one per sensor
        (default: the config's, :data:`DEFAULT_EDGES_M`); ``config`` and ``fields`` as for
        :class:`QTable`. Only the newest sensor readings are binned; with the World's
        ``obs_history`` k > 1 the discretiser adds a "closing in" digit per older reading (see
        :class:`Discretiser`).
        """
        if bins is not None:
            fields["bins"] = bins
        config = QTableConfig(**fields) if config is None else dataclasses.replace(config, **fields)
        discretiser = Discretiser(len(world.sensor_angles), config.bins, max_range=world.max_range,
                                  history=getattr(world, "obs_history", 1))
        return cls(discretiser.n_states, world.n_actions, discretiser=discretiser, config=config)

    # ---- the learning rule -------------------------------------------------------------
    def update(self, state, action, reward, next_state, terminated):
        """One Q-learning update of ``q[state, action]``; returns the TD error (float).

            td_target = reward + gamma * max_a' q[next_state, a'] * (1 - terminated)
            td_error  = td_target - q[state, action]
            q[state, action] += alpha * td_error

        ``terminated`` means the episode ended in ``next_state`` (a crash): nothing follows
        it, so there is no bootstrap. (A time-limit truncation is not a termination.)
        """
        s, a, s_next = self._state(state), checks.action("action", action, self.n_actions), self._state(next_state)
        reward = reward if type(reward) is float and math.isfinite(reward) else checks.number("reward", reward)
        if type(terminated) is not bool:
            terminated = checks.boolean("terminated", terminated)  # "no" is not False
        td_target = reward + self.gamma * self.q[s_next].max() * (1.0 - float(terminated))
        td_error = td_target - self.q[s, a]
        self.q[s, a] += self.alpha * td_error
        self.visits[s] += 1
        self.steps += 1
        return float(td_error)

    @property
    def epsilon(self):
        """Current exploration rate: linear from ``epsilon_start`` to ``epsilon_end``."""
        if self.epsilon_decay_steps <= 0:
            return self.epsilon_end
        frac = min(1.0, self.steps / self.epsilon_decay_steps)
        return self.epsilon_start + frac * (self.epsilon_end - self.epsilon_start)

    # ---- acting on states --------------------------------------------------------------
    def greedy(self, state):
        """A greedy action in ``state``, ties broken uniformly at random (int)."""
        row = self.q[self._state(state)]
        best = np.flatnonzero(row == row.max())
        return int(best[0] if len(best) == 1 else self.rng.choice(best))

    def act_state(self, state, explore=True):
        """Epsilon-greedy action for a state index (int)."""
        state = self._state(state)
        if explore and self.rng.random() < self.epsilon:
            return int(self.rng.integers(self.n_actions))
        return self.greedy(state)

    # ---- the agent protocol (observations) ---------------------------------------------
    def act(self, obs, explore=True):
        """Epsilon-greedy action for one observation (a World obs, or a state index without a discretiser)."""
        return self.act_state(self.state_of(obs), explore)

    def act_batch(self, obs, explore=True):
        """Epsilon-greedy actions for a batch: obs ``(N, obs_dim)`` (or states ``(N,)``) -> int64 ``(N,)``."""
        states = self.states_of(obs)
        if len(states) == 1:
            # one car (a World's training): the same draws as below, as Python numbers
            row = self.q[states[0]].tolist()
            best, keys = max(row), self.rng.random(len(row)).tolist()
            action = max(range(len(row)), key=lambda a: keys[a] * (row[a] == best))  # the first largest
            if explore and self.rng.random() < self.epsilon:
                action = int(self.rng.integers(self.n_actions))
            return np.array([action], dtype=np.int64)
        rows = self.q[states]
        is_best = rows == rows.max(axis=1, keepdims=True)
        # uniform tie-breaking: the largest random key among the maximal entries wins
        actions = np.argmax(self.rng.random(rows.shape) * is_best, axis=1)
        if explore:
            explore_mask = self.rng.random(len(states)) < self.epsilon
            actions[explore_mask] = self.rng.integers(self.n_actions, size=int(explore_mask.sum()))
        return actions.astype(np.int64)

    def observe(self, obs, action, reward, next_obs, terminated):
        """Learn from one transition given as observations; returns the TD error."""
        return self.update(self.state_of(obs), action, reward, self.state_of(next_obs), terminated)

    def state_of(self, obs):
        """State index of one observation ``(obs_dim,)`` (the observation itself without a discretiser)."""
        if self.discretiser is None:
            return obs
        if np.ndim(obs) != 1:
            raise ValueError(f"obs must be one observation of shape (obs_dim,), got shape {np.shape(obs)}; "
                             "use act_batch for a batch")
        return self.discretiser(obs)

    def states_of(self, obs):
        """State indices ``(N,)`` int64 of a batch of observations."""
        if self.discretiser is None:
            states = np.asarray(obs, dtype=np.int64)
            if states.ndim != 1 or states.size and (states.min() < 0 or states.max() >= self.n_states):
                raise ValueError(f"states must be a 1-D array of ints in [0, {self.n_states}), got {obs!r}")
            return states
        return self.discretiser(np.asarray(obs).reshape(-1, np.shape(obs)[-1]))

    # ---- views -------------------------------------------------------------------------
    def policy_text(self, states=None, top=None):
        """The greedy policy as text, one line per state: bins (or index) -> best action, its Q, visits.

        ``states`` selects the states to list; by default the visited states, most visited
        first, at most ``top`` of them.
        """
        if states is None:
            visited = np.flatnonzero(self.visits)
            states = visited[np.argsort(-self.visits[visited], kind="stable")][:top]
        names = ACTION_NAMES if self.n_actions == len(ACTION_NAMES) else [str(a) for a in range(self.n_actions)]
        labels = [self.discretiser.describe(s) if self.discretiser is not None else f"state {s}" for s in states]
        width = max((len(label) for label in labels), default=0)
        lines = []
        for s, label in zip(states, labels):
            a = int(np.argmax(self.q[s]))
            lines.append(f"{label:<{width}} -> {names[a]:<7} (Q = {self.q[s, a]:8.2f}, {self.visits[s]:,} visits)")
        return "\n".join(lines)

    # ---- state and saving ----------------------------------------------------------------
    def state_dict(self):
        """Everything that changes while learning, as a plain dict (copies).

        ``{"q": (n_states, n_actions) float64, "visits": (n_states,) int64, "steps": int}`` and
        the exploration generator's state as flat ``"rng.*"`` entries (``"rng.bit_generator"``,
        ``"rng.state.state"``, ...: strings; see :mod:`qavoid.generator_state`), so that
        ``np.savez(path, **state)`` saves it and ``np.load(path, allow_pickle=False)`` reads it back.
        """
        return {"q": self.q.copy(), "visits": self.visits.copy(), "steps": self.steps,
                **generator_state.flatten(self.rng)}

    def check_state(self, state):
        """The checked values of a :meth:`state_dict` for this agent; raises before anything changes.

        Refuses unknown keys, a ``q`` that is not finite float64 of this table's shape, ``visits``
        that are not integers >= 0 of shape ``(n_states,)``, a ``steps`` that is not their sum
        (each update counts one visit and one step) and a generator state that is not one of
        numpy's (:func:`qavoid.generator_state.restore`), naming the key. ``state`` may be what
        ``np.load`` read back of it (0-d arrays).
        """
        state = checks.state_keys("QTable state", state, ("q", "visits", "steps"), exact=True, generators=("rng",))
        q = checks.stored_numbers("state['q']", state["q"], self.q.dtype, self.q.shape)
        steps = state["steps"]
        steps = checks.integer("state['steps']", steps[()] if isinstance(steps, np.ndarray) else steps, 0, MAX_STATES)
        visits = checks.integers("state['visits']", state["visits"], self.visits.shape, 0, steps)
        # each entry is at most steps: an int64 sum is exact unless steps * n_states could pass 2**63
        total = int(visits.sum()) if steps * visits.size < 2**62 else int(visits.sum(dtype=object))
        if steps != total:
            raise ValueError(f"state['steps'] must equal the sum of state['visits'] (every update visits one "
                             f"state), got steps={steps} and visits summing to {total}")
        rng = generator_state.restore(state)
        return {"q": q, "visits": visits, "steps": steps, "rng": rng}

    def load_state_dict(self, state):
        """Restore what :meth:`state_dict` returned into this agent (shapes must match).

        All or nothing: the whole state is checked (:meth:`check_state`) before anything is
        assigned, so a refused state leaves the agent as it was. ``rng`` becomes the state's
        generator (a new one, of the bit generator class the state names).
        """
        values = self.check_state(state)
        self.q[...], self.visits[...], self.steps = values["q"], values["visits"], values["steps"]
        self.rng = values["rng"]

    def config_dict(self):
        """What it takes to build this agent again (JSON-able): table size, config, discretiser."""
        d = self.discretiser
        return {"n_states": self.n_states, "n_actions": self.n_actions, "config": self.config.to_dict(),
                "discretiser": None if d is None else {"n_sensors": d.n_sensors, "edges_m": d.edges_m,
                                                       "max_range": d.max_range,
                                                       "history": d.history, "closing_m": d.closing_m}}

    @classmethod
    def from_config_dict(cls, meta):
        """A fresh agent from :meth:`config_dict` (``ValueError`` if it is incomplete)."""
        try:
            d = meta["discretiser"]
            # files saved before obs_history have no history: one reading
            discretiser = None if d is None else Discretiser(d["n_sensors"], d["edges_m"], d["max_range"],
                                                             history=d.get("history", 1),
                                                             closing_m=d.get("closing_m", 1.2))
            return cls(meta["n_states"], meta["n_actions"], discretiser=discretiser,
                       config=QTableConfig(**meta["config"]))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"incomplete qtable config: {exc!r}") from exc

    def save(self, path):
        """Write the config and :meth:`state_dict` to ``path`` (.npz, atomic)."""
        arrays, meta = split_state(self.state_dict())
        save_npz(path, self.kind, self.format_version, arrays, {"agent": self.config_dict(), "state": meta})

    @classmethod
    def load(cls, path):
        """A new QTable from a file written by :meth:`save` (``ValueError`` on a bad file)."""
        arrays, meta = load_npz(path, cls.kind, cls.format_version)
        try:
            agent = cls.from_config_dict(meta["agent"])
            agent.load_state_dict({**meta["state"], **arrays})
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"file {str(path)!r}: {exc}") from exc
        return agent

    # ---- argument checks ---------------------------------------------------------------
    def _state(self, state):
        if isinstance(state, (bool, np.bool_)) or not isinstance(state, (int, np.integer)):
            raise TypeError(f"state must be an int (got {type(state).__name__} {state!r}); "
                            "pass World observations through a QTable made with QTable.for_world")
        if not 0 <= state < self.n_states:
            raise ValueError(f"state must be in 0..{self.n_states - 1}, got {state}")
        return int(state)

