"""Hand-written gradient-descent optimisers that update a list of parameter arrays in place.

Every optimiser is built on the list of arrays it will change (``MLP.params``) and has
``step(grads)`` with ``grads`` aligned with that list (``MLP.backward``'s result). The
update rules are written beside the code with the code's names: ``p`` a parameter array,
``g`` its gradient, ``lr`` the learning rate, ``t`` the number of steps taken so far.

Moment arrays (``v``, ``m``, ...) are preallocated and updated in place; each optimiser
also keeps one scratch array per parameter, so a step allocates nothing.
``state_dict()`` returns them (copies) as a flat ``dict`` of arrays and the step count,
ready for ``np.savez``; ``load_state_dict(d)`` puts them back.

Every ``FLUSH_EVERY`` steps the moments below the smallest normal number of their dtype
(float32: 1.2e-38) are set to 0. A parameter whose gradient stays 0 (a ReLU unit that no
longer fires) has moments that decay geometrically into the subnormal range and then stay
there, since what they would shrink by rounds to 0; arithmetic on subnormals costs
the CPU tens of times more. Training on a World leaves a few dozen of a 7-256-4 network's
6,152 moments there; a network that kept learning from one repeated transition had 1,216,
and its learning step took 1.5 times as long. The update such a moment makes is below the
rounding of any parameter larger than about 1e-24, so the parameters do not change.

Example::

    >>> from qavoid.mlp import MLP, mse
    >>> from qavoid.optim import Adam, clip_grad_norm
    >>> net = MLP((1, 32, 1), seed=0)
    >>> opt = Adam(net.params, lr=1e-3)
    >>> # per minibatch: loss, dq = mse(net.forward(x), y); grads = net.backward(dq)
    >>> # clip_grad_norm(grads, 10.0); opt.step(grads)
"""

import math

import numpy as np

from qavoid import checks

FLUSH_EVERY = 20
"""Steps between two flushes of the subnormal moments to 0 (see the module docstring)."""


class Optimizer:
    """Base class: holds ``params``, ``lr`` and the step count ``t``; checks ``grads``.

    A subclass names its moment arrays in ``_slots`` and writes its rule in
    ``_update(i, p, g)``, which changes ``p`` (``params[i]``) in place.
    """

    _slots = ()  # names of the per-parameter moment arrays, e.g. ("m", "v")
    _nonnegative = ()  # the slots that hold means of squares, never below 0

    def __init__(self, params, lr):
        self.params = _check_params(params)
        self.lr = _positive("lr", lr)
        self.t = 0
        self.state = {name: [np.zeros_like(p) for p in self.params] for name in self._slots}
        self._tmp = [np.empty_like(p) for p in self.params]

    def step(self, grads):
        """Apply one update to every array of ``params`` in place, given aligned ``grads``."""
        if len(grads) != len(self.params):
            raise ValueError(f"grads must be a list of {len(self.params)} arrays aligned with "
                             f"params, got {len(grads)}")
        for i, (p, g) in enumerate(zip(self.params, grads)):
            if g.shape != p.shape:
                raise ValueError(f"grads[{i}] must have shape {p.shape}, got {g.shape}")
        self._step(grads)

    def _step(self, grads):
        """``step`` without its checks, for a caller whose ``grads`` are aligned by construction."""
        self.t += 1
        for i, (p, g) in enumerate(zip(self.params, grads)):
            self._update(i, p, g)
        if self.t % FLUSH_EVERY == 0:
            self._flush_subnormals()

    def _flush_subnormals(self):
        """Set the moments below their dtype's smallest normal number to 0 (see the module docstring)."""
        for arrays in self.state.values():
            for a in arrays:
                a[np.abs(a) < np.finfo(a.dtype).tiny] = 0.0

    def state_dict(self):
        """Copies of the optimiser state: ``{"t": int, "<slot>.<i>": array, ...}``."""
        out = {"t": self.t}
        for name, arrays in self.state.items():
            for i, a in enumerate(arrays):
                out[f"{name}.{i}"] = a.copy()
        return out

    def state_keys(self):
        """The keys of :meth:`state_dict`, sorted: ``"t"`` and ``"<slot>.<i>"`` (no arrays copied)."""
        return sorted(["t"] + [f"{name}.{i}" for name, arrays in self.state.items() for i in range(len(arrays))])

    def check_state(self, state):
        """The checked values of a :meth:`state_dict` for this optimiser; raises before anything changes.

        Exactly this optimiser's keys (an unknown one is refused, naming it); every moment array
        of its parameter's shape, finite in the parameter's dtype (a float32 network refuses
        1e40), and ``>= 0`` where the rule keeps a mean of squares (Adam's ``v``, RMSprop's
        ``s``: a negative one would make ``sqrt`` NaN); ``t`` an integer >= 0.
        """
        state = checks.state_keys(f"{type(self).__name__} state", state, self.state_keys(), exact=True)
        values = {}
        for name, arrays in self.state.items():
            for i, a in enumerate(arrays):
                key = f"{name}.{i}"
                if np.shape(state[key]) != a.shape:
                    raise ValueError(f"state[{key!r}] must have shape {a.shape}, got {np.shape(state[key])}")
                values[key] = checks.stored_numbers(f"state[{key!r}]", state[key], a.dtype, a.shape,
                                                    low=0.0 if name in self._nonnegative else None)
        t = state["t"]
        t = t[()] if isinstance(t, np.ndarray) and t.shape == () else t
        if isinstance(t, (bool, np.bool_)) or not isinstance(t, (int, np.integer)) or not 0 <= t <= _MAX_STEPS:
            raise ValueError(f"state['t'] must be a non-negative integer (at most {_MAX_STEPS}), "
                             f"got {type(t).__name__} {t!r}")
        values["t"] = int(t)
        return values

    def load_state_dict(self, state):
        """Restore what ``state_dict`` returned (for example read back from an .npz file).

        All or nothing: the whole state is checked (:meth:`check_state`) before anything is
        assigned, so a refused state leaves the optimiser as it was.
        """
        self.assign_state(self.check_state(state))

    def assign_state(self, values):
        """Put the values :meth:`check_state` returned into the optimiser (no checks: they were made)."""
        for name, arrays in self.state.items():
            for i, a in enumerate(arrays):
                np.copyto(a, values[f"{name}.{i}"], casting="unsafe")  # checked: it fits a's dtype
        self.t = values["t"]

    def __repr__(self):
        return f"{type(self).__name__}(lr={self.lr}, n_arrays={len(self.params)}, t={self.t})"


