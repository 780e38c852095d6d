"""World.state_dict / load_state_dict: plain arrays, exact continuation, refusing other set-ups."""
import numpy as np
import pytest

from qavoid import BatchWorld, World


def drive(world, actions):
    """Step a World (restarting it when an episode ends); all it returned, as arrays."""
    out = []
    for a in actions:
        obs, reward, terminated, truncated, info = world.step(int(a))
        out.append(np.concatenate([obs, [reward, terminated, truncated], info["pose"]]))
        if terminated or truncated:
            world.reset()
    return np.array(out)


def test_world_state_round_trips_through_npz_and_continues_bit_for_bit(tmp_path):
    world = World(seed=3, noise_std=0.5, max_steps=40)        # noise draws on the generator
    world.reset()
    actions = np.random.default_rng(1).integers(0, 4, 300)
    drive(world, actions[:100])
    np.savez(tmp_path / "w.npz", **world.state_dict())
    expected = drive(world, actions[100:])
    with np.load(tmp_path / "w.npz", allow_pickle=False) as saved:
        other = World(seed=99, noise_std=0.5, max_steps=40)
        other.load_state_dict(saved)
    np.testing.assert_array_equal(drive(other, actions[100:]), expected)


def test_world_state_holds_only_arrays_numbers_and_strings():
    world = World(layout="random", sensors=3, seed=0, layout_seed=5)
    world.reset()
    state = world.state_dict()
    assert all(isinstance(v, (np.ndarray, int, float, str, bool)) for v in state.values())
    assert state["layout"] == "random" and state["option.layout_seed"] == 5
    assert state["poses"].shape == (1, 3) and state["distances"].shape == (1, 3)
    assert int(state["rng.state.state"]) == world._rng.bit_generator.state["state"]["state"]


def test_batchworld_state_continues_exactly():
    a = BatchWorld(n_cars=5, seed=2, max_steps=30)
    a.reset()
    actions = np.random.default_rng(0).integers(0, 4, (60, 5))
    for act in actions[:20]:
        a.step(act)
    b = BatchWorld(n_cars=5, seed=7, max_steps=30)
    b.load_state_dict(a.state_dict())
    for act in actions[20:]:
        ra, rb = a.step(act), b.step(act)
        for x, y in zip(ra[:4], rb[:4]):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(ra[4]["poses"], rb[4]["poses"])


def test_state_of_a_fresh_world_loads_as_not_started():
    world = World(seed=0)
    other = World(seed=0)
    other.reset()
    other.load_state_dict(world.state_dict())
    with pytest.raises(RuntimeError, match="reset"):
        other.step(0)


def test_load_refuses_a_state_of_another_layout_and_sensor_count():
    state = World(layout="train", sensors=7, seed=0).state_dict()
    with pytest.raises(ValueError, match="the state is of layout 'train' with 7 sensors; "
                                         "this World is layout 'test' with 3 sensors"):
        World(layout="test", sensors=3).load_state_dict(state)


def test_load_refuses_other_options_and_names_them():
    state = World(dt=0.05).state_dict()
    with pytest.raises(ValueError, match=r"dt=0.05.*this World .*dt=0.1"):
        World().load_state_dict(state)


def test_load_refuses_a_batch_state_into_a_world_and_unknown_entries():
    with pytest.raises(ValueError, match="kind"):
        World().load_state_dict(BatchWorld(n_cars=1).state_dict())
    state = World().state_dict()
    state["extra"] = 1
    with pytest.raises(ValueError, match="extra"):
        World().load_state_dict(state)


def test_load_refuses_badly_shaped_cars_and_unknown_generators():
    world = World(seed=0)
    world.reset()
    state = world.state_dict()
    with pytest.raises(ValueError, match="poses"):
        World().load_state_dict(dict(state, poses=np.zeros((2, 3))))
    with pytest.raises(ValueError, match="bit_generator"):
        World().load_state_dict(dict(state, **{"rng.bit_generator": "os.system"}))
    with pytest.raises(TypeError, match="state must be a dict"):
        World().load_state_dict([1, 2])


def test_load_refuses_numpys_nested_generator_dict_under_rng_saying_what_is_expected():
    world = World(seed=0)
    world.reset()
    state = {k: v for k, v in world.state_dict().items() if not k.startswith("rng.")}
    state["rng"] = np.random.default_rng(1).bit_generator.state
    before = world.state_dict()
    with pytest.raises(ValueError, match=r"state\['rng'\] is refused: a state holds its generator as flat entries, "
                                         r"'rng.bit_generator' \(the class name\)"):
        world.load_state_dict(state)
    after = world.state_dict()
    assert sorted(before) == sorted(after)
    for key in before:
        np.testing.assert_array_equal(np.asarray(before[key]), np.asarray(after[key]), err_msg=key)
