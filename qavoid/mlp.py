"""A multi-layer perceptron with hand-written backprop, and the losses it is trained with.

This is the function approximator of the paper's Algorithm 2: observations in, one Q-value
per action out, ReLU hidden layers (the paper uses one of 256 units) and a linear output.

Notation (the same names are used in the code and in docs/03-mlp.md). For layer ``l`` of
``L``, with ``A[0] = X`` the input minibatch, shape (B, n_in)::

    Z[l] = A[l-1] @ W[l] + b[l]          pre-activation, (B, fan_out)
    A[l] = g(Z[l])                        hidden layers: g = relu (or tanh / linear)
    out  = Z[L]                           the output layer is linear

Backward, given ``dZ[L] = dLoss/dout`` (what the loss functions below return)::

    dW[l]   = A[l-1].T @ dZ[l]            (fan_in, fan_out)
    db[l]   = dZ[l].sum(axis=0)           (fan_out,)
    dA[l-1] = dZ[l] @ W[l].T              (B, fan_in);  dX = dA[0]
    dZ[l-1] = dA[l-1] * g'(Z[l-1])        relu: (Z > 0), cached by forward;  tanh: 1 - A**2

Every line is vectorised over the minibatch; there is no per-example loop.

Losses return ``(loss, grad)`` with ``loss`` the mean over all elements (a Python float)
and ``grad = dloss/dpred`` (same shape and dtype as ``pred``), ready for ``MLP.backward``.

Example::

    >>> import numpy as np
    >>> from qavoid.mlp import MLP, mse
    >>> net = MLP((7, 256, 4), seed=0)
    >>> q = net.forward(np.zeros((100, 7), np.float32))       # (100, 4) float32
    >>> loss, dq = mse(q, np.ones_like(q))
    >>> grads = net.backward(dq)                              # aligned with net.params
"""

import operator

import numpy as np

ACTIVATIONS = ("relu", "tanh", "linear")
DTYPES = (np.dtype(np.float32), np.dtype(np.float64))


