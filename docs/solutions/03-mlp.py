"""Solutions to chapter 3's exercises, run through the same checks as the chapter's cells.

Run from anywhere: python docs/solutions/03-mlp.py (it puts docs/ on sys.path for `checks`).
"""
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # docs/, where checks/ lives

import numpy as np  # noqa: E402

from checks.ch03 import check_momentum, check_mse_grad, check_relu_backward  # noqa: E402


def relu_backward(dA, Z):
    """dZ = dA * relu'(Z), where relu'(z) = 1 for z > 0, else 0; same shape as Z."""
    return dA * (Z > 0)


def mse_grad(pred, target):
    """d/dpred of mean((pred - target)**2), same shape as pred."""
    return 2.0 * (pred - target) / pred.size


def momentum_steps(p, grads, lr, beta):
    """p (array) after applying the gradients in `grads` in order with momentum."""
    v = np.zeros_like(p)
    for g in grads:
        v = beta * v + g
        p = p - lr * v
    return p


check_relu_backward(relu_backward)
check_mse_grad(mse_grad)
check_momentum(momentum_steps)
