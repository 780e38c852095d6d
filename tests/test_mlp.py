"""MLP and losses: checked against finite differences, per-example loops and hand values."""
import numpy as np
import pytest

from qavoid.mlp import LOSSES, MLP, huber, l1, mse
from qavoid.optim import Adam

EPS = 1e-6


def numerical_grad(f, x):
    """Central finite differences of the scalar function f() with respect to array x (in place)."""
    grad = np.zeros_like(x)
    for i in np.ndindex(x.shape):
        old = x[i]
        x[i] = old + EPS
        plus = f()
        x[i] = old - EPS
        minus = f()
        x[i] = old
        grad[i] = (plus - minus) / (2 * EPS)
    return grad


def reference_forward(params, x, activation):
    """One example at a time, plain Python loops over units: out = W.T a + b per layer."""
    g = {"relu": lambda z: max(z, 0.0), "tanh": np.tanh, "linear": lambda z: z}[activation]
    L = len(params) // 2
    outputs, preacts = [], []
    for example in x:
        a = [float(v) for v in example]
        for l in range(L):
            W, b = params[2 * l], params[2 * l + 1]
            z = [sum(a[i] * float(W[i, j]) for i in range(W.shape[0])) + float(b[j])
                 for j in range(W.shape[1])]
            if l < L - 1:
                preacts.extend(z)
                a = [g(v) for v in z]
            else:
                a = z
        outputs.append(a)
    return np.array(outputs), np.array(preacts)


def small_net(activation, seed=1):
    net = MLP((3, 5, 4, 2), activation=activation, seed=seed, dtype=np.float64)
    # non-zero biases so that the bias path and its gradient are exercised
    rng = np.random.default_rng(seed + 100)
    for b in net.params[1::2]:
        b[:] = rng.normal(0.0, 0.3, b.shape)
    return net


