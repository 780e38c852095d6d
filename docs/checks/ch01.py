"""Checks for chapter 1 (the urban World): a ray against a circle, and the turning circle."""
import math

import numpy as np

from checks import check, missing
from qavoid import Action, World
from qavoid.geometry import cast_rays


@check("ray_circle")
def check_ray_circle(ray_circle, trials=200, max_range=30.0):
    """Compare ``ray_circle(px, py, angle, cx, cy, r)`` with qavoid.geometry.cast_rays on random rays."""
    rng = np.random.default_rng(1)
    for _ in range(trials):
        p = rng.uniform(-10, 10, 2)
        a = float(rng.uniform(-math.pi, math.pi))
        c = np.append(rng.uniform(-10, 10, 2), rng.uniform(0.2, 4))
        mine = ray_circle(float(p[0]), float(p[1]), a, *(float(v) for v in c))
        ref = float(cast_rays(p[None], [[a]], np.zeros((0, 4)), c[None], max_range)[0, 0])
        shown = "None" if mine is None else f"{mine:.4f}"
        got = max_range if mine is None else min(float(mine), max_range)
        if abs(got - ref) > 1e-9:
            expected = "a miss (None)" if ref == max_range else f"{ref:.4f}"
            return False, (f"for a ray from ({p[0]:.2f}, {p[1]:.2f}) at {a:.3f} rad and a circle of radius "
                           f"{c[2]:.2f} at ({c[0]:.2f}, {c[1]:.2f}) you return {shown}, expected {expected}"
                           + ("; a miss must return None only when the ray passes the circle or points away"
                              if mine is None else ""))
    return True, f"agrees with cast_rays to 1e-9 on {trials} random rays and circles"


@check("turning_circle")
def check_turning_circle(predict, steps=(1, 2, 3)):
    """``predict(steps)`` -> (x, y) after that many LEFT steps from (0, 70) facing north; compare with World."""
    for n in steps:
        mine = predict(n)
        if missing(mine, f"predict({n})"):
            return False, missing(mine, f"predict({n})")
        world = World(layout="train", sensors=7)
        world.reset(options={"pose": (0.0, 70.0, math.pi / 2)})
        for _ in range(n):
            world.step(Action.LEFT)
        x, y, _ = world.pose
        px, py = (float(v) for v in mine)
        if abs(x - px) > 1e-9 or abs(y - py) > 1e-9:
            return False, (f"after {n} LEFT steps you predict ({px:.3f}, {py:.3f}), the car is at ({x:.3f}, {y:.3f}); "
                           f"the centre of the turn is r = v / w to the car's left, at (-r, 70)")
    return True, f"matches the World after {', '.join(map(str, steps))} LEFT steps to 1e-9"
