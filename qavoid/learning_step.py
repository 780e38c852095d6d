"""MLPQ's learning step in the fewest numpy passes: the textbook step of chapter 4, preallocated.

Chapter 4 writes one learning step as the textbook does::

    batch = replay.sample(B)
    td_target = agent.td_target(batch.reward, batch.next_obs, batch.terminated)
    q = online.forward(batch.obs)
    loss, dq_taken = huber(q[rows, batch.action], td_target);  dq[rows, batch.action] = dq_taken
    grads = online.backward(dq);  clip_grad_norm(grads, clip);  optimiser.step(grads)

At the paper's sizes (7-256-4, batch 100) its arrays hold at most 51,200 numbers, so what it
costs is not arithmetic but the number of numpy calls and the fresh arrays each one makes.
:class:`LearningStep` computes the same numbers with every array made once, ahead of time:

- **One forward pass for s and s'.** The online network's values on ``obs`` (for the loss)
  and on ``next_obs`` (double DQN's argmax) come from one stacked (2B, n_in) batch.
- **Biases inside the products.** In the agent's flat parameter vector each ``b`` follows
  its ``W``, so ``[W; b]`` is one (fan_in + 1, fan_out) array; a layer's input carries a
  column of ones, and ``[A, 1] @ [W; b]`` adds the bias in the product. Backward,
  ``[A, 1].T @ dZ`` gives ``dW`` and ``db = dZ.sum(axis=0)`` in one product too.
- **ReLU in place.** ``A = max(Z, 0)`` is written over ``Z``, as ``np.maximum`` of ``Z`` and
  an array of zeros of its shape (numpy's maximum against a scalar takes a loop about twice
  as slow); backward takes ``g'(Z)`` as ``A > 0`` (the same as ``Z > 0``) into a preallocated mask.
- **Few arrays.** The s' rows of each layer's input serve three passes in turn: the online
  network's values on s', then the target network's, then ``g'(Z)`` of the s rows in
  backward. The step's arrays share the CPU's caches with the World's step in ``train``.
- **The taken actions by flat index.** ``Q[rows, action]`` is ``Q.ravel()[rows * n + action]``,
  and so is the scatter of ``dq``.
- **Huber in three passes.** With ``c = clip(e, -delta, delta)``, the loss
  ``0.5 c**2 + delta (|e| - |c|)`` equals ``c * (e - c / 2)``, so the mean is
  ``(c . e - c . c / 2) / B``, two dot products, and the gradient is ``c / B``.
- **No checks inside.** The arrays are the agent's own and have the right shapes by
  construction; the public methods that took them in (``observe``, ``add``) checked them.

The optimiser's update and the gradient clipping are the library's own (on the one flat
vector, so one pass each). The results equal the textbook step's to float32 rounding: the
sums are taken in a different order (tests/test_learning_step.py compares the two for every loss,
optimiser, target and clipping setting).
"""

import numpy as np

from qavoid.mlp import huber, l1, mse


