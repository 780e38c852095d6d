"""Train the paper's Q-learning MLP (Algorithm 2) on the train town, test it, save it and its loss curve.

    python -m qavoid.examples.train_mlpq                      # 7 sensors, 100,000 iterations (~30 s)
    python -m qavoid.examples.train_mlpq --sensors 3 --batch-size 40
    python -m qavoid.examples.train_mlpq --fast               # a few seconds (used by the test suite)

Writes to --out: mlpq.npz (the model; MLPQ.load reads it), history.npz (qavoid.training.History)
and loss.png (moving average of the training loss, as the paper's Figure 4).
"""
import argparse
import pathlib

import numpy as np

from qavoid import MLPQ, BatchWorld, World, evaluate
from qavoid import train
from qavoid.world import REWARDS


def plot_loss(history, path, window=1000):
    """Save the moving average of the per-step loss (NaN steps, without learning, skipped)."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise SystemExit("the loss plot needs matplotlib: pip install matplotlib") from exc
    steps = np.flatnonzero(np.isfinite(history.loss))
    losses = history.loss[steps]
    window = max(1, min(window, len(losses) // 5))
    smooth = np.convolve(losses, np.ones(window) / window, mode="valid")
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    ax.plot(steps[window - 1:], smooth, color="tab:red")
    ax.set(xlabel="iteration", ylabel=f"loss (moving average of {window})", yscale="log",
           title="MLPQ training loss")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sensors", type=int, default=7, choices=[3, 5, 7])
    parser.add_argument("--reward", choices=REWARDS, default="paper",
                        help="the World's reward: 'paper' (+5 a crash-free step) or 'progress' (chapter 07)")
    parser.add_argument("--iterations", type=int, default=100_000, help="car transitions (paper: 100,000)")
    parser.add_argument("--batch-size", type=int, default=100, help="minibatch (paper, Table 1: 40, 100, 400)")
    parser.add_argument("--buffer-size", type=int, default=50_000, help="replay capacity (10,000 or 50,000)")
    parser.add_argument("--n-cars", type=int, default=16, help="cars driven at once (a BatchWorld)")
    parser.add_argument("--test-steps", type=int, default=17_492, help="greedy steps on the test town")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="out/mlpq")
    parser.add_argument("--fast", action="store_true", help="a tiny run for the test suite")
    args = parser.parse_args(argv)
    if args.fast:
        args.iterations, args.test_steps, args.n_cars = 3_200, 500, 16

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    world = BatchWorld(layout="train", sensors=args.sensors, n_cars=args.n_cars, seed=args.seed,
                       reward=args.reward)
    agent = MLPQ.for_world(world, batch_size=args.batch_size, buffer_size=args.buffer_size, seed=args.seed,
                           **({"learning_starts": 500, "epsilon_decay_steps": 2_000} if args.fast else {}))
    history = train(agent, world, args.iterations, seed=args.seed)
    report = evaluate(agent, World(layout="test", sensors=args.sensors, seed=args.seed + 1), steps=args.test_steps)

    agent.save(out / "mlpq.npz")
    history.save(out / "history.npz")
    plot_loss(history, out / "loss.png")
    print(f"trained {args.iterations:,} iterations: {history.crashes.sum():,} crashes while training")
    print(f"test town, {args.test_steps:,} greedy steps: TP {report.tp}  FP {report.fp}  FN {report.fn}  "
          f"{report.summary()}")
    print(f"wrote {out / 'mlpq.npz'}, {out / 'history.npz'}, {out / 'loss.png'}")


if __name__ == "__main__":
    main()
