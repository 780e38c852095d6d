"""MLPQ.learn (the preallocated LearningStep) against the textbook step of chapter 4, written out here.

The textbook step takes the clear pieces, each tested on its own against hand-computed values:
``ReplayBuffer.sample``, ``MLPQ.td_target``, ``MLP.forward`` / ``MLP.backward``, the losses of
``qavoid.mlp``, and the optimisers' update rules as their papers write them (below, one array at
a time, with Adam's bias-corrected ``m_hat`` and ``v_hat``). Two agents made alike, one learning
each way from the same replay contents, must hold the same weights after every step: to float64
rounding in float64, to float32 rounding in float32.
"""
import functools
import itertools
import math

import numpy as np
import pytest

from qavoid.mlp import LOSSES, huber
from qavoid.mlpq import MLPQ


class TextbookOptimiser:
    """The update rules of SGD, momentum, RMSprop and Adam, per array, as the papers write them."""

    def __init__(self, kind, params, lr):
        self.kind, self.lr, self.t = kind, lr, 0
        self.m = [np.zeros(p.shape) for p in params]
        self.v = [np.zeros(p.shape) for p in params]

    def step(self, params, grads):
        self.t += 1
        for p, g, m, v in zip(params, grads, self.m, self.v):
            g = g.astype(np.float64)
            if self.kind == "sgd":
                p -= self.lr * g
            elif self.kind == "momentum":               # v = 0.9 v + g;  p -= lr v
                v[...] = 0.9 * v + g
                p -= self.lr * v
            elif self.kind == "rmsprop":                # s = 0.99 s + 0.01 g^2;  p -= lr g / (sqrt(s) + eps)
                v[...] = 0.99 * v + 0.01 * g * g
                p -= self.lr * g / (np.sqrt(v) + 1e-8)
            else:                                       # Adam, Kingma & Ba's Algorithm 1
                m[...] = 0.9 * m + 0.1 * g
                v[...] = 0.999 * v + 0.001 * g * g
                m_hat = m / (1 - 0.9 ** self.t)
                v_hat = v / (1 - 0.999 ** self.t)
                p -= self.lr * m_hat / (np.sqrt(v_hat) + 1e-8)


def textbook_learn(agent, optimiser, loss_fn):
    """One learning step of Algorithm 2 from the clear pieces; returns (loss, whether the gradient was clipped)."""
    c = agent.config
    batch = agent.replay.sample(c.batch_size)
    td_target = agent.td_target(batch.reward, batch.next_obs, batch.terminated)
    q = agent.online.forward(batch.obs)
    rows = np.arange(len(q))
    loss, dq_taken = loss_fn(q[rows, batch.action], td_target)
    dq = np.zeros_like(q)
    dq[rows, batch.action] = dq_taken
    grads = [g.astype(np.float64) for g in agent.online.backward(dq)]
    norm = np.sqrt(sum((g * g).sum() for g in grads))
    clipped = bool(c.grad_clip) and norm > c.grad_clip
    if clipped:
        grads = [g * (c.grad_clip / norm) for g in grads]
    optimiser.step(agent.online.params, grads)
    agent.updates += 1
    if c.target_update == "hard" and agent.updates % c.target_update_every == 0:
        for tp, p in zip(agent.target.params, agent.online.params):
            tp[...] = p
    elif c.target_update == "polyak":
        for tp, p in zip(agent.target.params, agent.online.params):
            tp[...] = (1 - c.tau) * tp + c.tau * p
    return loss, clipped


def twin_agents(**fields):
    """Two alike agents whose replay buffers hold the same 500 random transitions (5% crashes)."""
    rng = np.random.default_rng(3)
    n, obs_dim = 500, 5
    data = (rng.random((n, obs_dim)), rng.integers(0, 3, n), np.where(rng.random(n) < 0.05, -500.0, 5.0),
            rng.random((n, obs_dim)), rng.random(n) < 0.05)
    agents = []
    for _ in range(2):
        agent = MLPQ(obs_dim, 3, buffer_size=1_000, reward_scale=0.01, seed=7, **fields)
        agent.replay.add_batch(*data)
        agents.append(agent)
    return agents


