"""A World's own state always loads back and continues exactly; a bad state changes nothing."""
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from qavoid import BatchWorld, World


def continue_(world, rng, steps=15):
    """What the World returns over ``steps`` more random steps (restarting a one-car World)."""
    out = []
    n = getattr(world, "n_cars", None)
    for _ in range(steps):
        if n is None:
            obs, r, te, tr, info = world.step(int(rng.integers(4)))
            out.append(np.concatenate([obs, [r, te, tr, info["town"]], info["pose"]]))
            if te or tr:
                out.append(world.reset()[0])
        else:
            obs, r, te, tr, info = world.step(rng.integers(0, 4, n))
            out.append(np.concatenate([obs.ravel(), r, te, tr, info["poses"].ravel(), info["town"]]))
    return np.concatenate(out) if out else np.zeros(0)


configs = st.fixed_dictionaries({
    "n_cars": st.sampled_from([None, 1, 3]),
    "traffic": st.integers(0, 3),
    "pedestrians": st.integers(0, 3),
    "obs_history": st.integers(1, 3),
    "noise_std": st.sampled_from([0.0, 0.3]),
    "towns": st.sampled_from([1, 3]),
    "max_steps": st.sampled_from([25, 1000]),
    "seed": st.integers(0, 2**16),
    "steps": st.integers(0, 60),
})


def make(config, seed):
    options = {k: config[k] for k in ("traffic", "pedestrians", "obs_history", "noise_std", "max_steps")}
    if config["towns"] > 1:
        options.update(traffic=0, pedestrians=0, towns=config["towns"])
    layout = "random" if config["towns"] > 1 else "train"
    if config["n_cars"] is None:
        return World(layout=layout, sensors=5, seed=seed, **options)
    return BatchWorld(layout=layout, sensors=5, n_cars=config["n_cars"], seed=seed, **options)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(configs)
def test_a_world_state_loads_back_into_a_fresh_world_and_continues_exactly(config):
    world = make(config, config["seed"])
    world.reset()
    rng = np.random.default_rng(config["seed"])
    continue_(world, rng, config["steps"])
    state = world.state_dict()
    other = make(config, 0)
    other.load_state_dict(state)
    np.testing.assert_array_equal(continue_(other, np.random.default_rng(1)), continue_(world, np.random.default_rng(1)))


def _same_state(a, b):
    return set(a) == set(b) and all(np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in a)


@pytest.mark.parametrize("change, message", [
    (lambda s: s.update(poses=np.array([[30.0, 30.0, 0.0]])), "not a car on the road"),
    (lambda s: s.update(poses=np.array([[1e9, 0.0, 0.0]])), "not a car on the road"),
    (lambda s: s.update(distances=np.full_like(s["distances"], -5.0)), r"state\['distances'\] must lie in"),
    (lambda s: s.update(distances=np.full_like(s["distances"], 1e6)), r"state\['distances'\] must lie in"),
    (lambda s: s.update(started="False"), r"state\['started'\] must be a bool"),
    (lambda s: s.update(steps=np.array([2**62])), r"state\['steps'\] must lie in"),
    (lambda s: s.update(town=np.array([1])), r"state\['town'\] must lie in"),
    (lambda s: s.update({"movers.piece": np.full_like(s["movers.piece"], -1)}), r"movers.piece'\] must lie in"),
    (lambda s: s.update({"movers.piece": np.full_like(s["movers.piece"], 10**6)}), r"movers.piece'\] must lie in"),
    (lambda s: s.update({"movers.speed": np.full_like(s["movers.speed"], -50.0)}), r"movers.speed'\] must lie in"),
    (lambda s: s.update({"movers.x": np.full_like(s["movers.x"], np.nan)}), r"movers.x'\] must be finite"),
    (lambda s: s.update(typo=1), "does not know: \\['typo'\\]"),
    (lambda s: s.pop("rng.state.state"), "rng.state.state"),
])
def test_a_refused_world_state_leaves_the_world_exactly_as_it_was(change, message):
    source = World(seed=1, traffic=3, pedestrians=2)
    source.reset()
    for _ in range(10):
        source.step(0)
    target = World(seed=5, traffic=3, pedestrians=2)
    target.reset()
    target.step(3)
    before = target.state_dict()
    bad = source.state_dict()
    change(bad)
    with pytest.raises(ValueError, match=message):
        target.load_state_dict(bad)
    assert _same_state(before, target.state_dict())


def test_a_traffic_state_with_infinite_crossing_places_loads_back():
    # a road piece with no crossing keeps cross_s = inf: the World's own state must load
    b = BatchWorld(n_cars=8, seed=1, traffic=6, pedestrians=6)
    b.reset(seed=1)
    for _ in range(30):
        b.step(np.zeros(8, dtype=np.int64))
    state = b.state_dict()
    assert np.isinf(state["movers.cross_s"]).any()
    other = BatchWorld(n_cars=8, seed=0, traffic=6, pedestrians=6)
    other.load_state_dict(state)
    assert _same_state(other.state_dict(), state)
