"""Solutions to chapter 0's exercises, run through the same checks as the chapter's cells.

Run from anywhere: python docs/solutions/00-install.py (it puts docs/ on sys.path for `checks`).
"""
import math
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # docs/, where checks/ lives

from checks.ch00 import check_predict_pose, check_run_episode  # noqa: E402
from qavoid import Action  # noqa: E402


def predict_pose(pose, action, dt, speed, turn_rate):
    """Pose (x, y, heading) after one step of `action` from `pose`; metres and radians."""
    x, y, h = pose
    v = -speed if action == Action.REVERSE else speed
    w = {Action.LEFT: turn_rate, Action.RIGHT: -turn_rate}.get(Action(action), 0.0)
    if w == 0.0:
        return x + v * dt * math.cos(h), y + v * dt * math.sin(h), h
    h2 = h + w * dt
    return x + v / w * (math.sin(h2) - math.sin(h)), y - v / w * (math.cos(h2) - math.cos(h)), h2


def run_episode(world, policy, seed):
    """Run one episode; returns (sum of rewards, number of steps, info["collision"] at the end)."""
    obs, info = world.reset(seed=seed)
    total, steps = 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = world.step(policy(obs))
        total += reward
        steps += 1
        if terminated or truncated:
            return total, steps, info["collision"]


check_predict_pose(predict_pose)
check_run_episode(run_episode)
