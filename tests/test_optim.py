"""Optimisers: steps against hand-computed updates, convergence on a quadratic, state, clipping."""
import math

import numpy as np
import pytest

from qavoid import optim
from qavoid.optim import OPTIMIZERS, SGD, Adam, Momentum, RMSprop, clip_grad_norm


def scalar(value=1.0):
    return [np.array([value], dtype=np.float64)]


def g(value):
    return [np.array([value], dtype=np.float64)]


# ---------------------------------------------------------------------- single steps by hand
def test_sgd_step_is_p_minus_lr_times_g():
    p = [np.array([1.0, 2.0]), np.array([[3.0]])]
    SGD(p, lr=0.1).step([np.array([0.5, -1.0]), np.array([[2.0]])])
    np.testing.assert_allclose(p[0], [0.95, 2.1])
    np.testing.assert_allclose(p[1], [[2.8]])


def test_momentum_first_two_steps_match_hand_computation():
    p = scalar(1.0)
    opt = Momentum(p, lr=0.1, beta=0.9)
    opt.step(g(0.5))            # v = 0.5,               p = 1 - 0.05 = 0.95
    assert p[0][0] == pytest.approx(0.95)
    opt.step(g(-0.2))           # v = 0.9*0.5 - 0.2 = 0.25, p = 0.95 - 0.025 = 0.925
    assert p[0][0] == pytest.approx(0.925)


def test_nesterov_momentum_first_two_steps_match_hand_computation():
    p = scalar(1.0)
    opt = Momentum(p, lr=0.1, beta=0.9, nesterov=True)
    opt.step(g(0.5))            # v = 0.5;  p -= 0.1 * (0.5 + 0.45) -> 0.905
    assert p[0][0] == pytest.approx(0.905)
    opt.step(g(-0.2))           # v = 0.25; p -= 0.1 * (-0.2 + 0.225) -> 0.9025
    assert p[0][0] == pytest.approx(0.9025)


def test_rmsprop_first_two_steps_match_hand_computation():
    p = scalar(1.0)
    opt = RMSprop(p, lr=0.01, rho=0.9, eps=0.0 + 1e-12)
    opt.step(g(2.0))            # s = 0.1*4 = 0.4;          p = 1 - 0.01*2/sqrt(0.4)
    expected = 1.0 - 0.01 * 2.0 / math.sqrt(0.4)
    assert p[0][0] == pytest.approx(expected, rel=1e-10)
    opt.step(g(-1.0))           # s = 0.9*0.4 + 0.1*1 = 0.46; p += 0.01/sqrt(0.46)
    expected += 0.01 / math.sqrt(0.46)
    assert p[0][0] == pytest.approx(expected, rel=1e-10)


def test_adam_first_two_steps_match_the_textbook_bias_corrected_form():
    p = scalar(1.0)
    lr, b1, b2, eps = 0.1, 0.9, 0.999, 1e-8
    opt = Adam(p, lr=lr, betas=(b1, b2), eps=eps)
    opt.step(g(0.5))
    # step 1: m_hat = g and v_hat = g^2, so the step is lr * sign(g): 1 - 0.1 = 0.9
    p1 = 1.0 - lr * 0.5 / (math.sqrt(0.25) + eps)
    assert p[0][0] == pytest.approx(p1, rel=1e-12) and p1 == pytest.approx(0.9, abs=1e-7)
    opt.step(g(-0.2))
    m = b1 * (1 - b1) * 0.5 + (1 - b1) * -0.2            # 0.025
    v = b2 * (1 - b2) * 0.25 + (1 - b2) * 0.04           # 0.00028975
    m_hat, v_hat = m / (1 - b1 ** 2), v / (1 - b2 ** 2)
    assert m == pytest.approx(0.025) and v == pytest.approx(0.00028975)
    assert p[0][0] == pytest.approx(p1 - lr * m_hat / (math.sqrt(v_hat) + eps), rel=1e-12)
    assert p[0][0] == pytest.approx(0.865439, abs=1e-6)
    assert opt.t == 2


