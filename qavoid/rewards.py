"""The World's rewards: the paper's (+5 a step, -500 a crash) and the progress reward.

numpy only. :func:`step_reward` gives the reward of a crash-free step; every crash costs
:data:`REWARD_CRASH` and ends the episode.
"""
import numpy as np

REWARD_STEP = 5.0       # every step without a crash (paper, section 3)
REWARD_CRASH = -500.0   # a crash (obstacle, border, another car, a pedestrian); ends the episode

#: the reward functions of option ``reward``; both cost REWARD_CRASH for a crash
REWARDS = ("paper", "progress")

#: under reward "progress", a metre driven backwards costs this many metres of forward progress
REVERSE_COST = 4.0


def step_reward(reward, v, w, dt, speed, turn_rate, reward_reverse=REWARD_STEP):
    """The reward of a crash-free step at forward speed ``v`` (m/s) and yaw rate ``w`` (rad/s).

    ``"paper"``: +5 whatever the car did (``reward_reverse`` when it drove backwards).

    ``"progress"``: +5 per step's worth of *progress*: the metres driven forwards, minus
    ``REVERSE_COST`` (4) times the metres driven backwards, minus the distance a turn of the
    same angle takes at the tightest turning radius ``speed / turn_rate``::

        progress_m = max(v, 0) * dt - REVERSE_COST * max(-v, 0) * dt - (speed / turn_rate) * |w| * dt
        reward     = 5 * progress_m / (speed * dt)

    FORWARD earns +5, REVERSE -20 (so a forward-back pair loses 15: rocking is worse than doing
    nothing), a full-lock LEFT or RIGHT earns 0 (so circling in place earns 0), standing still
    earns 0. Only driving on along the roads pays; reversing still beats a crash (-500), so the
    car backs away when it must. Works on arrays (the batched step uses it once per action).
    """
    if reward == "paper":
        return np.where(np.asarray(v) < 0, reward_reverse, REWARD_STEP)
    v = np.asarray(v, dtype=np.float64)
    moved = np.where(v < 0, REVERSE_COST * v, v) / speed   # forward metres, reverse at 4x, per speed * dt
    turned = np.abs(w) / turn_rate if turn_rate > 0 else 0.0   # with no turning, w is always 0
    return REWARD_STEP * (moved - turned)
