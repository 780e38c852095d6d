"""One form for a generator's state in every state_dict: flat ``rng.*`` entries that .npz files hold.

Every state-holding object of the library saves with ``np.savez(path, **obj.state_dict())``, loads
back from ``np.load(path, allow_pickle=False)`` into a fresh object, and then draws what a copy of
its generator taken before saving (``copy.deepcopy``, made by numpy, not by qavoid) draws.
"""
import copy

import numpy as np
import pytest

from qavoid import BatchWorld, World, generator_state
from qavoid.mlpq import MLPQ
from qavoid.optim import OPTIMIZERS
from qavoid.qtable import QTable
from qavoid.replay import ReplayBuffer

FLAT = (np.ndarray, np.generic, int, float, bool, str)


def transitions(seed, n, obs_dim=3):
    rng = np.random.default_rng(seed)
    return [(rng.random(obs_dim).astype(np.float32), int(rng.integers(4)), float(rng.choice([5.0, -500.0])),
             rng.random(obs_dim).astype(np.float32), bool(rng.random() < 0.1)) for _ in range(n)]


def used_qtable(seed=0):
    agent = QTable(64, 4, seed=seed)
    for s in np.random.default_rng(seed).integers(0, 64, (40, 2)):
        agent.update(int(s[0]), int(s[0] % 4), 5.0, int(s[1]), False)
    agent.act_batch(np.arange(64) % 64)
    return agent


def used_mlpq(seed=0):
    agent = MLPQ(3, 4, hidden=(8,), batch_size=4, buffer_size=50, learning_starts=4, seed=seed)
    for t in transitions(seed, 30):
        agent.act(t[0])
        agent.observe(*t)
    return agent


def used_buffer(seed=0):
    buf = ReplayBuffer(20, 3, seed=seed)
    for t in transitions(seed, 25):
        buf.add(*t)
    buf.sample(5)
    return buf


def used_world(seed=0):
    world = World(seed=seed, noise_std=0.3, max_steps=40)
    world.reset()
    for a in np.random.default_rng(seed).integers(0, 4, 30):
        *_, terminated, truncated, _ = world.step(int(a))
        if terminated or truncated:
            world.reset()
    return world


def used_batchworld(seed=0):
    world = BatchWorld(n_cars=3, seed=seed, noise_std=0.3, max_steps=40)
    world.reset()
    for a in np.random.default_rng(seed).integers(0, 4, (30, 3)):
        world.step(a)
    return world


def used_optimiser(name, seed=0):
    rng = np.random.default_rng(seed)
    opt = OPTIMIZERS[name]([np.ones((2, 3)), np.ones(3, np.float32)], lr=0.01)
    for _ in range(4):
        opt.step([rng.normal(size=(2, 3)), rng.normal(size=3).astype(np.float32)])
    return opt


def generator_of(obj):
    """The object's generator (the World keeps it as ``_rng``)."""
    return obj._rng if isinstance(obj, (World, BatchWorld)) else obj.rng


# what each kind's state_dict is taken of, and a fresh object of the same set-up (another seed)
HOLDERS = {
    "World": (used_world, lambda: World(seed=9, noise_std=0.3, max_steps=40), lambda w: w.state_dict()),
    "BatchWorld": (used_batchworld, lambda: BatchWorld(n_cars=3, seed=9, noise_std=0.3, max_steps=40),
                   lambda w: w.state_dict()),
    "QTable": (used_qtable, lambda: QTable(64, 4, seed=9), lambda a: a.state_dict()),
    "MLPQ": (used_mlpq, lambda: used_mlpq(9), lambda a: a.state_dict()),
    "MLPQ without replay": (used_mlpq, lambda: used_mlpq(9), lambda a: a.state_dict(include_replay=False)),
    "ReplayBuffer": (used_buffer, lambda: ReplayBuffer(20, 3, seed=9), lambda b: b.state_dict()),
}


@pytest.mark.parametrize("kind", sorted(HOLDERS))
def test_a_state_saved_with_savez_loads_without_pickles_and_then_draws_what_a_copy_of_the_generator_draws(
        kind, tmp_path):
    make, fresh_one, take = HOLDERS[kind]
    obj = make()
    before = copy.deepcopy(generator_of(obj))
    np.savez(tmp_path / "state.npz", **take(obj))
    fresh = fresh_one()
    with np.load(tmp_path / "state.npz", allow_pickle=False) as saved:
        fresh.load_state_dict(saved)
    np.testing.assert_array_equal(generator_of(fresh).random(8), before.random(8))
    np.testing.assert_array_equal(generator_of(fresh).integers(0, 2**62, 8), before.integers(0, 2**62, 8))
    if kind.startswith("MLPQ") and "without" not in kind:
        replay_before = copy.deepcopy(obj.replay.rng)
        np.testing.assert_array_equal(fresh.replay.rng.random(8), replay_before.random(8))