# ---------------------------------------------------------------------- subnormal moments
@pytest.mark.parametrize("name, steps", [("momentum", 3000), ("adam", 3000), ("rmsprop", 12_000)])
def test_moments_of_a_parameter_whose_gradient_stays_zero_are_flushed_and_the_parameters_do_not_change(
        name, steps, monkeypatch):
    rng = np.random.default_rng(0)
    grads = rng.standard_normal((steps, 4)).astype(np.float32)
    grads[1:, 0] = 0.0            # entry 0: a unit that stopped firing after the first step

    def run():
        p = [np.full(4, 0.5, np.float32)]
        opt = OPTIMIZERS[name](p, lr=1e-3)
        for g_ in grads:
            opt.step([g_])
        return p[0], opt

    assert steps % optim.FLUSH_EVERY == 0                   # the last step flushes
    p_flushed, flushed = run()
    monkeypatch.setattr(optim, "FLUSH_EVERY", 10 ** 9)     # the same rule, never flushed
    p_plain, plain = run()
    tiny = np.finfo(np.float32).tiny
    plain_moments = np.concatenate([a[0] for a in plain.state.values()])
    flushed_moments = np.concatenate([a[0] for a in flushed.state.values()])
    subnormal = (plain_moments != 0) & (np.abs(plain_moments) < tiny)
    assert subnormal.any()                                  # without the flush some sit there...
    np.testing.assert_array_equal(flushed_moments[subnormal], 0.0)   # ...with it they are 0
    np.testing.assert_array_equal(flushed_moments[~subnormal], plain_moments[~subnormal])
    np.testing.assert_array_equal(p_flushed, p_plain)       # and no parameter moved differently


# ---------------------------------------------------------------------- convergence
QUAD_A = np.array([[3.0, 0.5], [0.5, 1.0]])   # positive definite
QUAD_C = np.array([1.5, -2.0])                # the minimum


@pytest.mark.parametrize("name, kwargs, steps", [
    ("sgd", {"lr": 0.2}, 300),
    ("momentum", {"lr": 0.05}, 300),
    ("momentum", {"lr": 0.05, "nesterov": True}, 300),
    ("rmsprop", {"lr": 0.01}, 2000),
    ("adam", {"lr": 0.05}, 2000),
])
def test_optimisers_minimise_a_convex_quadratic(name, kwargs, steps):
    # f(p) = 0.5 (p - c)^T A (p - c), gradient A (p - c), minimum at p = c
    p = np.zeros(2)
    opt = OPTIMIZERS[name]([p], **kwargs)
    for _ in range(steps):
        opt.step([QUAD_A @ (p - QUAD_C)])
    np.testing.assert_allclose(p, QUAD_C, atol=1e-2)


def test_optimisers_keep_float32_params_float32_and_in_place():
    for cls in (SGD, Momentum, RMSprop, Adam):
        p = np.ones((3, 2), np.float32)
        before = id(p)
        opt = cls([p], lr=0.1)
        opt.step([np.full((3, 2), 0.5, np.float32)])
        assert p.dtype == np.float32 and id(p) == before and np.all(p < 1.0)
        assert all(a.dtype == np.float32 for k, a in opt.state_dict().items() if k != "t")


# ---------------------------------------------------------------------- state
@pytest.mark.parametrize("name", sorted(OPTIMIZERS))
def test_state_round_trip_through_npz_continues_identically(name, tmp_path):
    rng = np.random.default_rng(0)
    grads = [[rng.standard_normal((2, 3)), rng.standard_normal(3)] for _ in range(6)]
    p_a = [np.ones((2, 3)), np.zeros(3)]
    a = OPTIMIZERS[name](p_a, lr=0.01)
    for gr in grads[:3]:
        a.step(gr)
    np.savez(tmp_path / "opt.npz", **a.state_dict())
    p_b = [x.copy() for x in p_a]
    b = OPTIMIZERS[name](p_b, lr=0.01)
    with np.load(tmp_path / "opt.npz", allow_pickle=False) as f:
        b.load_state_dict(dict(f))
    assert b.t == 3
    for gr in grads[3:]:
        a.step(gr)
        b.step(gr)
    for x, y in zip(p_a, p_b):
        np.testing.assert_array_equal(x, y)