class LearningStep:
    """The preallocated arrays of one learning step of ``agent`` (an MLPQ), for minibatches of ``batch_size``.

    ``run()`` draws a minibatch from ``agent.replay``, computes the loss and the gradient of
    the online network into ``agent._flat_grads``, clips it and applies the optimiser;
    returns the loss (a float). The agent counts the step and updates the target network.
    Settings that may change between steps (``gamma``, ``reward_scale``, ``double_dqn``,
    ``grad_clip``) are read from ``agent.config`` at every step.
    """

    def __init__(self, agent, batch_size):
        net = agent.online
        self.agent, self.batch_size = agent, batch_size
        B, dtype, sizes = batch_size, net.dtype, net.sizes
        n_in, n_out = sizes[0], sizes[-1]
        self.scalar = dtype.type   # constants as numpy scalars of the network's dtype
        self.zero = self.scalar(0.0)
        # [W; b] of every layer, as views into the flat vectors (params, grads, target params)
        w = _layer_views(agent._flat_params, sizes)
        dw = _layer_views(agent._flat_grads, sizes)
        w_target = _layer_views(agent._target_flat, sizes)
        # inputs of every layer with their column of ones: rows 0..B-1 for s, B..2B-1 for s'
        # (which serve three passes in turn: see the module docstring, "Few arrays")
        a = [_with_ones(2 * B, n, dtype) for n in sizes[:-1]]
        a_target = [x[B:] for x in a]
        zeros = [np.zeros((2 * B, n + 1), dtype) for n in sizes[1:-1]]   # what relu compares with
        self.q = np.empty((2 * B, n_out), dtype)
        self.q_target = np.empty((B, n_out), dtype)
        self.dq = np.zeros((B, n_out), dtype)
        da = [np.empty((B, n + 1), dtype) for n in sizes[1:-1]]     # dA of each hidden layer
        # g'(Z) of each hidden layer as 0.0 / 1.0 in the network's dtype: multiplying by a
        # float array is one SIMD pass, by a bool array a cast per element (several times slower).
        # Its last column, over the ones, is 1.0 = (1 > 0): the ones stay.
        mask = a_target[1:]
        # [W; b].T of every layer but the first, contiguous: dA = dZ @ [W; b].T from a
        # contiguous copy (made at each step) is faster than from the transposed view
        self.w_t = [(np.empty((w_l.shape[1], w_l.shape[0]), dtype), w_l.T) for w_l in w[1:]]
        # every view the step uses, made once (see _forward_pass; backward: product, [A, 1].T, dZ, [dW; db], hidden)
        self.online_pass = {rows: _forward_pass([x[:rows] for x in a], w, self.q[:rows], [z[:rows] for z in zeros])
                            for rows in (B, 2 * B)}
        self.target_pass = _forward_pass(a_target, w_target, self.q_target, [z[B:] for z in zeros])
        self.backward_pass = []
        for l in range(len(w) - 1, -1, -1):
            dz = self.dq if l == len(w) - 1 else da[l][:, :-1]
            hidden = (self.w_t[l - 1][0], da[l - 1], mask[l - 1], a[l][:B]) if l > 0 else None
            self.backward_pass.append((np.dot if dz is self.dq else np.matmul, a[l][:B].T, dz, dw[l], hidden))
        self.gathered = np.empty((2 * B, n_in), agent.replay.obs.dtype)   # s then s', as the replay stores them
        self.gathered_obs, self.gathered_next_obs = self.gathered[:B], self.gathered[B:]
        self.inputs = a[0][:, :n_in]                   # the network's inputs, beside their ones
        self.q_flat, self.q_next, self.q_next_flat = self.q.ravel(), self.q[B:], self.q[B:].ravel()
        self.q_target_flat, self.dq_flat = self.q_target.ravel(), self.dq.ravel()
        self.row_start = np.arange(B) * n_out          # flat index of (row, 0) in q and dq
        self.taken = np.empty(B, np.int64)             # flat index of (row, action)
        self.next_taken = np.empty(B, np.int64)        # flat index of (row, a*) in q_target
        self.action = np.empty(B, np.int64)
        self.reward = np.empty(B, np.float32)
        self.terminated = np.empty(B, np.float32)
        self.td_target = np.empty(B, dtype)
        self.next_value = np.empty(B, dtype)
        self.scaled_reward = np.empty(B, dtype)
        self.q_taken = np.empty(B, dtype)
        self.error = np.empty(B, dtype)
        self.grad = np.empty(B, dtype)
        self.grads = [agent._flat_grads]

    # ------------------------------------------------------------------ the step
    def run(self):
        agent, c, B = self.agent, self.agent.config, self.batch_size
        replay = agent.replay
        idx = replay.rng.integers(0, replay.size, size=B)     # the draw ReplayBuffer.sample makes
        # ndarray.take, not np.take: the same call without np.take's Python wrapper (1 us each);
        # mode "wrap" writes into ``out`` unbuffered (the indices are in range anyway). Gathering
        # into contiguous rows and copying them next to the ones once is faster than gathering
        # into the strided columns.
        replay.obs.take(idx, 0, self.gathered_obs, "wrap")
        replay.next_obs.take(idx, 0, self.gathered_next_obs, "wrap")
        np.copyto(self.inputs, self.gathered)            # (casts to float64 for a float64 network)
        action, reward, terminated = self.action, self.reward, self.terminated
        replay.action.take(idx, None, action, "wrap")
        replay.reward.take(idx, None, reward, "wrap")
        replay.terminated.take(idx, None, terminated, "wrap")
        if agent.mirror_tables is not None:   # config mirror: about half the transitions seen in a mirror
            self._mirror_half(agent)

        # forward: the online network on s and s' at once (s alone if only the target
        # network looks at s'), the target network on s'
        shared, double_dqn = agent.target is agent.online, c.double_dqn
        self._forward(self.online_pass[2 * B if double_dqn or shared else B])
        if shared:
            q_target, q_target_flat = self.q_next, self.q_next_flat
        else:
            self._forward(self.target_pass)
            q_target, q_target_flat = self.q_target, self.q_target_flat

        # td_target = reward_scale * r + gamma * (1 - terminated) * Q_target(s', a*)
        next_value, y = self.next_value, self.td_target
        if double_dqn:   # a* by the online network, valued by the target network
            np.add(self.q_next.argmax(axis=1), self.row_start, out=self.next_taken)
            q_target_flat.take(self.next_taken, None, next_value, "wrap")
        else:
            q_target.max(axis=1, out=next_value)
        np.subtract(1.0, terminated, out=y)
        y *= float(c.gamma)         # a Python float: numpy takes it in the network's dtype, as td_target
        y *= next_value
        np.multiply(reward, self.scalar(c.reward_scale), out=self.scaled_reward)   # float32 r, in the net's dtype
        y += self.scaled_reward

        # the loss on the taken actions, and dLoss/dq (zero for the other actions)
        taken, q_taken, e = self.taken, self.q_taken, self.error
        np.add(action, self.row_start, out=taken)
        self.q_flat.take(taken, None, q_taken, "wrap")   # Q(s, a)
        np.subtract(q_taken, y, out=e)
        loss = self._loss(q_taken, y, e)
        self.dq.fill(0.0)
        self.dq_flat[taken] = self.grad

        self._backward()
        grads, clip = self.grads, c.grad_clip
        if clip:
            total_norm = float(np.dot(grads[0], grads[0])) ** 0.5   # as clip_grad_norm computes it
            if total_norm > clip:
                grads[0] *= clip / total_norm
        if c.lr_end is not None:              # the step size's schedule: lr down to lr_end, linearly
            agent.optimiser.lr = c.lr + min(1.0, agent.steps / c.lr_decay_steps) * (c.lr_end - c.lr)
        agent.optimiser._step(grads)
        return loss

    def _mirror_half(self, agent):
        """Mirror each gathered transition left-right with probability 1/2 (drawn with the agent's
        generator): readings reversed within each stacked reading, LEFT and RIGHT swapped.

        The World is the same seen in a mirror: a car whose right sensors read what its left
        ones did, turning RIGHT where it turned LEFT, earns the same rewards, so the network
        learns both sides of every situation it met.
        """
        order, swap = agent.mirror_tables
        m = agent.rng.random(self.batch_size) < 0.5
        g = self.gathered                                  # s and s' stacked: (2 B, obs_dim)
        np.copyto(g, g.take(order, 1), where=np.concatenate([m, m])[:, None])
        np.copyto(self.action, swap.take(self.action), where=m)

    def _forward(self, layers):
        """One forward pass: each layer's output into the next one's input, the Q-values into the last output."""
        for product, a, w, z, relu in layers:
            product(a, w, out=z)                            # Z = [A, 1] @ [W; b]
            if relu is not None:
                z_with_ones, zeros = relu
                np.maximum(z_with_ones, zeros, out=z_with_ones)   # relu in place (the ones stay 1)

    def _backward(self):
        """dLoss/d[W; b] of every layer into the flat gradient, from dLoss/dq of the s rows in ``self.dq``."""
        zero = self.zero
        for w_t, w_view in self.w_t:                        # before the update changes [W; b]
            np.copyto(w_t, w_view)
        for product, a_t, dz, dw, hidden in self.backward_pass:
            product(a_t, dz, out=dw)                        # [dW; db] = [A, 1].T @ dZ
            if hidden is not None:
                w_t, da, mask, a = hidden
                np.matmul(dz, w_t, out=da)                  # dA = dZ @ [W; b].T (last column unused)
                np.greater(a, zero, out=mask)               # relu'(Z) = (Z > 0) = (A > 0), as 1.0 / 0.0
                da *= mask                                  # dZ of the layer below: da[:, :-1]

    def _loss(self, q_taken, y, e):
        """The mean loss of the TD errors ``e = q_taken - y``; its gradient dLoss/dq_taken into ``self.grad``."""
        loss_fn, n, grad = self.agent.loss_fn, e.size, self.grad
        if loss_fn is huber:
            np.minimum(e, 1.0, out=grad)                    # c = clip(e, -delta, delta), delta = 1
            np.maximum(grad, -1.0, out=grad)
            loss = (float(np.dot(grad, e)) - 0.5 * float(np.dot(grad, grad))) / n
            grad *= 1.0 / n
        elif loss_fn is mse:
            loss = float(np.dot(e, e)) / n
            np.multiply(e, 2.0 / n, out=grad)
        elif loss_fn is l1:
            np.sign(e, out=grad)
            loss = float(np.dot(grad, e)) / n               # sign(e) . e = sum |e|
            grad *= 1.0 / n
        else:   # a loss function of the user's: the (loss, grad) protocol of qavoid.mlp
            loss, g = loss_fn(q_taken, y)
            grad[...] = g
        return float(loss)


