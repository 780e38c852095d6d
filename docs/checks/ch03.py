"""Checks for chapter 3 (the MLP): the ReLU backward step, the MSE gradient, momentum SGD."""
import numpy as np

from checks import check, diagnose, missing
from qavoid.mlp import MLP, mse
from qavoid.optim import Momentum


@check("relu_backward")
def check_relu_backward(relu_backward, trials=20):
    """Rebuild the first layer's bias gradient of a (4, 6, 3) MLP with ``relu_backward(dA, Z)``."""
    rng = np.random.default_rng(42)
    for trial in range(trials):
        m = MLP((4, 6, 3), seed=trial, dtype=np.float64)
        x = rng.standard_normal((5, 4))
        dout = rng.standard_normal(m.forward(x).shape)
        m.backward(dout)
        z1 = x @ m.params[0] + m.params[1]
        dz1 = relu_backward(dout @ m.params[2].T, z1)
        if missing(dz1, "relu_backward(dA, Z)"):
            return False, missing(dz1, "relu_backward(dA, Z)")
        if np.shape(dz1) != z1.shape or not np.allclose(np.sum(dz1, axis=0), m.grads[1]):
            return False, (f"with your dZ the hidden bias gradient is not the library's (trial {trial}): "
                           f"dZ must be dA where Z > 0 and 0 elsewhere, shape {z1.shape}")
    return True, f"your dZ gives the library's hidden-layer gradient on {trials} random networks"


@check("mse_grad")
def check_mse_grad(mse_grad, trials=20):
    """Compare ``mse_grad(pred, target)`` with qavoid.mlp.mse's gradient and with finite differences."""
    rng = np.random.default_rng(43)
    for _ in range(trials):
        pred, target = rng.standard_normal((7, 3)), rng.standard_normal((7, 3))
        mine = mse_grad(pred, target)
        if missing(mine, "mse_grad(pred, target)"):
            return False, missing(mine, "mse_grad(pred, target)")
        if not np.allclose(mine, mse(pred, target)[1]):
            bump = np.zeros_like(pred)
            bump[0, 0] = 1e-6
            fd = (np.mean((pred + bump - target) ** 2) - np.mean((pred - bump - target) ** 2)) / 2e-6
            e, n = pred - target, pred.size
            hint = diagnose(mine, [
                (e / n, "the factor 2 is missing: d(e**2)/de = 2 e"),
                (2 * e, f"the mean's 1 / pred.size is missing: the loss averages over all {n} entries"),
                (e, f"both the factor 2 (d(e**2)/de = 2 e) and the mean's 1 / pred.size = 1 / {n} are missing"),
                (2 * e / len(pred), f"you divided by the {len(pred)} rows; the mean is over all pred.size = {n} entries"),
                (-2 * e / n, "the sign is flipped: the loss grows as pred moves away from target, so the gradient is 2 (pred - target) / pred.size"),
                (e**2 / n, "that is the loss's terms, not its gradient: differentiate (pred - target)**2 with respect to pred"),
            ]) or "the gradient of mean(e**2) over all pred.size entries is 2 e / pred.size, with e = pred - target"
            return False, (f"d loss / d pred[0, 0] is {fd:.5f} by finite differences, yours {np.asarray(mine, float).ravel()[0]:.5f}: "
                           f"{hint}")
    return True, f"equals the library's MSE gradient on {trials} random batches"


@check("momentum")
def check_momentum(momentum_steps, lr=0.1, beta=0.9):
    """``momentum_steps(p, grads, lr, beta)`` -> p after the gradients in order; compare with optim.Momentum."""
    rng = np.random.default_rng(44)
    p0 = rng.standard_normal(5)
    grads = [rng.standard_normal(5) for _ in range(3)]
    lib_p = p0.copy()
    opt = Momentum([lib_p], lr=lr, beta=beta)
    after_one = None
    for i, g in enumerate(grads):
        opt.step([g])
        after_one = lib_p.copy() if i == 0 else after_one
    mine = momentum_steps(p0.copy(), grads, lr, beta)
    if missing(mine, "momentum_steps(...)"):
        return False, missing(mine, "momentum_steps(...)")
    if np.allclose(momentum_steps(p0.copy(), grads[:1], lr, beta), after_one) and not np.allclose(mine, lib_p):
        return False, "one step is right but three are not: keep v from one step to the next (v = beta v + g)"
    if not np.allclose(mine, lib_p):
        return False, f"after 3 steps p[0] is {np.asarray(mine)[0]:.5f}, Momentum gives {lib_p[0]:.5f}"
    return True, "three steps equal qavoid.optim.Momentum's"
