"""State that round-trips in every reachable state, and loads that are all or nothing.

Property tests (hypothesis) over seeds, configurations and step counts: for QTable, MLPQ,
ReplayBuffer and every optimiser, ``fresh.load_state_dict(x.state_dict())`` makes ``fresh``
equal to ``x`` (also through a saved file), and the two then behave the same. Every refused
load leaves the object exactly as it was: its ``state_dict`` before and after are compared.
"""
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qavoid.io import split_state
from qavoid.mlpq import MLPQ
from qavoid.optim import OPTIMIZERS
from qavoid.qtable import Discretiser, QTable
from qavoid.replay import ReplayBuffer

FAST = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def assert_same_state(a, b, where="state"):
    """Two state dicts hold the same keys, and equal values of the same dtype (nested dicts too)."""
    assert sorted(a) == sorted(b), where
    for key in a:
        x, y = a[key], b[key]
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            x, y = np.asarray(x), np.asarray(y)
            assert x.dtype == y.dtype and x.shape == y.shape, f"{where}[{key!r}]"
            np.testing.assert_array_equal(x, y, err_msg=f"{where}[{key!r}]")
        elif isinstance(x, dict):
            assert isinstance(y, dict), f"{where}[{key!r}]"
            assert_same_state(x, y, f"{where}[{key!r}]")
        else:
            assert x == y and type(x) is type(y), f"{where}[{key!r}]: {x!r} != {y!r}"


def through_json(state):
    """The state as a file carries it: arrays as arrays, the rest through JSON (as save() writes it)."""
    arrays, meta = split_state(state)
    return {**json.loads(json.dumps(meta)), **{k: v.copy() for k, v in arrays.items()}}


def transitions(rng, n, obs_dim, n_actions=4):
    """``n`` random transitions, as a World could give them (observations in [0, 1], crashes)."""
    for _ in range(n):
        yield (rng.random(obs_dim).astype(np.float32), int(rng.integers(n_actions)),
               float(rng.choice([5.0, -500.0, 0.25])), rng.random(obs_dim).astype(np.float32),
               bool(rng.random() < 0.1))


# ---- round trips ---------------------------------------------------------------------------
@FAST
@given(seed=st.integers(0, 2**32 - 1), capacity=st.integers(1, 40), adds=st.integers(0, 100),
       batched=st.booleans())
def test_a_replay_buffer_loads_its_own_state_at_any_fill_and_then_samples_the_same(seed, capacity, adds, batched):
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(capacity, 3, seed=seed)
    data = list(transitions(rng, adds, 3))
    if batched and data:
        buf.add_batch(*(np.array(column) for column in zip(*data)))
    for t in ([] if batched else data):
        buf.add(*t)
    original = buf.state_dict()
    for state in (buf.state_dict(), through_json(buf.state_dict())):
        fresh = ReplayBuffer(capacity, 3, seed=seed + 1)
        fresh.load_state_dict(state)
        assert_same_state(buf.state_dict(), fresh.state_dict())
        if len(buf):
            a, b = buf.sample(7), fresh.sample(7)
            for x, y in zip(a, b):
                np.testing.assert_array_equal(x, y)
            buf.load_state_dict(original)  # back to before the draw, for the next state


@FAST
@given(seed=st.integers(0, 2**32 - 1), name=st.sampled_from(sorted(OPTIMIZERS)), steps=st.integers(0, 12),
       dtype=st.sampled_from([np.float32, np.float64]))
def test_an_optimiser_loads_its_own_state_after_any_number_of_steps_and_then_steps_the_same(seed, name, steps, dtype):
    rng = np.random.default_rng(seed)
    params = [rng.normal(size=(3, 2)).astype(dtype), rng.normal(size=2).astype(dtype)]
    twins = [[p.copy() for p in params] for _ in range(2)]
    opt = OPTIMIZERS[name](twins[0], lr=0.01)
    for _ in range(steps):
        opt.step([rng.normal(size=p.shape).astype(dtype) for p in params])
    np.copyto(twins[1][0], twins[0][0]), np.copyto(twins[1][1], twins[0][1])
    for state in (opt.state_dict(), through_json(opt.state_dict())):
        fresh = OPTIMIZERS[name](twins[1], lr=0.01)
        fresh.load_state_dict(state)
        assert_same_state(opt.state_dict(), fresh.state_dict())
    grads = [rng.normal(size=p.shape).astype(dtype) for p in params]
    opt.step([g.copy() for g in grads])
    fresh.step([g.copy() for g in grads])
    for p, q in zip(*twins):
        np.testing.assert_array_equal(p, q)


