"""Tabular Q-learning (the paper's Algorithm 1) and the discretiser from sensor readings to states.

The Q-table is a ``(n_states, n_actions)`` array; one transition updates one entry:

    td_target = r + gamma * max_a' Q[s', a'] * (1 - terminated)
    td_error  = td_target - Q[s, a]
    Q[s, a]  += alpha * td_error

Sutton & Barto (2018), eq. 6.8. The paper's equation 1, ``Q(S,A) = R + gamma max Q(S',A')``,
is this update with ``alpha = 1``; its Algorithm 1 uses a learning rate of 0.1.

The World gives continuous sensor readings, so a :class:`Discretiser` first cuts each
sensor's distance into a few bins (for example "closer than 2 m", "2-5 m", "5-10 m",
"farther") and numbers the combination of bins as one state.
"""
import numpy as np

from qavoid.io import load_npz, require_array, save_npz

ACTION_NAMES = ("FORWARD", "REVERSE", "LEFT", "RIGHT")  # the paper's order (qavoid.world.Action)

#: Default bin edges in metres (shared by every sensor): 4 bins per sensor,
#: [0, 2) "about to hit", [2, 5) "close", [5, 10) "near", [10, max_range] "clear".
DEFAULT_EDGES_M = (2.0, 5.0, 10.0)


class Discretiser:
    """Maps sensor readings to one integer state: distance bins per sensor, mixed-radix numbered.

    Sensor ``i`` reading ``d_i`` metres falls in bin ``b_i = #{edges_i <= d_i}``, so edges
    ``(2, 5, 10)`` make 4 bins: ``[0, 2)``, ``[2, 5)``, ``[5, 10)``, ``[10, max_range]``. The
    state is the mixed-radix number with digits ``b_0 b_1 ... b_{k-1}`` (sensor 0 most
    significant, as :func:`numpy.ravel_multi_index` in C order), so
    ``n_states = prod(len(edges_i) + 1)``.

    Args:
        n_sensors: number of sensors (the first ``n_sensors`` entries of an observation).
        edges_m: bin edges in metres, increasing, inside ``(0, max_range)``: one sequence
            shared by every sensor, or one sequence per sensor.
        max_range: the sensors' range in metres; observations hold ``distance / max_range``.
        history: readings stacked in an observation (the World's ``obs_history``), newest
            first. With ``history = k > 1`` the state gets one more binary digit per older
            reading: 1 when some sensor's reading fell by more than ``closing_m`` from that
            reading to the next newer one (something closing in faster than the car drives at
            a wall), so ``n_states = prod(len(edges_i) + 1) * 2 ** (k - 1)``: 4^7 * 2 = 32,768
            for 7 sensors, the default edges and k = 2. (Binning every old reading as the new
            would give 4^14, about 2.7e8 states: too many for a table.)
        closing_m: the fall in metres per step that sets a history digit (default 1.2 m: a
            wall ahead of the car at 10 m/s closes by 1.0 m per 0.1 s step, an oncoming
            car at 3-8 m/s by 1.3-1.8 m).
    """

    def __init__(self, n_sensors, edges_m=DEFAULT_EDGES_M, max_range=30.0, history=1, closing_m=1.2):
        if int(n_sensors) < 1:
            raise ValueError(f"n_sensors must be >= 1, got {n_sensors!r}")
        self.n_sensors = int(n_sensors)
        self.max_range = float(max_range)
        if len(edges_m) > 0 and np.ndim(edges_m[0]) == 0:
            edges_m = [edges_m] * self.n_sensors  # one list shared by all sensors
        if len(edges_m) != self.n_sensors:
            raise ValueError(f"edges_m has {len(edges_m)} lists of edges, expected one per sensor "
                             f"({self.n_sensors}) or a single shared list")
        self.edges_m = [tuple(float(e) for e in edges) for edges in edges_m]
        for i, edges in enumerate(self.edges_m):
            if len(edges) == 0 or np.any(np.diff(edges) <= 0) or edges[0] <= 0 or edges[-1] >= self.max_range:
                raise ValueError(f"edges_m for sensor {i} must be increasing metres in (0, {self.max_range:g}), "
                                 f"got {edges}")
        if isinstance(history, bool) or not isinstance(history, (int, np.integer)) or history < 1:
            raise ValueError(f"history must be an integer >= 1, got {history!r}")
        if not float(closing_m) > 0:
            raise ValueError(f"closing_m must be a positive number of metres, got {closing_m!r}")
        self.history, self.closing_m = int(history), float(closing_m)
        self.n_bins = np.array([len(e) + 1 for e in self.edges_m], dtype=np.int64)
        self.n_states = int(np.prod(self.n_bins)) * 2 ** (self.history - 1)
        # Compare in observation units (distance / max_range); pad with +inf (never reached)
        # so sensors with fewer edges share one (n_sensors, max_edges) table.
        width = max(len(e) for e in self.edges_m)
        self._edges = np.full((self.n_sensors, width), np.inf)
        for i, edges in enumerate(self.edges_m):
            self._edges[i, :len(edges)] = np.asarray(edges) / self.max_range
        # place value of each digit: sensor 0 is the most significant
        self._radix = np.concatenate([np.cumprod(self.n_bins[::-1])[::-1][1:], [1]]).astype(np.int64)

    def bins(self, obs):
        """Bin index per sensor: obs ``(..., obs_dim)`` float -> ``(..., n_sensors)`` int64."""
        readings = np.asarray(obs)[..., :self.n_sensors]
        return (readings[..., :, None] >= self._edges).sum(axis=-1)

    def __call__(self, obs):
        """State index: obs ``(obs_dim,)`` -> int, or a batch ``(N, obs_dim)`` -> ``(N,)`` int64."""
        obs = np.asarray(obs)
        need = self.n_sensors * self.history
        if obs.ndim not in (1, 2) or obs.shape[-1] < need:
            raise ValueError(f"obs must have shape (obs_dim,) or (N, obs_dim) with obs_dim >= "
                             f"{need}, got shape {obs.shape}")
        states = self.bins(obs) @ self._radix
        if self.history > 1:
            frames = obs[..., :need].reshape(obs.shape[:-1] + (self.history, self.n_sensors))
            fell = (frames[..., 1:, :] - frames[..., :-1, :]) * self.max_range > self.closing_m
            digits = fell.any(axis=-1).astype(np.int64)            # (..., history - 1)
            states = states * 2 ** (self.history - 1) + digits @ (2 ** np.arange(self.history - 2, -1, -1))
        return int(states) if obs.ndim == 1 else states

    def describe(self, state):
        """Human-readable bins of a state, e.g. ``"<2 | 2-5 | >=10"`` (one field per sensor;
        with history, then ``"closing"`` or ``"-"`` per older reading)."""
        state, closing = divmod(int(state), 2 ** (self.history - 1))
        digits = np.unravel_index(state, tuple(self.n_bins))
        fields = []
        for edges, b in zip(self.edges_m, digits):
            if b == 0:
                fields.append(f"<{edges[0]:g}")
            elif b == len(edges):
                fields.append(f">={edges[-1]:g}")
            else:
                fields.append(f"{edges[b - 1]:g}-{edges[b]:g}")
        for j in range(self.history - 2, -1, -1):
            fields.append("closing" if closing >> j & 1 else "-")
        return " | ".join(fields)