class SGD(Optimizer):
    """Plain (minibatch) gradient descent: ``p <- p - lr * g``."""

    def _update(self, i, p, g):
        tmp = self._tmp[i]
        np.multiply(g, self.lr, out=tmp)
        p -= tmp


class Momentum(Optimizer):
    """Gradient descent with momentum (heavy ball), as in PyTorch's SGD(momentum=beta).

    ``v <- beta * v + g``, then ``p <- p - lr * v``;
    with ``nesterov=True``: ``p <- p - lr * (g + beta * v)`` (look-ahead form).
    """

    _slots = ("v",)

    def __init__(self, params, lr, beta=0.9, nesterov=False):
        super().__init__(params, lr)
        self.beta = _fraction("beta", beta)
        self.nesterov = bool(nesterov)

    def _update(self, i, p, g):
        v, tmp = self.state["v"][i], self._tmp[i]
        v *= self.beta
        v += g                                   # v = beta v + g
        if self.nesterov:
            np.multiply(v, self.beta, out=tmp)
            tmp += g                             # g + beta v
            tmp *= self.lr
        else:
            np.multiply(v, self.lr, out=tmp)     # lr v
        p -= tmp


class RMSprop(Optimizer):
    """RMSprop (Tieleman & Hinton): divide the step by a running RMS of the gradient.

    ``s <- rho * s + (1 - rho) * g**2``, then ``p <- p - lr * g / (sqrt(s) + eps)``.
    """

    _slots = ("s",)
    _nonnegative = ("s",)

    def __init__(self, params, lr, rho=0.99, eps=1e-8):
        super().__init__(params, lr)
        self.rho = _fraction("rho", rho)
        self.eps = _positive("eps", eps)

    def _update(self, i, p, g):
        s, tmp = self.state["s"][i], self._tmp[i]
        np.multiply(g, g, out=tmp)
        tmp -= s
        tmp *= 1.0 - self.rho
        s += tmp                                 # s = rho s + (1 - rho) g^2
        np.sqrt(s, out=tmp)
        tmp += self.eps
        np.divide(g, tmp, out=tmp)
        tmp *= self.lr
        p -= tmp


