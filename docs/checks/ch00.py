"""Checks for chapter 0 (install and conventions): the arc equations and the agent-environment loop."""
import math

import numpy as np

from checks import check, missing
from qavoid import World


@check("predict_pose")
def check_predict_pose(predict_pose, trials=200):
    """Compare ``predict_pose(pose, action, dt, speed, turn_rate)`` with World.step from random poses."""
    world = World(layout="test", sensors=5, seed=7)
    rng = np.random.default_rng(7)
    for trial in range(trials):
        _, info = world.reset(seed=trial)
        action = int(rng.integers(4))
        pose = tuple(float(v) for v in info["pose"])
        mine = predict_pose(pose, action, world.dt, world.speed, world.turn_rate)
        if missing(mine, "predict_pose(...)"):
            return False, missing(mine, "predict_pose(...)")
        x, y, h = world.step(action)[4]["pose"]
        px, py, ph = (float(v) for v in mine)
        dh = (h - ph + math.pi) % (2 * math.pi) - math.pi  # headings are wrapped to [-pi, pi)
        worst = max(abs(x - px), abs(y - py), abs(dh))
        if worst > 1e-9:
            return False, (f"from pose ({pose[0]:.2f}, {pose[1]:.2f}, {pose[2]:.3f}) with action {action} "
                           f"you predict ({px:.4f}, {py:.4f}, {ph:.4f}), the World drives to "
                           f"({x:.4f}, {y:.4f}, {h:.4f}); check the sign of w for LEFT/RIGHT and v for REVERSE")
    return True, f"matches World.step to 1e-9 from {trials} random poses and actions"


def _rocking(obs):
    """Forward, back, forward, ...: a policy that never crashes, so its episode ends at the time limit."""
    _rocking.t = getattr(_rocking, "t", 0) + 1
    return 0 if _rocking.t % 2 else 1  # FORWARD, REVERSE


@check("run_episode")
def check_run_episode(run_episode, seeds=10):
    """Run ``run_episode(world, policy, seed)`` with a random policy over ``seeds`` seeds, then with a
    policy that never crashes (rocking on the spot, so the episode must end by truncation at
    ``world.max_steps``); the return must follow the reward rule (+5 a step, -500 on a crash)."""
    world = World(layout="train", sensors=3, seed=0)
    rng = np.random.default_rng(1)
    runs = [(seed, "a random policy", lambda obs: int(rng.integers(4))) for seed in range(seeds)]
    runs.append((seeds, "a policy that never crashes (rocking)", _rocking))
    for seed, who, policy in runs:
        _rocking.t = 0
        try:
            out = run_episode(world, policy, seed)
        except RuntimeError as exc:
            if "episode has ended" in str(exc):
                return False, (f"seed {seed}, {who}: your loop stepped on after the episode ended; with no crash "
                               f"the World ends it by truncation at world.max_steps = {world.max_steps}: stop when "
                               f"terminated or truncated")
            raise
        if missing(out, "run_episode(...)"):
            return False, missing(out, "run_episode(...)")
        ret, steps, collision = out
        expected = 5.0 * steps if collision is None else 5.0 * (steps - 1) - 500.0
        if collision is None and steps != world.max_steps:
            return False, (f"seed {seed}, {who}: no crash but {steps} steps: an episode without a crash "
                           f"ends at the time limit, world.max_steps = {world.max_steps}; count every step() call")
        if ret != expected:
            return False, (f"seed {seed}, {who}: {steps} steps ending in {collision!r} must return {expected:.0f} "
                           f"(+5 a step, -500 instead of +5 on the crash), yours returned {ret}: "
                           f"add every step's reward, the last one included")
    return True, (f"returns, step counts and collisions follow the reward rule over {seeds} seeds with random "
                  f"crashes, and an episode without a crash ends at world.max_steps = {world.max_steps}")