class MLP:
    """A fully connected network: ReLU (or tanh / linear) hidden layers, linear output.

    Parameters
    ----------
    sizes : sequence of int
        Layer widths from input to output, e.g. ``(7, 256, 4)``: 7 inputs, one hidden layer
        of 256 units, 4 outputs. At least two entries, all positive.
    activation : {"relu", "tanh", "linear"}
        Hidden-layer nonlinearity ``g``. The output layer is always linear.
    seed : int, numpy.random.Generator or None
        Seeds ``np.random.default_rng`` for the initial weights.
    dtype : numpy.float32 (default) or numpy.float64
        Dtype of the parameters, activations and gradients. float64 is for gradient checks.

    Attributes
    ----------
    params : list of ndarray
        ``[W1, b1, W2, b2, ...]``; ``W`` is (fan_in, fan_out), ``b`` is (fan_out,).
        Optimisers update these arrays in place, so keep the same objects.
    grads : list of ndarray
        Aligned with ``params``; filled by ``backward`` (overwritten by the next call).
    grad_input : ndarray or None
        ``dLoss/dX`` from the last ``backward(..., input_grad=True)``, else None.

    Weights use He initialisation, ``W ~ Normal(0, sqrt(2 / fan_in))``, which keeps the
    variance of ReLU activations roughly constant from layer to layer; biases start at 0.
    The same rule is used for every activation (for tanh it starts slightly saturated,
    which small networks tolerate well).
    """

    def __init__(self, sizes, activation="relu", seed=None, dtype=np.float32):
        self.sizes = _check_sizes(sizes)
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {ACTIVATIONS}, got {activation!r}")
        try:
            ok = dtype is not None and np.dtype(dtype) in DTYPES
        except TypeError:
            ok = False
        if not ok:
            raise ValueError(f"dtype must be numpy.float32 or numpy.float64, got {dtype!r}")
        self.dtype = np.dtype(dtype)
        self.activation = activation
        rng = np.random.default_rng(seed)
        self.params = []
        for fan_in, fan_out in zip(self.sizes[:-1], self.sizes[1:]):
            W = rng.standard_normal((fan_in, fan_out)) * np.sqrt(2.0 / fan_in)
            self.params += [W.astype(self.dtype), np.zeros(fan_out, self.dtype)]
        self.grads = [np.zeros_like(p) for p in self.params]
        self.grad_input = None
        self._A = None        # layer inputs A[0..L-1] cached by forward for backward
        self._dg = None       # hidden-layer derivatives g'(Z) cached by forward
        self._squeeze = False  # forward got one observation (n_in,) instead of (B, n_in)

    # ------------------------------------------------------------------ properties
    @property
    def n_layers(self):
        """Number of weight layers ``L`` (hidden layers + the output layer)."""
        return len(self.sizes) - 1

    @property
    def n_params(self):
        """Total number of scalar parameters (weights and biases)."""
        return sum(p.size for p in self.params)

    def __repr__(self):
        return (f"MLP(sizes={self.sizes}, activation={self.activation!r}, "
                f"dtype=np.{self.dtype.name}, n_params={self.n_params})")

    # ------------------------------------------------------------------ forward
    def forward(self, x):
        """Compute the outputs and cache what ``backward`` needs.

        x : (B, n_in) or (n_in,) array; cast to ``self.dtype`` if needed.
        Returns (B, n_out) or (n_out,) of ``self.dtype`` (a new array each call).
        The cache holds a reference to ``x``: do not modify it before ``backward``.
        """
        X, self._squeeze = self._as_batch(x)
        self._A = [X]         # A[l-1], the input of each layer: dW needs it
        self._dg = []         # g'(Z[l]) of each hidden layer: dZ needs it
        A = X
        last = self.n_layers - 1
        for l in range(self.n_layers):
            W, b = self.params[2 * l], self.params[2 * l + 1]
            Z = np.dot(A, W)
            Z += b                      # in place: no second (B, fan_out) array
            if l < last:
                A, dg = self._g(Z)      # in place on Z
                self._A.append(A)
                self._dg.append(dg)
            else:
                A = Z                   # linear output layer
        return A[0] if self._squeeze else A

    def __call__(self, x):
        """Outputs without caching (for acting): same shapes as ``forward``."""
        X, squeeze = self._as_batch(x)
        A = X
        last = self.n_layers - 1
        for l in range(self.n_layers):
            Z = np.dot(A, self.params[2 * l])
            Z += self.params[2 * l + 1]
            A = self._g(Z)[0] if l < last else Z
        return A[0] if squeeze else A

    def _g(self, Z):
        """Apply the hidden activation to Z in place; return (A, g'(Z)).

        relu: A = max(Z, 0) written as Z * (Z > 0), so the mask Z > 0 is both the way
        to compute A and the derivative g'(Z) (taken as 0 at Z = 0); this is also faster
        than np.maximum. tanh: g'(Z) = 1 - A**2, computed in backward from A.
        """
        if self.activation == "relu":
            mask = Z > 0
            Z *= mask
            return Z, mask
        if self.activation == "tanh":
            return np.tanh(Z, out=Z), None
        return Z, None

    # ------------------------------------------------------------------ backward
    def backward(self, grad_out, input_grad=False):
        """Backpropagate ``grad_out = dLoss/dout`` through the last ``forward``.

        grad_out : same shape as the last forward output, (B, n_out) or (n_out,).
            Cast to ``self.dtype``. If the loss is a mean over the batch, the 1/B is
            already inside ``grad_out`` (the loss functions here do that).
        input_grad : bool
            Also compute ``dLoss/dX`` into ``self.grad_input`` (shape of the input).
        Returns ``self.grads``: exact gradients of that loss, aligned with ``params``.
        The arrays are reused: the next ``backward`` overwrites them.
        """
        if self._A is None:
            raise ValueError("backward called before forward: call forward(x) first")
        dZ = np.asarray(grad_out, dtype=self.dtype)
        B = self._A[0].shape[0]
        expected = (self.sizes[-1],) if self._squeeze else (B, self.sizes[-1])
        if dZ.shape != expected:
            raise ValueError(f"grad_out must have shape {expected} (the last forward output), "
                             f"got {dZ.shape}")
        if self._squeeze:
            dZ = dZ[None, :]
        for l in range(self.n_layers - 1, -1, -1):
            A_prev, W = self._A[l], self.params[2 * l]
            np.dot(A_prev.T, dZ, out=self.grads[2 * l])          # dW = A[l-1].T @ dZ
            np.sum(dZ, axis=0, out=self.grads[2 * l + 1])        # db = sum over the batch
            if l == 0 and not input_grad:
                break
            dA = np.dot(dZ, W.T)                                 # dA[l-1] = dZ @ W.T
            if l > 0:                                            # dZ[l-1] = dA * g'(Z[l-1])
                dZ = self._g_backward(dA, A_prev, self._dg[l - 1])
        self.grad_input = (dA[0] if self._squeeze else dA) if input_grad else None
        return self.grads

    def _g_backward(self, dA, A, dg):
        """dZ = dA * g'(Z), written in place into dA (A = g(Z), dg = cached g'(Z) or None)."""
        if self.activation == "relu":
            dA *= dg                    # the mask Z > 0
        elif self.activation == "tanh":
            dA *= 1 - A * A
        return dA

    # ------------------------------------------------------------------ parameters
    def copy(self):
        """A new MLP with the same architecture and a copy of the parameters (target networks)."""
        other = MLP.__new__(MLP)
        other.sizes, other.activation, other.dtype = self.sizes, self.activation, self.dtype
        other.params = [p.copy() for p in self.params]
        other.grads = [np.zeros_like(p) for p in self.params]
        other.grad_input, other._A, other._dg, other._squeeze = None, None, None, False
        return other

    def load_params(self, params):
        """Copy ``params`` (a list aligned with ``self.params``, e.g. another MLP's) in place.

        The arrays of ``self.params`` keep their identity, so an optimiser built on them
        stays valid. Values are cast to ``self.dtype``.
        """
        params = list(params)
        if len(params) != len(self.params):
            raise ValueError(f"params must be a list of {len(self.params)} arrays "
                             f"(W1, b1, ...), got {len(params)}")
        for i, (mine, new) in enumerate(zip(self.params, params)):
            new = np.asarray(new)
            if new.shape != mine.shape:
                raise ValueError(f"params[{i}] must have shape {mine.shape}, got {new.shape}")
        for mine, new in zip(self.params, params):
            np.copyto(mine, new, casting="same_kind")

    # ------------------------------------------------------------------ helpers
    def _as_batch(self, x):
        """Check x at the boundary; return it as a (B, n_in) array of self.dtype."""
        X = np.asarray(x, dtype=self.dtype)
        n_in = self.sizes[0]
        if X.ndim == 1 and X.shape[0] == n_in:
            return X[None, :], True
        if X.ndim == 2 and X.shape[1] == n_in and X.shape[0] > 0:
            return X, False
        raise ValueError(f"x must have shape ({n_in},) or (B, {n_in}) with B >= 1, "
                         f"got {X.shape}")


