"""Checks for chapter 4 (Q-learning with an MLP): the (double) DQN target, and the target without a target network."""
import numpy as np

from checks import check, missing
from qavoid import MLPQ


def _batch(seed, batch=50, obs_dim=5):
    """A random batch of next observations (B, obs_dim), rewards (B,) and terminal flags (B,) as floats."""
    rng = np.random.default_rng(seed)
    return rng.random((batch, obs_dim)), rng.normal(size=batch), (rng.random(batch) < 0.3).astype(float)


@check("td_target")
def check_td_target(my_td_target):
    """``my_td_target(q_online_next, q_target_next, reward, terminated, gamma, scale, double)`` vs MLPQ.td_target."""
    agent = MLPQ(5, 3, hidden=(16,), seed=1, dtype="float64")
    agent.target.params[0][...] += 0.3  # make the two networks differ, so that mixing them up shows
    s2, r, d = _batch(4)
    for double in (False, True):
        agent.config.double_dqn = double
        c = agent.config
        mine = my_td_target(agent.online(s2), agent.target(s2), r, d, c.gamma, c.reward_scale, double)
        if missing(mine, "my_td_target(...)"):
            return False, missing(mine, "my_td_target(...)")
        if np.shape(mine) != r.shape:
            return False, f"your target has shape {np.shape(mine)}, expected {r.shape}: one number per transition"
        if not np.allclose(mine, agent.td_target(r, s2, d)):
            kind = "double DQN (online network picks, target network values)" if double else "DQN (target network's max)"
            return False, f"with double={double} your targets differ from MLPQ.td_target; {kind}, times (1 - terminated)"
    return True, "equals MLPQ.td_target on a random batch, for DQN and for double DQN"


@check("no_target_td")
def check_no_target_td(no_target_td):
    """``no_target_td(q_online_next, reward, terminated, gamma, scale)`` vs MLPQ(target_update="none").td_target."""
    solo = MLPQ(5, 3, hidden=(16,), target_update="none", double_dqn=False, seed=2, dtype="float64")
    s2, r, d = _batch(5)
    mine = no_target_td(solo.online(s2), r, d, solo.config.gamma, solo.config.reward_scale)
    if missing(mine, "no_target_td(...)"):
        return False, missing(mine, "no_target_td(...)")
    if not np.allclose(mine, solo.td_target(r, s2, d)):
        return False, ("differs from MLPQ(target_update='none').td_target: without a target network the "
                       "online network values s' itself; scale the reward and bootstrap only where not terminated")
    return True, "equals the target of an MLPQ without a target network: the online net chases its own estimate"