def _layer_views(flat, sizes):
    """``[W; b]`` of every layer as (fan_in + 1, fan_out) views into the flat parameter vector."""
    views, offset = [], 0
    for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
        n = (fan_in + 1) * fan_out
        views.append(flat[offset:offset + n].reshape(fan_in + 1, fan_out))
        offset += n
    return views


def _forward_pass(inputs, weights, out, zeros):
    """The views of one forward pass: ``(product, input, [W; b], output, (output with its ones, zeros) or None)`` per layer.

    The output of a hidden layer is the next layer's input without its column of ones
    (``np.matmul`` writes into that strided view), and its ReLU is taken on the whole input,
    ones included, against zeros of its shape; the last layer writes the Q-values into
    ``out`` (contiguous, where ``np.dot`` is a little faster).
    """
    layers = []
    for l, w in enumerate(weights):
        if l == len(weights) - 1:
            layers.append((np.dot, inputs[l], w, out, None))
        else:
            nxt = inputs[l + 1]
            layers.append((np.matmul, inputs[l], w, nxt[:, :-1], (nxt, zeros[l])))
    return layers


def _with_ones(rows, n, dtype):
    """A (rows, n + 1) array whose last column is 1: a layer input that adds the bias in the product."""
    a = np.empty((rows, n + 1), dtype)
    a[:, -1] = 1.0
    return a