@FAST
@given(seed=st.integers(0, 2**32 - 1), updates=st.integers(0, 300), history=st.integers(1, 3))
def test_a_qtable_loads_its_own_state_after_any_number_of_updates_and_then_acts_the_same(seed, updates, history):
    rng = np.random.default_rng(seed)
    d = Discretiser(3, (3.0, 8.0), history=history)
    agent = QTable(d.n_states, 4, discretiser=d, seed=seed, epsilon_decay_steps=100)
    for obs, a, r, nxt, term in transitions(rng, updates, 3 * history):
        agent.act(obs)
        agent.observe(obs, a, r, nxt, term)
    for state in (agent.state_dict(), through_json(agent.state_dict())):
        fresh = QTable(d.n_states, 4, discretiser=d, seed=seed + 1, epsilon_decay_steps=100)
        fresh.load_state_dict(state)
        assert_same_state(agent.state_dict(), fresh.state_dict())
    obs = rng.random((50, 3 * history))
    assert agent.act_batch(obs).tolist() == fresh.act_batch(obs).tolist()


mlpq_configs = st.fixed_dictionaries({
    "hidden": st.sampled_from([(4,), (8, 3)]),
    "optimiser": st.sampled_from(sorted(OPTIMIZERS)),
    "target_update": st.sampled_from(["hard", "polyak", "none"]),
    "double_dqn": st.booleans(),
    "dtype": st.sampled_from(["float32", "float64"]),
    "buffer_size": st.integers(5, 60),
    "batch_size": st.integers(1, 8),
    "learning_starts": st.integers(0, 20),
    "train_every": st.integers(1, 3),
    "target_update_every": st.integers(1, 10),
})


@FAST
@given(seed=st.integers(0, 2**32 - 1), config=mlpq_configs, steps=st.integers(0, 80), batched=st.booleans())
def test_an_mlpq_loads_its_own_state_in_any_reachable_state_and_then_learns_the_same(seed, config, steps, batched):
    rng = np.random.default_rng(seed)
    agent = MLPQ(3, 4, seed=seed, epsilon_decay_steps=50, **config)
    data = list(transitions(rng, steps, 3))
    if batched and data:
        for chunk in range(0, len(data), 4):
            agent.observe_batch(*(np.array(column) for column in zip(*data[chunk:chunk + 4])))
    for t in ([] if batched else data):
        agent.act(t[0])
        agent.observe(*t)
    for state in (agent.state_dict(), through_json(agent.state_dict())):
        fresh = MLPQ(3, 4, seed=seed + 1, epsilon_decay_steps=50, **config)
        fresh.load_state_dict(state)
        assert_same_state(agent.state_dict(), fresh.state_dict())
    for t in transitions(rng, 10, 3):
        assert agent.act(t[0]) == fresh.act(t[0])
        a, b = agent.observe(*t), fresh.observe(*t)
        assert (a is None and b is None) or a == b
    assert_same_state(agent.state_dict(), fresh.state_dict())


def test_an_mlpq_state_without_its_replay_keeps_the_buffer():
    agent, other = small_mlpq(seed=0), small_mlpq(seed=1)
    for t in transitions(np.random.default_rng(0), 30, 3):
        agent.observe(*t)
        other.observe(*t)
    kept = other.replay.state_dict()
    other.load_state_dict(agent.state_dict(include_replay=False))
    assert_same_state(kept, other.replay.state_dict())
    assert_same_state(agent.state_dict(include_replay=False), other.state_dict(include_replay=False))


# ---- refused loads leave the object as it was ---------------------------------------------
def small_mlpq(seed=0, **kw):
    return MLPQ(3, 4, hidden=(8,), batch_size=4, buffer_size=50, learning_starts=4, seed=seed, **kw)


# Each maker gives an object that has been used; ``variant`` changes what it went through, so
# that a load of variant 1's state into variant 0 changes every entry: a half-done load shows.
def used_mlpq(variant=0):
    agent = small_mlpq(seed=variant)
    for t in transitions(np.random.default_rng(1 + variant), 30 + variant, 3):
        agent.observe(*t)
    return agent


def used_buffer(variant=0):
    buf = ReplayBuffer(20, 3, seed=variant)
    for t in transitions(np.random.default_rng(2 + variant), 25 + variant, 3):
        buf.add(*t)
    return buf


def used_qtable(variant=0):
    agent = QTable.for_world(type("W", (), {"sensor_angles": np.zeros(3), "max_range": 30.0, "n_actions": 4})(),
                             seed=variant)
    for t in transitions(np.random.default_rng(3 + variant), 40 + variant, 3):
        agent.observe(*t)
    return agent