def test_state_dict_keys_and_copies():
    p = [np.ones(2), np.ones((2, 2))]
    opt = Adam(p)
    opt.step([np.ones(2), np.ones((2, 2))])
    state = opt.state_dict()
    assert sorted(state) == ["m.0", "m.1", "t", "v.0", "v.1"]
    state["m.0"][:] = 99.0
    assert not np.any(opt.state["m"][0] == 99.0)
    assert sorted(SGD(p, lr=1.0).state_dict()) == ["t"]
    assert sorted(Momentum(p, lr=1.0).state_dict()) == ["t", "v.0", "v.1"]


def test_load_state_rejects_missing_keys_and_wrong_shapes():
    opt = Adam([np.ones(2)])
    state = opt.state_dict()
    with pytest.raises(ValueError, match=r"missing \['v.0'\]"):
        opt.load_state_dict({"t": state["t"], "m.0": state["m.0"]})
    with pytest.raises(ValueError, match=r"state\['m.0'\] must have shape \(2,\), got \(3,\)"):
        opt.load_state_dict({**state, "m.0": np.zeros(3)})
    with pytest.raises(ValueError, match=r"state\['t'\] must be a non-negative integer"):
        opt.load_state_dict({**state, "t": np.array(1.5)})


# ---------------------------------------------------------------------- clipping
def test_clip_grad_norm_matches_numpy_norm_and_scales_to_max_norm():
    rng = np.random.default_rng(1)
    grads = [rng.standard_normal((4, 3)), rng.standard_normal(3)]
    original = [x.copy() for x in grads]
    expected = np.linalg.norm(np.concatenate([x.ravel() for x in grads]))
    total = clip_grad_norm(grads, 0.5)
    assert isinstance(total, float) and total == pytest.approx(expected, rel=1e-12)
    clipped = np.linalg.norm(np.concatenate([x.ravel() for x in grads]))
    assert clipped == pytest.approx(0.5, rel=1e-12)
    for x, o in zip(grads, original):            # same direction
        np.testing.assert_allclose(x, o * 0.5 / expected, rtol=1e-12)


def test_clip_grad_norm_leaves_small_gradients_unchanged():
    grads = [np.array([0.3, 0.4])]               # norm 0.5
    assert clip_grad_norm(grads, 1.0) == pytest.approx(0.5)
    np.testing.assert_array_equal(grads[0], [0.3, 0.4])


# ---------------------------------------------------------------------- validation
def test_bad_hyperparameters_raise_value_error_naming_them():
    p = [np.ones(2)]
    with pytest.raises(ValueError, match="lr must be a finite number > 0, got 0"):
        SGD(p, lr=0)
    with pytest.raises(ValueError, match=r"beta must be a finite number in \[0, 1\), got 1.0"):
        Momentum(p, lr=0.1, beta=1.0)
    with pytest.raises(ValueError, match=r"betas\[1\] must be a finite number in \[0, 1\), got -0.1"):
        Adam(p, betas=(0.9, -0.1))
    with pytest.raises(ValueError, match="betas must be a pair"):
        Adam(p, betas=0.9)
    with pytest.raises(ValueError, match="eps must be a finite number > 0, got str 'x'"):
        RMSprop(p, lr=0.1, eps="x")
    with pytest.raises(ValueError, match="max_norm must be a finite number > 0, got -1.0"):
        clip_grad_norm([np.ones(2)], -1.0)


def test_bad_params_or_grads_raise_errors():
    with pytest.raises(ValueError, match="params must be a non-empty list"):
        SGD([], lr=0.1)
    with pytest.raises(TypeError, match=r"params\[0\] must be a float numpy array .* int64"):
        SGD([np.ones(2, np.int64)], lr=0.1)
    with pytest.raises(TypeError, match=r"params\[0\] must be a float numpy array .* list"):
        SGD([[1.0, 2.0]], lr=0.1)
    opt = Adam([np.ones(2), np.ones(3)])
    with pytest.raises(ValueError, match="grads must be a list of 2 arrays .* got 1"):
        opt.step([np.ones(2)])
    with pytest.raises(ValueError, match=r"grads\[1\] must have shape \(3,\), got \(2,\)"):
        opt.step([np.ones(2), np.ones(2)])
    assert opt.t == 0   # a rejected step changes nothing
