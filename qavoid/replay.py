"""Experience replay: a fixed-size ring of transitions, sampled uniformly for minibatch updates.

Algorithm 2 of the paper learns from minibatches of past transitions
``(obs, action, reward, next_obs, terminated)`` instead of only the latest one: samples
drawn from a large buffer are far less correlated than consecutive steps, and each
transition is reused many times. The buffer is five preallocated numpy arrays used as a
ring (as in Spinning Up): ``ptr`` is the next slot to write; once ``capacity`` transitions
are stored, each new one overwrites the oldest. Memory is fixed at construction.

Example::

    from qavoid.replay import ReplayBuffer
    buf = ReplayBuffer(capacity=50_000, obs_dim=7, seed=0)
    buf.add(obs, action, reward, next_obs, terminated)   # one transition (obs: (7,))
    batch = buf.sample(100)                               # a Batch of fresh arrays
    batch.obs.shape, batch.action.shape                   # (100, 7), (100,)
"""

from typing import NamedTuple

import numpy as np

from qavoid import checks, generator_state

_FIELDS = ("obs", "action", "reward", "next_obs", "terminated")
#: The keys of ReplayBuffer.state_dict() beside the sampler's ``rng.*`` entries: the five arrays and
#: the ring's position.
STATE_KEYS = _FIELDS + ("ptr", "size")


class Batch(NamedTuple):
    """A minibatch of transitions (fresh arrays, safe to modify)."""

    obs: np.ndarray         # (B, obs_dim) float32
    action: np.ndarray      # (B,) int64
    reward: np.ndarray      # (B,) float32
    next_obs: np.ndarray    # (B, obs_dim) float32
    terminated: np.ndarray  # (B,) float32, 1.0 if the episode ended at next_obs (no bootstrap)