def used_adam(variant=0):
    params = [np.ones((2, 2), np.float32), np.ones(2, np.float32)]
    opt = OPTIMIZERS["adam"](params, lr=0.1)
    for _ in range(3 + variant):
        opt.step([np.full((2, 2), 0.5, np.float32), np.full(2, -0.5 - variant, np.float32)])
    return opt


def edit(key, value):
    """A corruption: the state with ``key`` set to ``value`` (``value`` may be a function of the old one)."""
    def apply(state):
        state = dict(state)
        state[key] = value(state[key]) if callable(value) else value
        return state
    apply.__name__ = f"{key}={value!r:.40}"
    return apply


def drop(key):
    def apply(state):
        return {k: v for k, v in state.items() if k != key}
    return apply


def add(key, value):
    def apply(state):
        return {**state, key: value}
    return apply


NESTED_RNG = {"bit_generator": "PCG64", "state": {"state": 1, "inc": 1}, "has_uint32": 0, "uinteger": 0}


def nested_rng(prefix="rng"):
    """A corruption: numpy's nested dict under ``prefix`` in place of the flat ``prefix.*`` entries."""
    def apply(state):
        state = {k: v for k, v in state.items() if not k.startswith(prefix + ".")}
        state[prefix] = NESTED_RNG
        return state
    apply.__name__ = f"{prefix}=nested"
    return apply

REFUSED = {
    "mlpq": (used_mlpq, [
        edit("online.0", lambda w: np.full(w.shape, 1e300)),                # inf in float32
        edit("online.0", lambda w: np.full(w.shape, np.nan, w.dtype)),
        edit("online.1", lambda w: np.zeros(w.size + 1, w.dtype)),
        edit("target.0", lambda w: np.full(w.shape, -1e39)),
        edit("optim.v.0", lambda v: np.full(v.shape, -1.0, v.dtype)),       # Adam v < 0
        edit("optim.t", -1), edit("optim.t", 2.5), edit("optim.t", True),
        edit("replay.action", lambda a: np.where(np.arange(len(a)) == 3, -1, a)),
        edit("replay.action", lambda a: np.where(np.arange(len(a)) == 3, 99, a)),   # n_actions is 4
        edit("replay.action", lambda a: a + 0.7),
        edit("replay.terminated", lambda t: np.where(np.arange(len(t)) == 2, 7.0, t).astype(np.float32)),
        edit("replay.obs", lambda o: np.where(o > 0.5, 1e40, o.astype(np.float64))),
        edit("replay.reward", lambda r: np.full(r.shape, np.inf, r.dtype)),
        edit("replay.ptr", 3), edit("replay.size", 51),
        drop("replay.ptr"),                                                  # replay keys: all or none
        edit("steps", -1), edit("steps", "12"), edit("updates", 1.5),
        edit("rng.state.state", "x"), edit("rng.state.inc", None), edit("rng.bit_generator", "MT19937"),
        edit("rng.bit_generator", "os.system"), edit("rng.has_uint32", 2), edit("rng.uinteger", 2**40),
        edit("replay.rng.state.state", "-1"), edit("replay.rng.state.inc", 1.5),
        nested_rng(), nested_rng("replay.rng"), add("rng.extra", "1"),
        add("online.9", np.zeros(3)), add("epsilon", 0.5), add("replay.extra", 1),
        drop("online.0"), drop("rng.state.inc"), drop("rng.bit_generator"), drop("replay.rng.uinteger"),
    ]),
    "replay": (used_buffer, [
        edit("action", lambda a: np.where(np.arange(len(a)) == 0, -1, a)),
        edit("action", lambda a: a.astype(np.float64) + 0.7),
        edit("terminated", lambda t: np.where(np.arange(len(t)) == 0, 7, t)),
        edit("terminated", lambda t: np.full(t.shape, 0.5, np.float32)),
        edit("obs", lambda o: np.full(o.shape, 1e40)),
        edit("next_obs", lambda o: np.full(o.shape, np.nan, o.dtype)),
        edit("reward", lambda r: np.full(r.shape, -1e39)),
        edit("obs", lambda o: o[:-1]), edit("size", 21), edit("ptr", 20), edit("size", True),
        edit("rng.state.state", "x"), edit("rng.bit_generator", "PCG65"), edit("rng.state.inc", str(2**128)),
        nested_rng(), drop("rng.has_uint32"),
        add("extra", 1), drop("terminated"),
    ]),
    "qtable": (used_qtable, [
        edit("q", lambda q: np.where(np.arange(q.size).reshape(q.shape) == 5, np.nan, q)),
        edit("q", lambda q: q[:-1]),
        edit("visits", lambda v: np.where(np.arange(len(v)) == 1, -3, v)),
        edit("visits", lambda v: v.astype(np.float64)),
        edit("steps", lambda s: s + 1), edit("steps", -1), edit("steps", "40"),
        edit("rng.state.state", "12.5"), edit("rng.bit_generator", 7), edit("rng.has_uint32", True),
        nested_rng(), drop("rng.uinteger"),
        add("epsilon", 0.1), drop("visits"),
    ]),
    "adam": (used_adam, [
        edit("v.0", lambda v: np.full(v.shape, -1e-3, v.dtype)),
        edit("m.1", lambda m: np.full(m.shape, 1e39)),
        edit("m.0", lambda m: np.full(m.shape, np.nan, m.dtype)),
        edit("m.0", lambda m: np.zeros(3, m.dtype)),
        edit("m.0", lambda m: m.astype(np.complex128)),
        edit("t", -5), edit("t", 1.5), edit("t", np.array(2.0)), edit("t", None),
        add("m.2", np.zeros(2)), add("lr", 0.1), drop("v.1"),
    ]),
}