def assert_same_learning(fast, slow, steps, rtol, atol, loss_fn=None):
    c = slow.config
    if not hasattr(slow, "textbook_optimiser"):   # kept across calls, as fast.optimiser is
        slow.textbook_optimiser = TextbookOptimiser(c.optimiser, slow.online.params, c.lr)
    optimiser = slow.textbook_optimiser
    loss_fn = loss_fn or LOSSES[c.loss]
    clipped = 0
    for step in range(steps):
        fast_loss = fast.learn()
        slow_loss, was_clipped = textbook_learn(slow, optimiser, loss_fn)
        clipped += was_clipped
        assert math.isclose(fast_loss, slow_loss, rel_tol=rtol, abs_tol=atol), (step, fast_loss, slow_loss)
        if step % 5 and step != steps - 1:   # the weights every 5 steps: a difference only grows
            continue
        for net in ("online", "target"):
            a, b = (np.concatenate([p.ravel() for p in getattr(agent, net).params]) for agent in (fast, slow))
            np.testing.assert_allclose(a, b, rtol=rtol, atol=atol, err_msg=f"{net} W1, b1, ..., step {step}")
    assert fast.updates == slow.updates
    return clipped


SETTINGS = list(itertools.product([True, False], ["hard", "polyak", "none"], [0.05, None]))


@pytest.mark.parametrize("loss", sorted(LOSSES))
@pytest.mark.parametrize("optimiser", ["sgd", "momentum", "rmsprop", "adam"])
def test_the_learning_step_is_the_textbook_step_to_float64_rounding(loss, optimiser):
    # two hidden layers, so that the backward pass goes through a hidden-to-hidden layer too
    for double_dqn, target_update, grad_clip in SETTINGS:
        fast, slow = twin_agents(hidden=(16, 8), batch_size=20, dtype="float64", loss=loss, optimiser=optimiser,
                                 lr=1e-2, double_dqn=double_dqn, target_update=target_update,
                                 target_update_every=7, tau=0.1, grad_clip=grad_clip)
        clipped = assert_same_learning(fast, slow, steps=24, rtol=1e-7, atol=1e-9)
        # a clipping limit that never bites would test nothing
        assert (clipped > 0) == (grad_clip is not None), (double_dqn, target_update, grad_clip)


@pytest.mark.parametrize("loss", sorted(LOSSES))
@pytest.mark.parametrize("optimiser", ["sgd", "adam"])
def test_the_learning_step_at_the_papers_size_is_the_textbook_step_to_float32_rounding(loss, optimiser):
    # 5-256-3 in float32, batch 100: the sizes and dtype the library trains with
    fast, slow = twin_agents(loss=loss, optimiser=optimiser)
    assert fast.online.dtype == np.float32 and fast.config.hidden == (256,)
    assert_same_learning(fast, slow, steps=40, rtol=1e-4, atol=2e-6)


def test_a_linear_network_and_a_users_own_loss_learn_as_the_textbook_says():
    delta_half = functools.partial(huber, delta=0.5)
    fast, slow = twin_agents(hidden=(), batch_size=10, dtype="float64")
    fast.loss_fn = slow.loss_fn = delta_half
    assert_same_learning(fast, slow, steps=30, rtol=1e-7, atol=1e-9, loss_fn=delta_half)


def test_a_new_batch_size_in_the_config_takes_effect_at_the_next_step():
    fast, slow = twin_agents(hidden=(8,), batch_size=10, dtype="float64")
    assert_same_learning(fast, slow, steps=5, rtol=1e-7, atol=1e-9)
    fast.config.batch_size = slow.config.batch_size = 33
    assert_same_learning(fast, slow, steps=5, rtol=1e-7, atol=1e-9)
