"""ReplayBuffer: ring order, add_batch == repeated add, uniform seeded sampling, fixed memory."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qavoid.replay import Batch, ReplayBuffer

FIELDS = ("obs", "action", "reward", "next_obs", "terminated")


def transition(i, obs_dim=3):
    """A transition whose every field encodes its index i, so its origin is recognisable."""
    return (np.full(obs_dim, i, np.float32), i, float(i) + 0.5,
            np.full(obs_dim, i + 1, np.float32), i % 3 == 0)


def transitions(start, stop, obs_dim=3):
    idx = np.arange(start, stop)
    return (np.repeat(idx[:, None], obs_dim, 1).astype(np.float32), idx, idx + 0.5,
            np.repeat(idx[:, None] + 1, obs_dim, 1).astype(np.float32), idx % 3 == 0)


def stored_actions(buf):
    """The stored transitions' indices, oldest first (reads the ring from ptr when full)."""
    order = np.arange(len(buf)) if len(buf) < buf.capacity else \
        (buf.ptr + np.arange(buf.capacity)) % buf.capacity
    return buf.action[order].tolist()


def test_len_grows_then_stays_at_capacity():
    buf = ReplayBuffer(4, 3)
    lengths = []
    for i in range(7):
        buf.add(*transition(i))
        lengths.append(len(buf))
    assert lengths == [1, 2, 3, 4, 4, 4, 4]


def test_after_capacity_plus_k_adds_the_oldest_k_are_gone():
    capacity, k = 5, 3
    buf = ReplayBuffer(capacity, 3)
    for i in range(capacity + k):
        buf.add(*transition(i))
    assert stored_actions(buf) == list(range(k, capacity + k))
    assert buf.action.tolist() == [5, 6, 7, 3, 4]     # slot i holds the newest with i = n mod 5
    np.testing.assert_array_equal(buf.obs[0], [5, 5, 5])
    np.testing.assert_array_equal(buf.next_obs[0], [6, 6, 6])
    assert buf.reward[0] == 5.5 and buf.terminated[0] == 0.0 and buf.terminated[1] == 1.0


@settings(max_examples=60, deadline=None)
@given(capacity=st.integers(1, 12),
       chunks=st.lists(st.integers(0, 30), min_size=1, max_size=6),
       single_first=st.integers(0, 5))
def test_add_batch_is_equivalent_to_repeated_add(capacity, chunks, single_first):
    one, many = ReplayBuffer(capacity, 3), ReplayBuffer(capacity, 3)
    n = 0
    for i in range(single_first):                 # start the ring at an arbitrary ptr
        one.add(*transition(i))
        many.add(*transition(i))
    n = single_first
    for B in chunks:
        for i in range(n, n + B):
            one.add(*transition(i))
        many.add_batch(*transitions(n, n + B))
        n += B
        assert (len(one), one.ptr) == (len(many), many.ptr)
        for name in FIELDS:
            np.testing.assert_array_equal(getattr(one, name), getattr(many, name))


@settings(max_examples=30, deadline=None)
@given(capacity=st.integers(1, 12), chunks=st.lists(st.integers(0, 4), min_size=1, max_size=12))
def test_add_batch_without_checks_stores_what_repeated_add_stores(capacity, chunks):
    one, unchecked = ReplayBuffer(capacity, 3), ReplayBuffer(capacity, 3)
    n = 0
    for B in chunks:
        for i in range(n, n + B):
            one.add(*transition(i))
        obs, action, reward, next_obs, terminated = transitions(n, n + B)
        unchecked.add_batch(np.asarray(obs, np.float32), np.asarray(action, np.int64), np.asarray(reward),
                            np.asarray(next_obs, np.float32), np.asarray(terminated, bool), check=False)
        n += B
        assert (len(one), one.ptr) == (len(unchecked), unchecked.ptr)
        for name in FIELDS:
            np.testing.assert_array_equal(getattr(one, name), getattr(unchecked, name))


def test_add_batch_larger_than_capacity_keeps_the_newest():
    buf = ReplayBuffer(4, 3)
    buf.add(*transition(100))
    buf.add_batch(*transitions(0, 10))
    assert len(buf) == 4 and stored_actions(buf) == [6, 7, 8, 9]


def test_sample_is_uniform_over_stored_transitions():
    buf = ReplayBuffer(10, 2, seed=0)
    buf.add_batch(*transitions(0, 10, obs_dim=2))
    n = 100_000
    counts = np.bincount(buf.sample(n).action, minlength=10)
    expected = n / 10
    chi2 = float(np.sum((counts - expected) ** 2 / expected))
    assert chi2 < 27.9       # the 99.9 % quantile of chi-square with 9 degrees of freedom
    assert counts.min() > 0.95 * expected and counts.max() < 1.05 * expected


