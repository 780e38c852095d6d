"""The discretiser: from continuous sensor readings to one integer state of a Q-table.

The World gives each sensor's distance as a number; a table needs a row index. A
:class:`Discretiser` cuts each sensor's distance into a few bins (for example "closer than
3 m", "3-8 m", "farther") and numbers the combination of bins as one state, as
:class:`qavoid.qtable.QTable` uses it.
"""
import numpy as np

from qavoid import checks

#: Default bin edges in metres (shared by every sensor): 3 bins per sensor, [0, 3) "close",
#: [3, 8) "near", [8, max_range] "clear" (27, 243 and 2,187 states for 3, 5 and 7 sensors).
#: Edges (2, 5, 10) make 4**7 = 16,384 states, too many to learn to drive in
#: 100,000 steps: under reward "progress" QTable-5 drove 2.9 km net with them, 14.8 km with
#: these (chapter 07).
DEFAULT_EDGES_M = (3.0, 8.0)

#: State indices are int64: a discretiser with more states than this cannot number them.
MAX_STATES = np.iinfo(np.int64).max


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
            a wall), so ``n_states = prod(len(edges_i) + 1) * 2 ** (k - 1)``: 3^7 * 2 = 4,374
            for 7 sensors, the default edges and k = 2. (Binning every old reading as the new
            would give 3^14, about 4.8 million states: too many for a table to fill.)
        closing_m: the fall in metres per step that sets a history digit (default 1.2 m: a
            wall ahead of the car at 10 m/s closes by 1.0 m per 0.1 s step, an oncoming
            car at 3-8 m/s by 1.3-1.8 m).
    """

    def __init__(self, n_sensors, edges_m=DEFAULT_EDGES_M, max_range=30.0, history=1, closing_m=1.2):
        self.n_sensors = checks.integer("n_sensors", n_sensors, 1)
        self.max_range = checks.positive("max_range", max_range)
        self.history = checks.integer("history", history, 1)
        self.closing_m = checks.positive("closing_m", closing_m)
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
        n_states = 2 ** (self.history - 1)
        for edges in self.edges_m:  # Python ints: they cannot overflow
            n_states *= len(edges) + 1
        if n_states > MAX_STATES:
            raise ValueError(f"edges_m give {n_states:,} states ({self.n_sensors} sensors), more than the "
                             f"{MAX_STATES:,} int64 state indices can number; use fewer sensors or edges")
        self.n_bins = np.array([len(e) + 1 for e in self.edges_m], dtype=np.int64)
        self.n_states = n_states
        # Compare in observation units (distance / max_range); pad with +inf (never reached)
        # so sensors with fewer edges share one (n_sensors, max_edges) table.
        width = max(len(e) for e in self.edges_m)
        self._edges = np.full((self.n_sensors, width), np.inf)
        for i, edges in enumerate(self.edges_m):
            self._edges[i, :len(edges)] = np.asarray(edges) / self.max_range
        # place value of each digit: sensor 0 is the most significant
        self._radix = np.concatenate([np.cumprod(self.n_bins[::-1])[::-1][1:], [1]]).astype(np.int64)
        self._recent = {}  # the last few single observations' states, by their bytes (see __call__)

    def bins(self, obs):
        """Bin index per sensor: obs ``(..., obs_dim)`` float -> ``(..., n_sensors)`` int64."""
        readings = np.asarray(obs)[..., :self.n_sensors]
        return (readings[..., :, None] >= self._edges).sum(axis=-1)

    def __call__(self, obs):
        """State index: obs ``(obs_dim,)`` -> int, or a batch ``(N, obs_dim)`` -> ``(N,)`` int64.

        The states of the last few single observations (``(obs_dim,)`` or ``(1, obs_dim)``) are
        kept by the observation's dtype and bytes: one car's training asks for each observation
        three times (to act on it, then as the ``obs`` and the ``next_obs`` of two transitions),
        and the bytes are the whole input, so a kept state is the one computing gives.
        """
        obs = np.asarray(obs)
        key = None
        if obs.ndim == 1 or obs.ndim == 2 and obs.shape[0] == 1:
            key = (obs.dtype.str, obs.shape[-1], obs.tobytes())
            state = self._recent.get(key)
            if state is not None:
                return state if obs.ndim == 1 else np.array([state], dtype=np.int64)
        need = self.n_sensors * self.history
        if obs.ndim not in (1, 2) or obs.shape[-1] < need or obs.dtype.kind not in "fiu":
            raise ValueError(f"obs must be a number array of shape (obs_dim,) or (N, obs_dim) with obs_dim >= "
                             f"{need}, got dtype {obs.dtype} with shape {obs.shape}")
        readings = obs[..., :need]
        # NaN compares False with every edge and would silently become bin 0
        if obs.dtype.kind == "f" and not np.isfinite(readings).all():
            raise ValueError(f"obs must hold finite sensor readings, got {readings!r}")
        states = self.bins(readings) @ self._radix
        if self.history > 1:
            frames = readings.reshape(obs.shape[:-1] + (self.history, self.n_sensors))
            fell = (frames[..., 1:, :] - frames[..., :-1, :]) * self.max_range > self.closing_m
            digits = fell.any(axis=-1).astype(np.int64)            # (..., history - 1)
            states = states * 2 ** (self.history - 1) + digits @ (2 ** np.arange(self.history - 2, -1, -1))
        if key is not None:
            if len(self._recent) >= 4:
                self._recent.clear()   # safe beside another thread; the newest is what comes next
            self._recent[key] = int(states.flat[0]) if obs.ndim == 2 else int(states)
        return int(states) if obs.ndim == 1 else states

    def describe(self, state):
        """Human-readable bins of a state, e.g. ``"<3 | 3-8 | >=8"`` (one field per sensor;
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