def test_what_an_object_does_after_an_npz_round_trip_is_what_it_does_without_one(tmp_path):
    agent, buf = used_qtable(), used_buffer()
    np.savez(tmp_path / "q.npz", **agent.state_dict())
    np.savez(tmp_path / "b.npz", **buf.state_dict())
    fresh_agent, fresh_buf = QTable(64, 4, seed=9), ReplayBuffer(20, 3, seed=9)
    with np.load(tmp_path / "q.npz", allow_pickle=False) as q, np.load(tmp_path / "b.npz", allow_pickle=False) as b:
        fresh_agent.load_state_dict(dict(q))
        fresh_buf.load_state_dict(dict(b))
    states = np.arange(64) % 64
    assert fresh_agent.act_batch(states).tolist() == agent.act_batch(states).tolist()  # ties broken alike
    for x, y in zip(fresh_buf.sample(16), buf.sample(16)):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("name", sorted(OPTIMIZERS))
def test_an_optimiser_state_saved_with_savez_loads_without_pickles_and_steps_the_same(name, tmp_path):
    opt = used_optimiser(name)
    np.savez(tmp_path / "opt.npz", **opt.state_dict())
    fresh = OPTIMIZERS[name]([p.copy() for p in opt.params], lr=0.01)
    with np.load(tmp_path / "opt.npz", allow_pickle=False) as saved:
        fresh.load_state_dict(saved)
    grads = [np.full((2, 3), 0.3), np.full(3, -0.2, np.float32)]
    opt.step([g.copy() for g in grads])
    fresh.step([g.copy() for g in grads])
    for p, q in zip(opt.params, fresh.params):
        np.testing.assert_array_equal(p, q)


def test_every_state_dict_of_the_library_is_flat_arrays_numbers_and_strings():
    states = {kind: take(make()) for kind, (make, _, take) in HOLDERS.items()}
    states["World with traffic and history"] = World(seed=0, traffic=2, pedestrians=1, obs_history=3).state_dict()
    states.update({f"optimiser {name}": used_optimiser(name).state_dict() for name in OPTIMIZERS})
    for kind, state in states.items():
        nested = {k: type(v).__name__ for k, v in state.items() if not isinstance(v, FLAT)}
        assert not nested, (kind, nested)
        assert all(isinstance(k, str) for k in state), kind
        assert not any(isinstance(v, np.ndarray) and v.dtype.hasobject for v in state.values()), kind
    for kind in ("World", "QTable", "MLPQ", "ReplayBuffer"):
        assert "rng" not in states[kind] and states[kind]["rng.bit_generator"] == "PCG64", kind
    assert states["MLPQ"]["replay.rng.bit_generator"] == "PCG64"


def test_a_pcg64_state_written_by_hand_from_numpys_own_dict_loads_into_every_holder():
    reference = np.random.default_rng(12345)
    reference.random(3)
    numpy_state = reference.bit_generator.state          # numpy's nested dict, 128-bit ints
    by_hand = {"rng.bit_generator": "PCG64",
               "rng.state.state": str(numpy_state["state"]["state"]),
               "rng.state.inc": str(numpy_state["state"]["inc"]),
               "rng.has_uint32": str(numpy_state["has_uint32"]),
               "rng.uinteger": str(numpy_state["uinteger"])}
    for make in (used_qtable, used_buffer, used_mlpq, used_world):
        obj = make()
        state = {k: v for k, v in obj.state_dict().items() if not k.startswith("rng.")}
        obj.load_state_dict({**state, **by_hand})
        np.testing.assert_array_equal(generator_of(obj).random(5), copy.deepcopy(reference).random(5))
    assert generator_state.flatten(reference) == by_hand


@pytest.mark.parametrize("name", generator_state.BIT_GENERATORS)
def test_every_numpy_bit_generator_round_trips_exactly_through_an_npz_file(name, tmp_path):
    rng = np.random.Generator(getattr(np.random, name)(2024))
    rng.random(3), rng.integers(0, 10, dtype=np.uint32), rng.standard_normal()   # mid-buffer, a uint32 kept
    copy_before = copy.deepcopy(rng)
    np.savez(tmp_path / "g.npz", **generator_state.flatten(rng, "replay.rng"))
    with np.load(tmp_path / "g.npz", allow_pickle=False) as saved:
        back = generator_state.restore(saved, "replay.rng")
    assert type(back.bit_generator).__name__ == name
    np.testing.assert_array_equal(back.random(20), copy_before.random(20))
    np.testing.assert_array_equal(back.integers(0, 2**31, 20, dtype=np.uint32),
                                  copy_before.integers(0, 2**31, 20, dtype=np.uint32))