class ReplayBuffer:
    """A ring buffer of ``capacity`` transitions with uniform sampling with replacement.

    Parameters
    ----------
    capacity : int
        Maximum number of stored transitions (the paper's "buffer size", 10,000 or 50,000).
    obs_dim : int
        Length of an observation vector.
    seed : int, numpy.random.Generator or None
        Seeds ``np.random.default_rng`` used by ``sample``.
    n_actions : int or None
        When given, actions must be in ``0..n_actions-1``; otherwise any integer >= 0.

    Attributes
    ----------
    obs, next_obs : (capacity, obs_dim) float32
    action : (capacity,) int64
    reward : (capacity,) float32
    terminated : (capacity,) float32 (0.0 or 1.0, so that ``1 - terminated`` masks the
        bootstrap term of the TD target directly)
    ptr : int, the slot the next transition goes to;  ``len(buf)``: number stored.

    Only the first ``len(buf)`` rows in ring order are meaningful; ``sample`` reads
    nothing else. Store ``terminated`` (a true end of the episode), not ``truncated``: a
    time-limit cut still bootstraps.
    """

    def __init__(self, capacity, obs_dim, seed=None, n_actions=None):
        self.capacity = checks.integer("capacity", capacity, 1)
        self.obs_dim = checks.integer("obs_dim", obs_dim, 1)
        # the number of actions, when known: a stored or loaded action must be below it
        self.n_actions = None if n_actions is None else checks.integer("n_actions", n_actions, 1)
        self.obs = np.zeros((self.capacity, self.obs_dim), np.float32)
        self.next_obs = np.zeros((self.capacity, self.obs_dim), np.float32)
        self.action = np.zeros(self.capacity, np.int64)
        self.reward = np.zeros(self.capacity, np.float32)
        self.terminated = np.zeros(self.capacity, np.float32)
        self.ptr = 0
        self.size = 0
        self.rng = np.random.default_rng(seed)

    def __len__(self):
        return self.size

    @property
    def nbytes(self):
        """Bytes held by the five storage arrays (fixed after construction)."""
        return sum(a.nbytes for a in (self.obs, self.next_obs, self.action, self.reward,
                                      self.terminated))

    def __repr__(self):
        return (f"ReplayBuffer(capacity={self.capacity}, obs_dim={self.obs_dim}, "
                f"size={self.size}, nbytes={self.nbytes})")

    def add(self, obs, action, reward, next_obs, terminated):
        """Store one transition, overwriting the oldest when full.

        obs, next_obs : (obs_dim,) array-like; action : int; reward : float;
        terminated : bool.
        """
        obs = checks.observation("obs", obs, self.obs_dim, dtype=np.float32)
        next_obs = checks.observation("next_obs", next_obs, self.obs_dim, dtype=np.float32)
        if not (type(action) is int and 0 <= action and (self.n_actions is None or action < self.n_actions)):
            action = self._action(action)
        if not (type(reward) is float and -_F32_MAX <= reward <= _F32_MAX):  # False for NaN and inf too
            reward = checks.number("reward", reward, -_F32_MAX, _F32_MAX)
        if type(terminated) is not bool:
            terminated = checks.boolean("terminated", terminated)
        i = self.ptr
        self.obs[i] = obs
        self.action[i] = action
        self.reward[i] = reward
        self.next_obs[i] = next_obs
        self.terminated[i] = terminated
        self.ptr = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def add_batch(self, obs, action, reward, next_obs, terminated, check=True):
        """Store B transitions at once; the same result as B calls to ``add`` in order.

        obs, next_obs : (B, obs_dim); action : (B,) ints; reward, terminated : (B,).
        If B exceeds ``capacity`` only the newest ``capacity`` transitions are kept.
        ``check=False`` stores the arrays without checking them: for arrays of the right
        shapes and finite values by construction (a World's, as ``train`` passes them).
        """
        if check:
            obs, action, reward, next_obs, terminated = self._checked_batch(obs, action, reward, next_obs,
                                                                            terminated)
        B = len(obs)
        if B == 1:                               # one car's transition: plain indexing
            i = self.ptr
            self.obs[i], self.action[i], self.reward[i] = obs[0], action[0], reward[0]
            self.next_obs[i], self.terminated[i] = next_obs[0], terminated[0]
            self.ptr = (i + 1) % self.capacity
            self.size = min(self.size + 1, self.capacity)
            return
        if B == 0:
            return
        start = max(0, B - self.capacity)        # older ones would be overwritten anyway
        idx = (self.ptr + np.arange(start, B)) % self.capacity
        self.obs[idx] = obs[start:]
        self.action[idx] = action[start:]
        self.reward[idx] = reward[start:]
        self.next_obs[idx] = next_obs[start:]
        self.terminated[idx] = terminated[start:]
        self.ptr = (self.ptr + B) % self.capacity
        self.size = min(self.size + B, self.capacity)

    def _checked_batch(self, obs, action, reward, next_obs, terminated):
        """add_batch's arrays, checked (shapes, dtypes, finite values, actions in range)."""
        obs = checks.observation("obs", obs, self.obs_dim, batch=True, dtype=np.float32)
        next_obs = checks.observation("next_obs", next_obs, self.obs_dim, batch=True, dtype=np.float32)
        action, reward = np.asarray(action), checks.stored_numbers("reward", reward, np.float32)
        terminated = np.asarray(terminated)
        if next_obs.shape != obs.shape:
            raise ValueError(f"obs and next_obs must have the same shape (B, {self.obs_dim}), got "
                             f"{obs.shape} and {next_obs.shape}")
        B = obs.shape[0]
        for name, a in (("action", action), ("reward", reward), ("terminated", terminated)):
            if a.shape != (B,):
                raise ValueError(f"{name} must have shape ({B},) to match obs, got {a.shape}")
        if action.dtype.kind not in "iu":
            raise TypeError(f"action must hold integers, got dtype {action.dtype}")
        checks.integers("action", action, low=0, high=None if self.n_actions is None else self.n_actions - 1)
        terminated = checks.flags("terminated", terminated)
        return obs, action, reward, next_obs, terminated

    def sample(self, batch_size):
        """Draw ``batch_size`` stored transitions uniformly, with replacement.

        Returns a :class:`Batch` of new arrays: obs (B, obs_dim) float32, action (B,)
        int64, reward (B,) float32, next_obs (B, obs_dim) float32, terminated (B,) float32.
        """
        batch_size = checks.integer("batch_size", batch_size, 1)
        if self.size == 0:
            raise ValueError("cannot sample from an empty ReplayBuffer: add transitions first")
        idx = self.rng.integers(0, self.size, size=batch_size)
        return Batch(self.obs[idx], self.action[idx], self.reward[idx],
                     self.next_obs[idx], self.terminated[idx])


    # ---- state --------------------------------------------------------------------------
    def state_dict(self):
        """The stored transitions in slot order and the ring's position, as a plain dict (copies).

        ``{"obs": (size, obs_dim) float32, "action", "reward", "next_obs", "terminated": (size, ...),
        "ptr": int, "size": int}`` and the sampling generator's state as flat ``"rng.*"``
        entries (strings; see :mod:`qavoid.generator_state`): ``np.savez(path, **state)`` saves
        it, ``np.load(path, allow_pickle=False)`` reads it back. Only the ``size`` filled slots
        are included: an empty 50,000-slot buffer costs nothing to save.
        """
        state = {name: getattr(self, name)[:self.size].copy() for name in _FIELDS}
        state.update(ptr=self.ptr, size=self.size, **generator_state.flatten(self.rng))
        return state

    def check_state(self, state, n_actions=None):
        """The checked values of a :meth:`state_dict` for this buffer; raises before anything changes.

        Refuses unknown keys, arrays of the wrong shape or kind, numbers that do not fit the
        float32 storage, actions that are not integers in ``0..n_actions-1`` (``n_actions``, or
        the buffer's own, or any integer >= 0), ``terminated`` other than 0 / 1, a ring position
        that does not follow from the size, and a generator state that is not one of numpy's
        (:func:`qavoid.generator_state.restore`). ``state`` may be what ``np.load`` read back of it.
        """
        state = checks.state_keys("ReplayBuffer state", state, STATE_KEYS, exact=True, generators=("rng",))
        size = checks.integer("state['size']", _scalar(state["size"]), 0, self.capacity)
        ptr = checks.integer("state['ptr']", _scalar(state["ptr"]), 0, self.capacity - 1)
        if size < self.capacity and ptr != size % self.capacity:
            raise ValueError(f"state['ptr'] must be size={size} while the buffer is not full, got {ptr}")
        n_actions = self.n_actions if n_actions is None else n_actions
        values = {"ptr": ptr, "size": size, "rng": generator_state.restore(state)}
        for name in ("obs", "next_obs", "reward"):
            values[name] = checks.stored_numbers(f"state[{name!r}]", state[name], np.float32,
                                                 (size,) + getattr(self, name).shape[1:])
        values["action"] = checks.integers("state['action']", state["action"], (size,), 0,
                                           None if n_actions is None else n_actions - 1)
        values["terminated"] = checks.flags("state['terminated']", state["terminated"], (size,))
        return values

    def load_state_dict(self, state):
        """Restore what :meth:`state_dict` returned (this buffer's capacity and obs_dim).

        All or nothing: the whole state is checked (:meth:`check_state`) before anything is
        assigned, so a refused state leaves the buffer as it was. ``rng`` becomes the state's
        generator (a new one, of the bit generator class the state names).
        """
        self.assign_state(self.check_state(state))

    def assign_state(self, values):
        """Put the values :meth:`check_state` returned into the buffer (no checks: they were made)."""
        size = values["size"]
        for name in _FIELDS:
            getattr(self, name)[:size] = values[name]
        self.rng = values["rng"]
        self.ptr, self.size = values["ptr"], size

    def _action(self, action):
        """One action as an int >= 0 (below ``n_actions`` when the buffer knows it)."""
        if self.n_actions is not None:
            return checks.action("action", action, self.n_actions)
        if isinstance(action, np.ndarray) and action.shape == () and action.dtype.kind in "iu":
            action = action[()]
        if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)):
            raise TypeError(f"action must be an int, got {action!r} ({type(action).__name__}; accepted: "
                            f"integers >= 0)")
        if action < 0:
            raise ValueError(f"action must be an int >= 0, got {action!r}")
        return int(action)


_F32_MAX = float(np.finfo(np.float32).max)  # the largest reward the float32 storage holds


def _scalar(value):
    """A 0-d array (as read back from an .npz file) as its number; anything else unchanged."""
    return value[()] if isinstance(value, np.ndarray) and value.shape == () else value