def _check_sizes(sizes):
    """Return sizes as a tuple of ints, or raise ValueError naming the problem."""
    try:
        out = tuple(operator.index(s) for s in sizes)
        ok = len(out) >= 2 and all(s >= 1 for s in out)
    except TypeError:
        ok = False
    if not ok:
        raise ValueError(f"sizes must be a sequence of at least 2 positive ints "
                         f"(input, hidden..., output), e.g. (7, 256, 4); got {sizes!r}")
    return out


# ====================================================================== losses
def _check_pair(pred, target):
    pred = np.asarray(pred)
    if pred.dtype.kind != "f":
        pred = pred.astype(np.float64)
    target = np.asarray(target, dtype=pred.dtype)
    if pred.shape != target.shape or pred.size == 0:
        raise ValueError(f"pred and target must be non-empty arrays of the same shape, "
                         f"got pred {pred.shape} and target {target.shape}")
    return pred, target


def mse(pred, target):
    """Mean squared error: ``loss = mean((pred - target)**2)``, ``grad = 2 (pred - target) / n``.

    pred, target : arrays of the same shape (n elements in total). Returns
    ``(loss: float, grad: array like pred)``.
    """
    pred, target = _check_pair(pred, target)
    diff = pred - target
    loss = float(np.mean(diff * diff))
    diff *= 2.0 / diff.size
    return loss, diff


def l1(pred, target):
    """Mean absolute error, the paper's equation (2): ``loss = mean|pred - target|``.

    ``grad = sign(pred - target) / n``: the subgradient 0 is used where pred == target.
    Returns ``(loss: float, grad: array like pred)``.
    """
    pred, target = _check_pair(pred, target)
    diff = pred - target
    loss = float(np.mean(np.abs(diff)))
    grad = np.sign(diff)
    grad *= 1.0 / diff.size
    return loss, grad


def huber(pred, target, delta=1.0):
    """Huber loss: quadratic for small errors, linear (like L1) for large ones.

    With ``e = pred - target``: ``loss = mean(0.5 e**2 if |e| <= delta else
    delta (|e| - 0.5 delta))`` and ``grad = clip(e, -delta, delta) / n``.
    Returns ``(loss: float, grad: array like pred)``.
    """
    if not delta > 0:
        raise ValueError(f"delta must be a positive number, got {delta!r}")
    pred, target = _check_pair(pred, target)
    e = pred - target
    abs_e = np.abs(e)
    quadratic = np.minimum(abs_e, delta)
    # 0.5 q**2 + delta (|e| - q) equals both branches of the definition
    loss = float(np.mean(0.5 * quadratic * quadratic + delta * (abs_e - quadratic)))
    grad = np.clip(e, -delta, delta, out=e)
    grad *= 1.0 / e.size
    return loss, grad


LOSSES = {"mse": mse, "l1": l1, "huber": huber}
"""Loss functions by name, for configs: ``LOSSES["huber"](pred, target)``."""