class Adam(Optimizer):
    """Adam (Kingma & Ba, 2015): momentum on ``g`` and RMS scaling, both bias-corrected.

    With ``beta1, beta2 = betas`` and ``t`` counting steps from 1::

        m <- beta1 * m + (1 - beta1) * g              first moment (mean of g)
        v <- beta2 * v + (1 - beta2) * g**2           second moment (mean of g^2)
        m_hat = m / (1 - beta1**t);  v_hat = v / (1 - beta2**t)
        p <- p - lr * m_hat / (sqrt(v_hat) + eps)

    The code uses the paper's equivalent rearrangement (section 2), which needs no
    ``m_hat``/``v_hat`` arrays: ``step_size = lr * sqrt(1 - beta2**t) / (1 - beta1**t)``,
    ``eps_hat = eps * sqrt(1 - beta2**t)``, ``p <- p - step_size * m / (sqrt(v) + eps_hat)``.
    """

    _slots = ("m", "v")
    _nonnegative = ("v",)

    def __init__(self, params, lr=1e-3, betas=(0.9, 0.999), eps=1e-8):
        super().__init__(params, lr)
        try:
            beta1, beta2 = betas
        except (TypeError, ValueError):
            raise ValueError(f"betas must be a pair (beta1, beta2) in [0, 1), got {betas!r}") \
                from None
        self.betas = (_fraction("betas[0]", beta1), _fraction("betas[1]", beta2))
        self.eps = _positive("eps", eps)

    def _step(self, grads):
        beta1, beta2 = self.betas
        t = self.t + 1                           # the base class increments self.t
        correction2 = math.sqrt(1.0 - beta2 ** t)
        self._step_size = self.lr * correction2 / (1.0 - beta1 ** t)
        self._eps_hat = self.eps * correction2
        super()._step(grads)

    def _update(self, i, p, g):
        m, v, tmp = self.state["m"][i], self.state["v"][i], self._tmp[i]
        beta1, beta2 = self.betas
        np.subtract(g, m, out=tmp)
        tmp *= 1.0 - beta1
        m += tmp                                 # m = beta1 m + (1 - beta1) g
        np.multiply(g, g, out=tmp)
        tmp -= v
        tmp *= 1.0 - beta2
        v += tmp                                 # v = beta2 v + (1 - beta2) g^2
        np.sqrt(v, out=tmp)
        tmp += self._eps_hat
        np.divide(m, tmp, out=tmp)
        tmp *= self._step_size
        p -= tmp


OPTIMIZERS = {"sgd": SGD, "momentum": Momentum, "rmsprop": RMSprop, "adam": Adam}
"""Optimiser classes by name, for configs: ``OPTIMIZERS["adam"](net.params, lr=1e-3)``."""


def clip_grad_norm(grads, max_norm):
    """Scale ``grads`` in place so that their global L2 norm is at most ``max_norm``.

    ``total_norm = sqrt(sum over arrays of sum(g**2))``; if it exceeds ``max_norm`` every
    array is multiplied by ``max_norm / total_norm`` (the direction is kept).
    Returns ``total_norm`` before clipping, as a Python float.
    """
    max_norm = _positive("max_norm", max_norm)
    total_norm = math.sqrt(sum(float(np.dot(g.ravel(), g.ravel())) for g in grads))
    if total_norm > max_norm:
        scale = max_norm / total_norm
        for g in grads:
            g *= scale
    return total_norm


# ---------------------------------------------------------------------- checks
#: The largest step count a state may hold: int64's, as a saved file stores it.
_MAX_STEPS = np.iinfo(np.int64).max


def _check_params(params):
    params = list(params)
    if not params:
        raise ValueError("params must be a non-empty list of float arrays (e.g. MLP.params), "
                         "got an empty list")
    for i, p in enumerate(params):
        if not isinstance(p, np.ndarray) or p.dtype.kind != "f":
            raise TypeError(f"params[{i}] must be a float numpy array (updated in place), "
                            f"got {type(p).__name__}"
                            + (f" of dtype {p.dtype}" if isinstance(p, np.ndarray) else ""))
    return params


def _positive(name, value):
    return checks.positive(name, value)


def _fraction(name, value):
    return checks.number(name, value, 0.0, 1.0, high_open=True)
