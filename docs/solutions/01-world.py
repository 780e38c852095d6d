"""Solutions to chapter 1's exercises, run through the same checks as the chapter's cells.

Run from anywhere: python docs/solutions/01-world.py (it puts docs/ on sys.path for `checks`).
"""
import math
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # docs/, where checks/ lives

from checks.ch01 import check_ray_circle, check_turning_circle  # noqa: E402


def ray_circle(px, py, angle, cx, cy, r):
    """Distance (m) from (px, py) along direction `angle` (rad) to the circle (cx, cy, r); 0 inside, None on a miss."""
    dx, dy = math.cos(angle), math.sin(angle)
    fx, fy = cx - px, cy - py
    b = fx * dx + fy * dy          # how far along the ray the centre's foot point lies
    g = fx * fx + fy * fy - r * r  # > 0: the start is outside the circle
    if g <= 0:
        return 0.0
    disc = b * b - g
    if disc < 0 or b < 0:          # the ray passes the circle, or points away from it
        return None
    return b - math.sqrt(disc)     # the nearer of the two roots


def predict(steps, v=10.0, w=1.5, dt=0.1):
    """(x, y) in metres after `steps` LEFT steps from (0, 70), heading north."""
    r, h = v / w, w * dt * steps
    return -r * (1 - math.cos(h)), 70.0 + r * math.sin(h)


check_ray_circle(ray_circle)
check_turning_circle(predict)