# ---------------------------------------------------------------------- forward
@pytest.mark.parametrize("activation", ["relu", "tanh", "linear"])
def test_forward_matches_per_example_loop_reference(activation):
    net = small_net(activation)
    x = np.random.default_rng(0).standard_normal((6, 3))
    expected, _ = reference_forward(net.params, x, activation)
    np.testing.assert_allclose(net.forward(x), expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(net(x), expected, rtol=1e-12, atol=1e-12)


def test_single_observation_gives_the_matching_row_of_the_batch_output():
    net = MLP((7, 16, 4), seed=0)
    x = np.random.default_rng(1).random((5, 7), dtype=np.float32)
    batch = net(x)
    for i in range(5):
        assert net(x[i]).shape == (4,)
        np.testing.assert_allclose(net(x[i]), batch[i], rtol=1e-6)
        np.testing.assert_allclose(net.forward(x[i]), batch[i], rtol=1e-6)


def test_call_does_not_disturb_the_forward_cache_used_by_backward():
    net = small_net("relu")
    rng = np.random.default_rng(2)
    x, other = rng.standard_normal((4, 3)), rng.standard_normal((9, 3))
    g = rng.standard_normal((4, 2))
    net.forward(x)
    expected = [a.copy() for a in net.backward(g)]
    net.forward(x)
    net(other)  # acting between forward and backward
    for got, want in zip(net.backward(g), expected):
        np.testing.assert_array_equal(got, want)


def test_forward_returns_a_new_array_each_call():
    net = MLP((2, 3, 2), seed=0)
    a = net.forward(np.ones((4, 2)))
    a_copy = a.copy()
    net.forward(np.zeros((4, 2)))
    np.testing.assert_array_equal(a, a_copy)


# ---------------------------------------------------------------------- gradients
@pytest.mark.parametrize("activation", ["relu", "tanh", "linear"])
def test_backward_matches_central_finite_differences(activation):
    net = small_net(activation)
    rng = np.random.default_rng(3)
    x, target = rng.standard_normal((6, 3)), rng.standard_normal((6, 2))
    _, preacts = reference_forward(net.params, x, activation)
    # ReLU has a kink at 0: finite differences are only valid away from it
    assert np.min(np.abs(preacts)) > 100 * EPS

    loss, dout = mse(net.forward(x), target)
    grads = [g.copy() for g in net.backward(dout, input_grad=True)]
    dX = net.grad_input.copy()

    def f():
        return mse(net(x), target)[0]

    for p, g in zip(net.params, grads):
        np.testing.assert_allclose(g, numerical_grad(f, p), rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(dX, numerical_grad(f, x), rtol=1e-5, atol=1e-8)


def test_backward_of_one_observation_matches_batch_of_one():
    net = small_net("tanh")
    x = np.random.default_rng(4).standard_normal(3)
    g = np.array([0.3, -1.2])
    net.forward(x)
    single = [a.copy() for a in net.backward(g, input_grad=True)]
    single_dx = net.grad_input.copy()
    net.forward(x[None])
    batch = net.backward(g[None], input_grad=True)
    for a, b in zip(single, batch):
        np.testing.assert_allclose(a, b, rtol=1e-12)
    assert single_dx.shape == (3,)
    np.testing.assert_allclose(single_dx, net.grad_input[0], rtol=1e-12)


def test_backward_twice_after_one_forward_gives_the_same_gradients():
    net = small_net("relu")
    rng = np.random.default_rng(6)
    net.forward(rng.standard_normal((5, 3)))
    g = rng.standard_normal((5, 2))
    first = [a.copy() for a in net.backward(g)]
    for a, b in zip(first, net.backward(g)):
        np.testing.assert_array_equal(a, b)


def test_grad_input_is_none_unless_asked_for():
    net = small_net("relu")
    net.forward(np.ones((2, 3)))
    net.backward(np.ones((2, 2)))
    assert net.grad_input is None


def test_relu_backward_blocks_gradient_of_inactive_units():
    net = MLP((1, 2, 1), seed=0, dtype=np.float64)
    net.params[0][:] = [[1.0, -1.0]]   # unit 0 active for x > 0, unit 1 inactive
    net.params[2][:] = [[2.0], [3.0]]
    net.forward(np.array([[0.5]]))
    dW1, db1, dW2, db2 = net.backward(np.array([[1.0]]))
    np.testing.assert_allclose(dW2.ravel(), [0.5, 0.0])  # = hidden activations
    np.testing.assert_allclose(db1, [2.0, 0.0])           # = W2 masked by relu'
    np.testing.assert_allclose(dW1.ravel(), [1.0, 0.0])
    np.testing.assert_allclose(db2, [1.0])


@pytest.mark.parametrize("name", ["mse", "l1", "huber"])
def test_loss_gradients_match_central_finite_differences(name):
    rng = np.random.default_rng(5)
    pred, target = rng.standard_normal((4, 3)), rng.standard_normal((4, 3))
    diff = np.abs(pred - target)
    assert diff.min() > 1e-3 and np.abs(diff - 1.0).min() > 1e-3  # away from l1/huber kinks
    loss_fn = LOSSES[name]
    loss, grad = loss_fn(pred, target)
    assert isinstance(loss, float)
    np.testing.assert_allclose(grad, numerical_grad(lambda: loss_fn(pred, target)[0], pred),
                               rtol=1e-6, atol=1e-9)


def test_losses_match_hand_computed_values():
    pred, target = np.array([1.0, -2.0, 0.5]), np.array([0.0, 0.0, 0.5])
    # errors e = 1, -2, 0
    assert mse(pred, target)[0] == pytest.approx((1 + 4 + 0) / 3)
    np.testing.assert_allclose(mse(pred, target)[1], [2 / 3, -4 / 3, 0.0])
    assert l1(pred, target)[0] == pytest.approx((1 + 2 + 0) / 3)       # the paper's eq. (2)
    np.testing.assert_allclose(l1(pred, target)[1], [1 / 3, -1 / 3, 0.0])  # subgradient 0 at 0
    # huber, delta 1: 0.5*1^2, 1*(2 - 0.5), 0
    assert huber(pred, target)[0] == pytest.approx((0.5 + 1.5 + 0) / 3)
    np.testing.assert_allclose(huber(pred, target)[1], [1 / 3, -1 / 3, 0.0])
    # huber, delta 3: everything quadratic, so half the mse
    assert huber(pred, target, delta=3.0)[0] == pytest.approx(mse(pred, target)[0] / 2)


def test_losses_keep_float32_and_do_not_modify_inputs():
    pred = np.array([1.0, 2.0], np.float32)
    target = np.array([0.0, 4.0], np.float32)
    for fn in (mse, l1, huber):
        _, grad = fn(pred, target)
        assert grad.dtype == np.float32 and grad.shape == (2,)
        np.testing.assert_array_equal(pred, [1.0, 2.0])
        np.testing.assert_array_equal(target, [0.0, 4.0])


def test_losses_reject_mismatched_shapes_and_bad_delta():
    with pytest.raises(ValueError, match=r"pred and target .* \(3,\) .* \(2,\)"):
        mse(np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match="delta must be a positive number, got -1"):
        huber(np.zeros(2), np.zeros(2), delta=-1)


# ---------------------------------------------------------------------- init, dtype, params
def test_he_initialisation_has_std_sqrt_2_over_fan_in_and_zero_biases():
    net = MLP((1000, 400, 50), seed=0, dtype=np.float64)
    for W, fan_in in ((net.params[0], 1000), (net.params[2], 400)):
        # the sample std of n normals has relative standard error 1/sqrt(2n) (< 0.2 % here)
        assert W.std() == pytest.approx(np.sqrt(2.0 / fan_in), rel=0.02)
        assert abs(W.mean()) < 5 * np.sqrt(2.0 / fan_in) / np.sqrt(W.size)
    assert not net.params[1].any() and not net.params[3].any()


def test_same_seed_gives_identical_params_and_different_seeds_differ():
    a, b, c = MLP((7, 32, 4), seed=3), MLP((7, 32, 4), seed=3), MLP((7, 32, 4), seed=4)
    for pa, pb in zip(a.params, b.params):
        np.testing.assert_array_equal(pa, pb)
    assert not np.array_equal(a.params[0], c.params[0])


def test_shapes_and_parameter_count_of_the_paper_network():
    net = MLP((7, 256, 4))
    assert [p.shape for p in net.params] == [(7, 256), (256,), (256, 4), (4,)]
    assert net.n_params == 7 * 256 + 256 + 256 * 4 + 4
    assert [g.shape for g in net.grads] == [p.shape for p in net.params]


def test_float32_is_the_default_and_survives_forward_and_backward_of_float64_input():
    net = MLP((3, 8, 2), seed=0)
    assert all(p.dtype == np.float32 for p in net.params)
    out = net.forward(np.ones((4, 3), np.float64))
    assert out.dtype == np.float32 and net(np.ones(3)).dtype == np.float32
    grads = net.backward(np.ones((4, 2), np.float64), input_grad=True)
    assert all(g.dtype == np.float32 for g in grads) and net.grad_input.dtype == np.float32


def test_float64_network_computes_in_float64():
    net = MLP((3, 8, 2), seed=0, dtype=np.float64)
    assert net.forward(np.ones((2, 3), np.float32)).dtype == np.float64
    assert all(g.dtype == np.float64 for g in net.backward(np.ones((2, 2))))


def test_copy_is_independent_and_load_params_copies_in_place():
    net = MLP((3, 8, 2), seed=0)
    target = net.copy()
    x = np.ones((2, 3), np.float32)
    np.testing.assert_array_equal(target(x), net(x))
    net.params[0] += 1.0
    assert not np.array_equal(target(x), net(x))
    ids = [id(p) for p in target.params]
    target.load_params(net.params)
    assert [id(p) for p in target.params] == ids   # optimisers keep working
    np.testing.assert_array_equal(target(x), net(x))
    net.params[0] += 1.0                             # no aliasing after the load
    assert not np.array_equal(target.params[0], net.params[0])


def test_load_params_rejects_wrong_count_or_shape():
    net = MLP((3, 8, 2), seed=0)
    with pytest.raises(ValueError, match="list of 4 arrays .* got 2"):
        net.load_params(net.params[:2])
    with pytest.raises(ValueError, match=r"params\[0\] must have shape \(3, 8\), got \(8, 3\)"):
        net.load_params([net.params[0].T] + net.params[1:])


# ---------------------------------------------------------------------- validation
@pytest.mark.parametrize("sizes", [(7,), (7, 0, 4), (7, 2.5, 4), "74", None, (7, -1)])
def test_bad_sizes_raise_value_error_naming_sizes(sizes):
    with pytest.raises(ValueError, match=r"sizes must be .* got"):
        MLP(sizes)


def test_bad_activation_and_dtype_raise_value_error_with_choices():
    with pytest.raises(ValueError, match=r"activation must be one of \('relu', 'tanh', "
                                         r"'linear'\), got 'sigmoid'"):
        MLP((2, 2), activation="sigmoid")
    with pytest.raises(ValueError, match="dtype must be numpy.float32 or numpy.float64"):
        MLP((2, 2), dtype=np.int32)
    with pytest.raises(ValueError, match="dtype must be"):
        MLP((2, 2), dtype="not a dtype")


def test_bad_input_shapes_raise_value_error_with_expected_shape():
    net = MLP((7, 4, 2), seed=0)
    for bad in (np.zeros(6), np.zeros((3, 6)), np.zeros((0, 7)), np.zeros((2, 2, 7))):
        with pytest.raises(ValueError, match=r"x must have shape \(7,\) or \(B, 7\)"):
            net.forward(bad)
        with pytest.raises(ValueError, match=r"x must have shape"):
            net(bad)


def test_backward_checks_order_and_grad_shape():
    net = MLP((3, 4, 2), seed=0)
    with pytest.raises(ValueError, match="backward called before forward"):
        net.backward(np.zeros((1, 2)))
    net.forward(np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"grad_out must have shape \(5, 2\) .* got \(5, 3\)"):
        net.backward(np.zeros((5, 3)))


# ---------------------------------------------------------------------- learning
def test_mlp_with_adam_fits_sine_to_low_loss():
    rng = np.random.default_rng(0)
    net = MLP((1, 32, 32, 1), seed=0)
    opt = Adam(net.params, lr=1e-2)
    x_test = np.linspace(-np.pi, np.pi, 200, dtype=np.float32)[:, None]
    initial = mse(net(x_test), np.sin(x_test))[0]
    for _ in range(1500):
        x = rng.uniform(-np.pi, np.pi, (64, 1)).astype(np.float32)
        _, dq = mse(net.forward(x), np.sin(x))
        opt.step(net.backward(dq))
    final = mse(net(x_test), np.sin(x_test))[0]
    assert initial > 0.1 and final < 0.005
