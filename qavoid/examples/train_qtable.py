"""Train the tabular Q-learner (Algorithm 1) on the train town, test it, save it and its TD-error curve.

    python -m qavoid.examples.train_qtable                    # 7 sensors, 100,000 iterations (a few seconds)
    python -m qavoid.examples.train_qtable --sensors 3 --bins 3 8 15
    python -m qavoid.examples.train_qtable --fast             # used by the test suite

Writes to --out: qtable.npz (QTable.load reads it), history.npz and loss.png (moving
average of |TD error|, the tabular counterpart of the MLP's loss), and prints part of the
learned policy as text.
"""
import argparse
import pathlib

import numpy as np

from qavoid import BatchWorld, QTable, World, evaluate
from qavoid import train
from qavoid.world import REWARDS
from qavoid.qtable import DEFAULT_EDGES_M


def plot_td_error(history, path, window=1000):
    """Save the moving average of |TD error| per update."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise SystemExit("the plot needs matplotlib: pip install matplotlib") from exc
    errors = np.abs(history.loss[np.isfinite(history.loss)])
    window = max(1, min(window, len(errors) // 5))
    smooth = np.convolve(errors, np.ones(window) / window, mode="valid")
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    ax.plot(np.arange(window - 1, len(errors)), smooth, color="tab:blue")
    ax.set(xlabel="iteration", ylabel=f"|TD error| (moving average of {window})", yscale="log",
           title="Q-table training")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sensors", type=int, default=7, choices=[3, 5, 7])
    parser.add_argument("--bins", type=float, nargs="+", default=list(DEFAULT_EDGES_M),
                        help="distance bin edges in metres, shared by all sensors (default: 3 8)")
    parser.add_argument("--reward", choices=REWARDS, default="paper",
                        help="the World's reward: 'paper' (+5 a crash-free step) or 'progress' (chapter 07)")
    parser.add_argument("--iterations", type=int, default=100_000, help="car transitions (paper: 100,000)")
    parser.add_argument("--alpha", type=float, default=0.1, help="learning rate (paper, Algorithm 1: 0.1)")
    parser.add_argument("--gamma", type=float, default=0.9, help="discount factor")
    parser.add_argument("--n-cars", type=int, default=16, help="cars driven at once (a BatchWorld)")
    parser.add_argument("--test-steps", type=int, default=17_492, help="greedy steps on the test town")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="out/qtable")
    parser.add_argument("--fast", action="store_true", help="a tiny run for the test suite")
    args = parser.parse_args(argv)
    if args.fast:
        args.iterations, args.test_steps = 8_000, 500

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    world = BatchWorld(layout="train", sensors=args.sensors, n_cars=args.n_cars, seed=args.seed,
                       reward=args.reward)
    agent = QTable.for_world(world, bins=args.bins, alpha=args.alpha, gamma=args.gamma, seed=args.seed,
                             epsilon_decay_steps=min(20_000, args.iterations // 2))
    history = train(agent, world, args.iterations, seed=args.seed)
    report = evaluate(agent, World(layout="test", sensors=args.sensors, seed=args.seed + 1), steps=args.test_steps)

    agent.save(out / "qtable.npz")
    history.save(out / "history.npz")
    plot_td_error(history, out / "loss.png")
    visited = int(np.count_nonzero(agent.visits))
    print(f"trained {args.iterations:,} iterations: {visited:,} of {agent.n_states:,} states visited, "
          f"{history.crashes.sum():,} crashes while training")
    print(f"test town, {args.test_steps:,} greedy steps: TP {report.tp}  FP {report.fp}  FN {report.fn}  "
          f"{report.summary()}")
    print("most visited part of the policy (sensor bins, right to left, in metres):")
    print(agent.policy_text(top=8))
    print(f"wrote {out / 'qtable.npz'}, {out / 'history.npz'}, {out / 'loss.png'}")


if __name__ == "__main__":
    main()
