"""Make the figures of the docs and the README into docs/figures/, headless.

One function per figure; each returns the path it wrote.

    python docs/make_figures.py                 # all of them
    python docs/make_figures.py world_train     # just one (names below)

=================  ==========================  ==============================================
figure             file                        what it shows
=================  ==========================  ==============================================
world_train        world-train.png             the train town (the paper's Fig. 3), a car in it
world_test         world-test.png              the test town (Fig. 5): more, and varied, obstacles
sensor_fan         sensor-fan.png              close-up: 7 sensors, each a cone of 3 rays
drive_reflex       drive-reflex.gif            the hand-written reflex of the drive example driving
hud_frame          hud-frame.png               a follow-camera frame with the heads-up display
watch_frame        watch-frame.png             what ``qavoid watch`` shows: a Q-table's values
=================  ==========================  ==============================================

The trained car's GIF and Fig. 4 come from ``qavoid reproduce`` (see
docs/05-reproducing-the-paper.md), not from this script.
"""

import argparse
import os
import pathlib
import sys

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # off-screen: no display needed
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import numpy as np

from qavoid import World
from qavoid.render import Renderer, save_gif, save_png

HERE = pathlib.Path(__file__).resolve().parent
FIGURES = HERE / "figures"

# a car in the west arm of the train town's junction, heading east into the roundabout
FAN_POSE = (44.0, 53.2, 0.0)


def world_train(out=FIGURES):
    """The train town with a car at a seeded start: the paper's Fig. 3."""
    return _town("train", out / "world-train.png")


def world_test(out=FIGURES):
    """The test town with a car at a seeded start: the paper's Fig. 5."""
    return _town("test", out / "world-test.png")


def _town(layout, path):
    world = World(layout=layout, sensors=7, seed=0, render_mode="rgb_array")
    world.reset(seed=0)
    save_png(world.render(), path)
    world.close()
    return path


def sensor_fan(out=FIGURES, px_per_m=16.0):
    """Close-up of the car's 7 ultrasonic sensors, each drawn as the rays of its cone.

    The World reads each sensor as the minimum over ``rays_per_sensor`` rays spread across a
    ``cone_deg`` cone; here every ray is drawn to its own hit, so the fan of each sensor shows.
    """
    world = World(layout="train", sensors=7, seed=0)
    world.reset(options={"pose": FAN_POSE})
    k, cone = world.options["rays_per_sensor"], np.radians(world.options["cone_deg"])
    spread = np.linspace(-cone / 2, cone / 2, k) if k > 1 else np.zeros(1)
    ray_angles = (world.sensor_angles[:, None] + spread[None, :]).ravel()   # (7 k,) sensor-major
    x, y, h = FAN_POSE
    front = np.array([[x + world.car_length / 2 * np.cos(h), y + world.car_length / 2 * np.sin(h)]])
    ray_dist = world.scene.cast(front, h + ray_angles[None, :])               # (1, 7 k) metres
    renderer = Renderer(world.layout, px_per_m=px_per_m)
    frame = renderer.draw(np.array([FAN_POSE]), ray_angles, ray_dist, world.car_length, world.car_width)
    # crop a 30 m x 20 m window: 4 m behind the car to 26 m ahead of it
    (c0, r0), (c1, r1) = renderer.px([[x - 4.0, y + 10.0], [x + 26.0, y - 10.0]])
    r0, c0 = max(r0, 0), max(c0, 0)
    path = out / "sensor-fan.png"
    save_png(np.ascontiguousarray(frame[r0:r1, c0:c1]), path)
    world.close()
    return path


def _reflex():
    """The reflex policy of the drive example (qavoid/examples/drive.py: one copy of it)."""
    from qavoid.examples.drive import reflex

    return reflex


#: the start of the reflex GIF: a seed where the reflex drives all 120 steps (no crash, no step
#: back, never where it was two steps before), so the GIF never shows it stuck (tests check it)
REFLEX_SEED = 30


def drive_reflex(out=FIGURES, steps=120, every=2, seed=REFLEX_SEED):
    """A GIF of the reflex policy driving the train town (every 2nd step, 12 s of driving)."""
    reflex = _reflex()
    world = World(layout="train", sensors=7, seed=seed, render_mode="rgb_array")
    obs, info = world.reset(seed=seed)
    frames = [world.render()]
    for t in range(steps):
        obs, reward, terminated, truncated, info = world.step(reflex(info["distances"], world.sensor_angles))
        if t % every == 0 or terminated:
            frames.append(world.render())
        if terminated or truncated:
            obs, info = world.reset()
    world.close()
    path = out / "drive-reflex.gif"
    save_gif(frames, path, fps=10 / every)
    return path


class _Reflex:
    """The reflex as an agent (``act(obs)``): observations are readings / max_range."""

    def __init__(self, world):
        self.world, self.reflex = world, _reflex()

    def act(self, obs, explore=False):
        return self.reflex(np.asarray(obs) * self.world.max_range, self.world.sensor_angles)


def hud_frame(out=FIGURES, steps=25):
    """The reflex after ``steps`` steps on the test town: follow camera (60 m at 8 px/m) and HUD."""
    from qavoid.figures import drive_frames

    world = World(layout="test", sensors=7, seed=1, render_mode="rgb_array", view_m=60, px_per_m=8)
    frame = drive_frames(_Reflex(world), world, steps, seed=1, hud=True)[-1]
    world.close()
    path = out / "hud-frame.png"
    save_png(frame, path)
    return path


def watch_frame(out=FIGURES, iterations=10_000, steps=30):
    """A Q-table (3 sensors) trained for ``iterations`` on the train town, then driving the test
    town for ``steps`` steps, drawn as ``qavoid watch`` shows it (town, HUD, Q-value bars)."""
    from qavoid.play import watch_frames
    from qavoid.qtable import QTable
    from qavoid.training import train

    train_world = World(layout="train", sensors=3, seed=0)
    agent = QTable.for_world(train_world, epsilon_decay_steps=iterations // 2, seed=0)
    train(agent, train_world, iterations, seed=0, progress=False)
    frame = watch_frames(agent, World(layout="test", sensors=3, seed=1), steps, seed=1)[-1]
    path = out / "watch-frame.png"
    save_png(frame, path)
    return path


FIGURE_FUNCTIONS = {f.__name__: f for f in (world_train, world_test, sensor_fan, drive_reflex, hud_frame,
                                            watch_frame)}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", metavar="NAME",
                        help=f"figures to make (default: all): {', '.join(FIGURE_FUNCTIONS)}")
    parser.add_argument("--out", default=str(FIGURES), help="output directory (default docs/figures)")
    args = parser.parse_args(argv)
    unknown = [n for n in args.names if n not in FIGURE_FUNCTIONS]
    if unknown:
        parser.error(f"unknown figure(s) {unknown}; choose from {', '.join(FIGURE_FUNCTIONS)}")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name in args.names or FIGURE_FUNCTIONS:
        path = FIGURE_FUNCTIONS[name](out)
        print(f"{name:13s} {path} ({path.stat().st_size / 1024:.0f} KB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