@pytest.mark.parametrize("name", ["MT19937", "Philox"])
def test_agents_and_buffers_take_a_state_of_another_numpy_bit_generator_and_continue_with_it(name):
    other = np.random.Generator(getattr(np.random, name)(5))
    for obj in (used_qtable(), used_buffer(), used_mlpq()):
        state = {k: v for k, v in obj.state_dict().items() if not k.startswith("rng.")}
        obj.load_state_dict({**state, **generator_state.flatten(other)})
        assert type(obj.rng.bit_generator).__name__ == name
        np.testing.assert_array_equal(obj.rng.random(5), copy.deepcopy(other).random(5))
        assert obj.state_dict()["rng.bit_generator"] == name


def test_a_world_takes_the_state_of_a_world_with_another_bit_generator():
    mt = World(seed=np.random.Generator(np.random.MT19937(3)), noise_std=0.3)
    mt.reset()
    world = World(seed=0, noise_std=0.3)
    world.load_state_dict(mt.state_dict())
    assert type(world._rng.bit_generator).__name__ == "MT19937"
    for a in (0, 1, 2, 0):
        np.testing.assert_array_equal(world.step(a)[0], mt.step(a)[0])


@pytest.mark.parametrize("key,value,message", [
    ("rng.state.pos", "625", r"state\['rng.state.pos'\] must be an integer in 0..624"),
    ("rng.state.pos", "1_0", r"state\['rng.state.pos'\] must be an integer in 0..624 \(as a decimal string\), "
                             r"got str '1_0'"),
    ("rng.state.key", np.zeros(623, np.uint32), r"state\['rng.state.key'\] must be an integer array of shape "
                                                r"\(624,\) \(dtype uint32\), got dtype uint32 with shape \(623,\)"),
    ("rng.state.key", np.full(624, -1), r"state\['rng.state.key'\] must hold integers in 0..4294967295"),
    ("rng.state.key", np.full(624, 0.5), r"state\['rng.state.key'\] must be an integer array"),
    ("rng.bit_generator", "RandomState", r"state\['rng.bit_generator'\] must be one of \('PCG64', 'PCG64DXSM', "
                                         r"'Philox', 'SFC64', 'MT19937'\), got 'RandomState'"),
])
def test_a_malformed_generator_entry_is_refused_naming_the_key_and_what_is_accepted(key, value, message):
    state = generator_state.flatten(np.random.Generator(np.random.MT19937(1)))
    with pytest.raises(ValueError, match=message):
        generator_state.restore({**state, key: value})


def test_a_state_whose_generator_entries_are_not_its_class_s_is_refused_naming_them():
    state = generator_state.flatten(np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"state\['rng.bit_generator'\] is 'SFC64', whose entries are "
                                         r"\['rng.bit_generator', 'rng.state.state', 'rng.has_uint32', "
                                         r"'rng.uinteger'\]; the state has \['rng.state.inc'\] as well"):
        generator_state.restore({**state, "rng.bit_generator": "SFC64"})
    with pytest.raises(ValueError, match=r"the state has no \['rng.uinteger'\]"):
        generator_state.entry_keys({k: v for k, v in state.items() if k != "rng.uinteger"})
    with pytest.raises(ValueError, match=r"state has no entry 'rng.bit_generator' \(its generator's class"):
        generator_state.restore({k: v for k, v in state.items() if k != "rng.bit_generator"})


def test_saved_model_files_keep_the_generators_exactly_and_older_format_versions_are_refused(tmp_path):
    from qavoid.io import load_npz, save_npz

    for agent, kwargs in ((used_qtable(), {}), (used_mlpq(), {"include_replay": True})):
        path = tmp_path / f"{agent.kind}.npz"
        rng_before = copy.deepcopy(agent.rng)
        agent.save(path, **kwargs)
        loaded = type(agent).load(path)
        np.testing.assert_array_equal(loaded.rng.random(6), rng_before.random(6))
        if kwargs:
            np.testing.assert_array_equal(loaded.replay.rng.random(6), copy.deepcopy(agent.replay.rng).random(6))
        arrays, config = load_npz(path, agent.kind)
        assert "rng" not in config["state"] and config["state"]["rng.bit_generator"] == "PCG64"
        save_npz(path, agent.kind, 2, arrays, config)                     # the same file, an older version
        with pytest.raises(ValueError, match=rf"has {agent.kind} format version 2; this qavoid reads version\(s\) \[3\]"):
            type(agent).load(path)