def test_sample_draws_only_stored_transitions_with_replacement():
    buf = ReplayBuffer(100, 3, seed=1)
    for i in range(3):
        buf.add(*transition(i))
    batch = buf.sample(50)                       # more than stored: needs replacement
    assert set(batch.action.tolist()) == {0, 1, 2}
    # the fields of one sampled row belong to the same transition
    np.testing.assert_array_equal(batch.obs[:, 0], batch.action)
    np.testing.assert_array_equal(batch.next_obs[:, 0], batch.action + 1)
    np.testing.assert_array_equal(batch.reward, batch.action + 0.5)
    np.testing.assert_array_equal(batch.terminated, batch.action % 3 == 0)


def test_sample_returns_a_batch_of_the_documented_shapes_and_dtypes():
    buf = ReplayBuffer(20, 7, seed=0)
    buf.add_batch(*transitions(0, 20, obs_dim=7))
    batch = buf.sample(16)
    assert isinstance(batch, Batch) and batch._fields == FIELDS
    assert batch.obs.shape == batch.next_obs.shape == (16, 7)
    assert batch.action.shape == batch.reward.shape == batch.terminated.shape == (16,)
    assert (batch.obs.dtype, batch.action.dtype, batch.reward.dtype, batch.terminated.dtype) \
        == (np.float32, np.int64, np.float32, np.float32)
    batch.obs[:] = -1.0                          # a copy: the buffer is untouched
    assert buf.obs.min() >= 0.0


def test_same_seed_gives_the_same_samples_and_different_seeds_differ():
    def draws(seed):
        buf = ReplayBuffer(50, 2, seed=seed)
        buf.add_batch(*transitions(0, 50, obs_dim=2))
        return [buf.sample(32).action.tolist() for _ in range(3)]

    assert draws(7) == draws(7)
    assert draws(7) != draws(8)


def test_memory_is_fixed_at_construction():
    capacity, obs_dim = 1000, 7
    buf = ReplayBuffer(capacity, obs_dim)
    expected = capacity * (2 * obs_dim * 4 + 8 + 4 + 4)   # obs, next_obs f32; i64; f32; f32
    arrays = [id(getattr(buf, name)) for name in FIELDS]
    assert buf.nbytes == expected
    for start in range(0, 5000, 250):
        buf.add_batch(*transitions(start, start + 250, obs_dim))
        buf.add(*transition(start, obs_dim))
    assert buf.nbytes == expected
    assert [id(getattr(buf, name)) for name in FIELDS] == arrays


def test_bad_arguments_raise_errors_naming_them():
    with pytest.raises(ValueError, match="capacity must be an integer >= 1, got 0"):
        ReplayBuffer(0, 3)
    with pytest.raises(ValueError, match="obs_dim must be an integer >= 1, got float 2.5"):
        ReplayBuffer(10, 2.5)
    buf = ReplayBuffer(10, 3)
    with pytest.raises(ValueError, match="cannot sample from an empty ReplayBuffer"):
        buf.sample(4)
    with pytest.raises(ValueError, match=r"obs must be a number array of shape \(3,\), got dtype float64 with shape \(4,\)"):
        buf.add(np.zeros(4), 0, 0.0, np.zeros(3), False)
    with pytest.raises(TypeError, match="action must be an int, got 1.5"):
        buf.add(np.zeros(3), 1.5, 0.0, np.zeros(3), False)
    with pytest.raises(ValueError, match=r"obs must be a number array of shape \(B, 3\)"):
        buf.add_batch(np.zeros((2, 4)), np.zeros(2, int), np.zeros(2), np.zeros((2, 4)),
                      np.zeros(2))
    with pytest.raises(ValueError, match=r"reward must have shape \(2,\) to match obs, got \(3,\)"):
        buf.add_batch(np.zeros((2, 3)), np.zeros(2, int), np.zeros(3), np.zeros((2, 3)),
                      np.zeros(2))
    with pytest.raises(TypeError, match="action must hold integers, got dtype float64"):
        buf.add_batch(np.zeros((2, 3)), np.zeros(2), np.zeros(2), np.zeros((2, 3)), np.zeros(2))
    buf.add(np.zeros(3), 0, 0.0, np.zeros(3), False)
    with pytest.raises(ValueError, match="batch_size must be an integer >= 1, got 0"):
        buf.sample(0)
    assert len(buf) == 1                          # rejected adds stored nothing
