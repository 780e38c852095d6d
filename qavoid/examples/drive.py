"""Drive a car round the town with a simple scripted policy, writing PNG frames and a GIF.

The policy is a hand-written reflex, no learning: steer towards the side whose sensors see
further, reverse when something is very close. It shows the World, its sensors and a crash.

    python -m qavoid.examples.drive                 # 300 steps on the train town, into ./out/drive
    python -m qavoid.examples.drive --layout test --policy random --steps 100
    python -m qavoid.examples.drive --fast          # a few steps (used by the test suite)

In a clone of the repository, ``python examples/drive.py`` runs this same script.
"""

import argparse
import pathlib

import numpy as np

from qavoid import Action, World
from qavoid.render import save_gif, save_png


def reflex(distances_m, angles):
    """Turn towards the freer side; reverse when the way ahead is closer than 3 m."""
    ahead = distances_m[np.argmin(np.abs(angles))]
    if ahead < 3.0:
        return Action.REVERSE
    left = distances_m[angles > 0].mean()
    right = distances_m[angles < 0].mean()
    if ahead > 15.0 and abs(left - right) < 4.0:
        return Action.FORWARD
    return Action.LEFT if left > right else Action.RIGHT


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layout", default="train", choices=["train", "test", "random"])
    parser.add_argument("--sensors", type=int, default=7, choices=[3, 5, 7])
    parser.add_argument("--policy", default="reflex", choices=["reflex", "random"])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--every", type=int, default=3, help="keep every k-th frame in the GIF")
    parser.add_argument("--out", default="out/drive")
    parser.add_argument("--fast", action="store_true", help="20 steps, for the test suite")
    args = parser.parse_args(argv)
    if args.fast:
        args.steps, args.every = 20, 5

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    world = World(layout=args.layout, sensors=args.sensors, seed=args.seed, render_mode="rgb_array")
    rng = np.random.default_rng(args.seed)
    obs, info = world.reset(seed=args.seed)
    frames, crashes, total = [world.render()], 0, 0.0
    for t in range(args.steps):
        if args.policy == "random":
            action = int(rng.integers(world.n_actions))
        else:
            action = reflex(info["distances"], world.sensor_angles)
        obs, reward, terminated, truncated, info = world.step(action)
        total += reward
        if t % args.every == 0 or terminated:
            frames.append(world.render())
        if terminated or truncated:
            crashes += terminated
            obs, info = world.reset()
    world.close()
    save_png(frames[0], out / "first.png")
    save_png(frames[-1], out / "last.png")
    save_gif(frames, out / "drive.gif", fps=10 / args.every)
    print(f"{args.steps} steps on '{args.layout}' with {args.sensors} sensors ({args.policy}): "
          f"return {total:.0f}, crashes {crashes}; wrote {out}/drive.gif and 2 PNG frames")


if __name__ == "__main__":
    main()