CASES = [(kind, i) for kind, (_, corruptions) in REFUSED.items() for i in range(len(corruptions))]


@pytest.mark.parametrize("kind,index", CASES, ids=[f"{k}-{i}" for k, i in CASES])
def test_a_refused_load_raises_and_leaves_the_object_exactly_as_it_was(kind, index):
    make, corruptions = REFUSED[kind]
    obj, other = make(0), make(1)
    before = obj.state_dict()
    good = other.state_dict()
    obj.load_state_dict(good)             # another object's state loads...
    obj.load_state_dict(before)           # ...and this one's back again
    bad = corruptions[index](good)        # the other's state, one entry wrong: a half-done load would show
    with pytest.raises((ValueError, TypeError)) as info:
        obj.load_state_dict(bad)
    assert_same_state(before, obj.state_dict())
    # one line that names the key it refused
    message = str(info.value)
    assert "\n" not in message
    wrong = sorted(set(bad) ^ set(good) | {k for k in set(bad) & set(good) if not _same(bad[k], good[k])})
    assert any(k.split(".", 1)[-1] in message or k in message for k in wrong), (wrong, message)


def _same(a, b):
    try:
        assert_same_state({"k": a}, {"k": b})
        return True
    except AssertionError:
        return False


@pytest.mark.parametrize("state", [None, [], "state", 3])
@pytest.mark.parametrize("kind", sorted(REFUSED))
def test_a_state_that_is_not_a_dict_is_a_type_error_naming_what_is_expected(kind, state):
    obj = REFUSED[kind][0]()
    before = obj.state_dict()
    with pytest.raises(TypeError, match=r"state must be a dict \(from state_dict\(\)\), got"):
        obj.load_state_dict(state)
    assert_same_state(before, obj.state_dict())


def test_unknown_keys_are_refused_the_same_way_everywhere_naming_them():
    for kind, (make, _) in REFUSED.items():
        obj = make()
        with pytest.raises(ValueError, match=r"holds unknown key\(s\) \['typo'\]"):
            obj.load_state_dict({**obj.state_dict(), "typo": 1})


def test_a_bad_generator_state_names_the_key_not_numpys_internals():
    agent = used_mlpq()
    with pytest.raises(ValueError, match=r"state\['rng.state.state'\] must be an integer in 0..2\*\*128 - 1 "
                                         r"\(as a decimal string\), got str 'x'"):
        agent.load_state_dict({**agent.state_dict(), "rng.state.state": "x"})
    buf = used_buffer()
    with pytest.raises(ValueError, match=r"state\['rng.bit_generator'\] must be one of \('PCG64', 'PCG64DXSM', "
                                         r"'Philox', 'SFC64', 'MT19937'\), got 'os.system'"):
        buf.load_state_dict({**buf.state_dict(), "rng.bit_generator": "os.system"})


@pytest.mark.parametrize("kind", sorted(set(REFUSED) - {"adam"}))
def test_numpys_nested_generator_state_under_rng_is_refused_saying_what_is_expected(kind):
    obj = REFUSED[kind][0]()
    before = obj.state_dict()
    state = {k: v for k, v in before.items() if not k.startswith("rng.")}
    state["rng"] = obj.rng.bit_generator.state
    with pytest.raises(ValueError, match=r"state\['rng'\] is refused: a state holds its generator as flat "
                                         r"entries, 'rng.bit_generator' \(the class name\) and one 'rng.PATH'"):
        obj.load_state_dict(state)
    assert_same_state(before, obj.state_dict())