class QTable:
    """Tabular Q-learning agent with epsilon-greedy exploration (the paper's Algorithm 1).

    Args:
        n_states, n_actions: table size; ``q`` is ``(n_states, n_actions)`` float64, zeros.
        alpha: learning rate (the paper: 0.1).
        gamma: discount factor in [0, 1].
        epsilon: exploration rate at the start.
        epsilon_end: exploration rate after ``epsilon_decay_steps`` updates (linear decay);
            ``None`` keeps ``epsilon`` constant.
        epsilon_decay_steps: number of updates over which epsilon falls linearly to
            ``epsilon_end``.
        seed: seed of the ``numpy.random.Generator`` used for exploration and tie-breaking.
        discretiser: a :class:`Discretiser`; when given, :meth:`act` and :meth:`observe`
            take World observations instead of state indices (see :meth:`for_world`).

    ``act`` picks a random action with probability epsilon, otherwise a greedy one; ties
    among greedy actions (all of a fresh table) are broken uniformly at random, so an
    untrained agent does not always pick action 0.
    """

    kind = "qtable"
    format_version = 1

    def __init__(self, n_states, n_actions=4, alpha=0.1, gamma=0.9, epsilon=1.0, epsilon_end=0.05,
                 epsilon_decay_steps=20_000, seed=None, discretiser=None):
        if int(n_states) < 1 or int(n_actions) < 1:
            raise ValueError(f"n_states and n_actions must be >= 1, got {n_states!r}, {n_actions!r}")
        for name, value in (("alpha", alpha), ("gamma", gamma), ("epsilon", epsilon)):
            if not 0.0 <= float(value) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value!r}")
        if discretiser is not None and discretiser.n_states != int(n_states):
            raise ValueError(f"discretiser has {discretiser.n_states} states but n_states={n_states}")
        self.n_states, self.n_actions = int(n_states), int(n_actions)
        self.alpha, self.gamma = float(alpha), float(gamma)
        self.epsilon_start = float(epsilon)
        self.epsilon_end = float(epsilon if epsilon_end is None else epsilon_end)
        self.epsilon_decay_steps = int(epsilon_decay_steps)
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.discretiser = discretiser
        self.q = np.zeros((self.n_states, self.n_actions), dtype=np.float64)
        self.visits = np.zeros(self.n_states, dtype=np.int64)  # updates made from each state
        self.steps = 0  # number of updates so far; drives the epsilon schedule

    @classmethod
    def for_world(cls, world, bins=DEFAULT_EDGES_M, **kwargs):
        """A QTable over ``world``'s sensors, discretised by ``bins`` (edges in metres).

        ``bins`` is one increasing sequence of edges shared by all sensors, or one per sensor;
        ``kwargs`` go to :class:`QTable`. With the World's ``obs_history`` k > 1 the discretiser
        adds a "closing in" digit per older reading (see :class:`Discretiser`).
        """
        n_sensors = len(world.sensor_angles)
        discretiser = Discretiser(n_sensors, bins, max_range=world.max_range,
                                  history=getattr(world, "obs_history", 1))
        return cls(discretiser.n_states, world.n_actions, discretiser=discretiser, **kwargs)

    # ---- the learning rule -------------------------------------------------------------
    def update(self, state, action, reward, next_state, terminated):
        """One Q-learning update of ``q[state, action]``; returns the TD error (float).

            td_target = reward + gamma * max_a' q[next_state, a'] * (1 - terminated)
            td_error  = td_target - q[state, action]
            q[state, action] += alpha * td_error

        ``terminated`` means the episode ended in ``next_state`` (a crash): nothing follows
        it, so there is no bootstrap. (A time-limit truncation is not a termination.)
        """
        s, a, s_next = self._state(state), self._action(action), self._state(next_state)
        td_target = float(reward) + self.gamma * self.q[s_next].max() * (1.0 - float(bool(terminated)))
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
        """State index of one observation (the observation itself without a discretiser)."""
        return obs if self.discretiser is None else self.discretiser(obs)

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

    # ---- saving ------------------------------------------------------------------------
    def config(self):
        """Hyperparameters as a JSON-able dict (what :meth:`save` stores)."""
        d = self.discretiser
        return {
            "n_states": self.n_states, "n_actions": self.n_actions, "alpha": self.alpha, "gamma": self.gamma,
            "epsilon": self.epsilon_start, "epsilon_end": self.epsilon_end,
            "epsilon_decay_steps": self.epsilon_decay_steps, "seed": self.seed, "steps": self.steps,
            "discretiser": None if d is None else {"n_sensors": d.n_sensors, "edges_m": d.edges_m,
                                                   "max_range": d.max_range, "history": d.history,
                                                   "closing_m": d.closing_m},
            "rng_state": self.rng.bit_generator.state,
        }

    def save(self, path):
        """Write the table, hyperparameters, discretiser and RNG state to ``path`` (.npz, atomic)."""
        save_npz(path, self.kind, self.format_version, {"q": self.q, "visits": self.visits}, self.config())

    @classmethod
    def load(cls, path):
        """A new QTable from a file written by :meth:`save` (``ValueError`` on a bad file)."""
        arrays, config = load_npz(path, cls.kind, cls.format_version)
        try:
            d = config["discretiser"]
            # files saved before obs_history have no history: one reading
            discretiser = None if d is None else Discretiser(d["n_sensors"], d["edges_m"], d["max_range"],
                                                             history=d.get("history", 1),
                                                             closing_m=d.get("closing_m", 1.2))
            agent = cls(config["n_states"], config["n_actions"], alpha=config["alpha"], gamma=config["gamma"],
                        epsilon=config["epsilon"], epsilon_end=config["epsilon_end"],
                        epsilon_decay_steps=config["epsilon_decay_steps"], seed=config["seed"],
                        discretiser=discretiser)
            agent.steps = int(config["steps"])
            agent.rng.bit_generator.state = config["rng_state"]
        except (KeyError, TypeError) as exc:
            raise ValueError(f"file {str(path)!r} has an incomplete qtable config: {exc!r}") from exc
        agent.q[...] = require_array(arrays, "q", agent.q.shape, path, dtype=np.float64)
        agent.visits[...] = require_array(arrays, "visits", agent.visits.shape, path, dtype=np.int64)
        return agent

    # ---- argument checks ---------------------------------------------------------------
    def _state(self, state):
        if isinstance(state, (bool, np.bool_)) or not isinstance(state, (int, np.integer)):
            raise TypeError(f"state must be an int (got {type(state).__name__} {state!r}); "
                            "pass World observations through a QTable made with QTable.for_world")
        if not 0 <= state < self.n_states:
            raise IndexError(f"state {state} is out of range: valid states are 0..{self.n_states - 1}")
        return int(state)

    def _action(self, action):
        if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)):
            raise TypeError(f"action must be an int, got {type(action).__name__} {action!r}")
        if not 0 <= action < self.n_actions:
            raise IndexError(f"action {action} is out of range: valid actions are 0..{self.n_actions - 1}")
        return int(action)
