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

import operator
from typing import NamedTuple

import numpy as np

from qavoid import checks

_FIELDS = ("obs", "action", "reward", "next_obs", "terminated")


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

    def __init__(self, capacity, obs_dim, seed=None):
        self.capacity = checks.integer("capacity", capacity, 1)
        self.obs_dim = checks.integer("obs_dim", obs_dim, 1)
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
        obs = checks.observation("obs", obs, self.obs_dim)
        next_obs = checks.observation("next_obs", next_obs, self.obs_dim)
        try:
            action = operator.index(action)
        except TypeError:
            raise TypeError(f"action must be an int, got {action!r}") from None
        if not (type(reward) is float and reward - reward == 0.0):  # x - x is 0 unless x is inf or nan
            reward = checks.number("reward", reward)
        i = self.ptr
        self.obs[i] = obs
        self.action[i] = action
        self.reward[i] = reward
        self.next_obs[i] = next_obs
        self.terminated[i] = bool(terminated)
        self.ptr = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def add_batch(self, obs, action, reward, next_obs, terminated):
        """Store B transitions at once; the same result as B calls to ``add`` in order.

        obs, next_obs : (B, obs_dim); action : (B,) ints; reward, terminated : (B,).
        If B exceeds ``capacity`` only the newest ``capacity`` transitions are kept.
        """
        obs = checks.observation("obs", obs, self.obs_dim, batch=True)
        next_obs = checks.observation("next_obs", next_obs, self.obs_dim, batch=True)
        action, reward = np.asarray(action), checks.finite_numbers("reward", reward)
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
        if B == 0:
            return
        start = max(0, B - self.capacity)        # older ones would be overwritten anyway
        idx = (self.ptr + np.arange(start, B)) % self.capacity
        self.obs[idx] = obs[start:]
        self.action[idx] = action[start:]
        self.reward[idx] = reward[start:]
        self.next_obs[idx] = next_obs[start:]
        self.terminated[idx] = terminated[start:].astype(bool)
        self.ptr = (self.ptr + B) % self.capacity
        self.size = min(self.size + B, self.capacity)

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
        "ptr": int, "size": int, "rng": the sampling generator's state}``. Only the ``size``
        filled slots are included: an empty 50,000-slot buffer costs nothing to save.
        """
        state = {name: getattr(self, name)[:self.size].copy() for name in _FIELDS}
        state.update(ptr=self.ptr, size=self.size, rng=self.rng.bit_generator.state)
        return state

    def load_state_dict(self, state):
        """Restore what :meth:`state_dict` returned (this buffer's capacity and obs_dim)."""
        checks.state_keys("ReplayBuffer state", state, _FIELDS + ("ptr", "size", "rng"))
        size = checks.integer("state['size']", state["size"], 0, self.capacity)
        ptr = checks.integer("state['ptr']", state["ptr"], 0, self.capacity - 1)
        if size < self.capacity and ptr != size % self.capacity:
            raise ValueError(f"state['ptr'] must be size={size} while the buffer is not full, got {ptr}")
        values = {}
        for name in _FIELDS:
            stored = getattr(self, name)
            values[name] = checks.finite_numbers(f"state[{name!r}]", state[name], (size,) + stored.shape[1:])
        for name, value in values.items():
            getattr(self, name)[:size] = value
        self.rng.bit_generator.state = state["rng"]
        self.ptr, self.size = ptr, size
