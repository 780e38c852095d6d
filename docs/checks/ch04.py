"""Checks for chapter 4 (Q-learning with an MLP): the (double) DQN target, and the target without a target network."""
import numpy as np

from checks import check, diagnose, missing
from qavoid import MLPQ


def _batch(seed, batch=50, obs_dim=5):
    """A random batch of next observations (B, obs_dim), rewards (B,) and terminal flags (B,) as floats."""
    rng = np.random.default_rng(seed)
    return rng.random((batch, obs_dim)), rng.normal(size=batch), (rng.random(batch) < 0.3).astype(float)


def _target(q_pick, q_value, r, d, gamma, scale, bootstrap=True):
    """scale r + gamma (1 - d) q_value[a*], a* = argmax of q_pick: the target of a given recipe."""
    value = q_value[np.arange(len(r)), np.argmax(q_pick, axis=1)]
    return scale * r + gamma * ((1.0 - d) if bootstrap else 1.0) * value


def _td_mistakes(qo, qt, r, d, gamma, scale, double):
    """What the typical wrong targets give on this batch, each with the sentence that names its mistake."""
    pick = qo if double else qt
    return [
        (_target(pick, qt, r, d, gamma, 1.0), f"the reward is not scaled: the target uses scale * reward (scale = {scale:g} here)"),
        (_target(pick, qt, r, d, gamma, scale, bootstrap=False), "a terminal step still bootstraps: multiply the next value by (1 - terminated)"),
        (_target(pick, qt, r, d, 1.0, scale), f"gamma is missing: the next value is discounted by gamma = {gamma:g}"),
        (_target(qo, qo, r, d, gamma, scale), "the online network values s': in both DQN and double DQN the target network gives the value"),
        (_target(qt, qt, r, d, gamma, scale),
         "this is plain DQN's target; double DQN lets the online network pick a* and the target network value it"),
        (_target(qo, qt, r, d, gamma, scale),
         "this is double DQN's target; plain DQN takes the target network's own max at s'"),
        (_target(qt, qo, r, d, gamma, scale), "the two networks are swapped: the online network picks a*, the target network values it"),
    ]


@check("td_target")
def check_td_target(my_td_target):
    """``my_td_target(q_online_next, q_target_next, reward, terminated, gamma, scale, double)`` vs MLPQ.td_target.

    The agent scales rewards by 0.01 (as ``MLPQ.for_world`` does) and its two networks differ, so
    that a target which leaves out the scale, the discount or the terminal flag, or mixes the
    networks up, differs from the library's; the reason names which of these it is.
    """
    agent = MLPQ(5, 3, hidden=(16,), seed=1, dtype="float64", reward_scale=0.01)
    agent.target.params[0][...] += 0.3  # make the two networks differ, so that mixing them up shows
    s2, r, d = _batch(4)
    for double in (False, True):
        agent.config.double_dqn = double
        c = agent.config
        qo, qt = agent.online(s2), agent.target(s2)
        mine = my_td_target(qo, qt, r, d, c.gamma, c.reward_scale, double)
        if missing(mine, "my_td_target(...)"):
            return False, missing(mine, "my_td_target(...)")
        if np.shape(mine) != r.shape:
            return False, f"your target has shape {np.shape(mine)}, expected {r.shape}: one number per transition"
        if not np.allclose(mine, agent.td_target(r, s2, d)):
            mistakes = [m for m in _td_mistakes(qo, qt, r, d, c.gamma, c.reward_scale, double)
                        if not np.allclose(m[0], agent.td_target(r, s2, d))]  # a mistake that changes nothing here is none
            kind = "double DQN (online network picks, target network values)" if double else "DQN (target network's max)"
            hint = diagnose(mine, mistakes) or f"expected {kind}: scale * reward + gamma * (1 - terminated) * value"
            return False, f"with double={double} your targets differ from MLPQ.td_target: {hint}"
    return True, "equals MLPQ.td_target on a random batch, for DQN and for double DQN"


@check("no_target_td")
def check_no_target_td(no_target_td):
    """``no_target_td(q_online_next, reward, terminated, gamma, scale)`` vs MLPQ(target_update="none").td_target."""
    solo = MLPQ(5, 3, hidden=(16,), target_update="none", double_dqn=False, seed=2, dtype="float64",
                reward_scale=0.01)
    s2, r, d = _batch(5)
    mine = no_target_td(solo.online(s2), r, d, solo.config.gamma, solo.config.reward_scale)
    if missing(mine, "no_target_td(...)"):
        return False, missing(mine, "no_target_td(...)")
    if not np.allclose(mine, solo.td_target(r, s2, d)):
        c, qo = solo.config, solo.online(s2)
        hint = diagnose(mine, [
            (_target(qo, qo, r, d, c.gamma, 1.0), f"the reward is not scaled: the target uses scale * reward (scale = {c.reward_scale:g} here)"),
            (_target(qo, qo, r, d, c.gamma, c.reward_scale, bootstrap=False), "a terminal step still bootstraps: multiply the next value by (1 - terminated)"),
            (_target(qo, qo, r, d, 1.0, c.reward_scale), f"gamma is missing: the next value is discounted by gamma = {c.gamma:g}"),
            (c.reward_scale * r + c.gamma * (1 - d) * qo.mean(axis=1), "the next value is the best action's, max over a' of Q(s', a'), not the mean"),
        ]) or ("without a target network the online network values s' itself: "
               "scale * reward + gamma * (1 - terminated) * max_a' Q_online(s', a')")
        return False, f"differs from MLPQ(target_update='none').td_target: {hint}"
    return True, "equals the target of an MLPQ without a target network: the online net chases its own estimate"
