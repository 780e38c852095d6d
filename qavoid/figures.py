"""The reproduction's pictures: the paper's Fig. 4 (training loss) and the best agent driving.

:func:`fig4` draws, from the cached results of :mod:`qavoid.reproduce`, the moving-average
training loss of the MLP agent for 3, 5 and 7 sensors over all iterations (panel a) and
over the first 20,000 (panel b), in the paper's colours (blue 3, green 5, red 7).
:func:`drive_frames` records a policy driving a World; :func:`best_agent_animation` turns
the best run into a GIF and a few PNG frames. matplotlib and pygame are imported lazily.
"""
import os

import numpy as np

SENSOR_COLOURS = {3: "tab:blue", 5: "tab:green", 7: "tab:red"}  # as in the paper's Fig. 4
ZOOM_ITERATIONS = 20_000  # panel (b) of Fig. 4


def moving_average(values, window):
    """Trailing moving average that skips NaN: ``(n,)`` -> ``(n,)`` float64 (NaN until a value is seen).

    Entry i is the mean of the finite values among ``values[max(0, i - window + 1) : i + 1]``.
    """
    v = np.asarray(values, dtype=np.float64)
    finite = np.isfinite(v)
    sums = np.concatenate([[0.0], np.cumsum(np.where(finite, v, 0.0))])
    counts = np.concatenate([[0], np.cumsum(finite)])
    idx = np.arange(1, len(v) + 1)
    lo = np.maximum(idx - window, 0)
    n = counts[idx] - counts[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, (sums[idx] - sums[lo]) / np.maximum(n, 1), np.nan)


def _pyplot():
    try:
        import matplotlib
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("plotting needs matplotlib: pip install matplotlib") from exc
    matplotlib.use("Agg")  # files only, never a window
    import matplotlib.pyplot as plt

    return plt


def loss_curves(results, config):
    """Mean over seeds of each sensor count's binned loss curve, for Fig. 4.

    Uses the MLP runs at the Table 2 settings (``config.table2_batch_size`` and
    ``table2_buffer_size``); falls back to every run of an agent kind present if there are
    none. Returns ``{sensors: (iterations_axis (n,), mean_loss (n,))}`` and the agent kind.
    """
    def pick(agent, table2_only):
        chosen = {}
        for r in results:
            s = r["spec"]
            if s["agent"] != agent or run_reward(r) != config.reward:
                continue
            if table2_only and (s["batch_size"] != config.table2_batch_size
                                or s["buffer_size"] != config.table2_buffer_size):
                continue
            chosen.setdefault(s["sensors"], []).append(r)
        return chosen

    agent = "mlpq"
    groups = pick("mlpq", True) or pick("mlpq", False)
    if not groups:
        agent, groups = "qtable", pick("qtable", False)
    curves = {}
    for sensors, rs in sorted(groups.items()):
        length = min(len(r["loss_curve"]) for r in rs)
        stack = np.array([[np.nan if v is None else v for v in r["loss_curve"][:length]] for r in rs])
        with np.errstate(invalid="ignore"):
            finite = np.isfinite(stack)
            mean = np.where(finite.any(axis=0), np.nansum(stack, axis=0) / np.maximum(finite.sum(axis=0), 1), np.nan)
        bin_size = rs[0]["loss_bin"]
        curves[sensors] = ((np.arange(length) + 1) * bin_size, mean)
    return curves, agent


def run_reward(result):
    """The reward (``"paper"`` or ``"progress"``) a cached run was trained with."""
    return dict(result["spec"].get("world_options", {})).get("reward", "paper")


def drive_curves(results, config, path, sensors=7):
    """Write the driving learning curves to ``path`` (PNG): greedy checks during training.

    Three panels against training iterations: crashes per km, net forward km per 1,000 steps
    and the reverse share of the greedy policy, mean over seeds, for Table 2's cells
    (QTable; MLPQ at the Table 2 batch and buffer) with ``sensors`` sensors under each reward.
    Runs without a ``drive_curve`` are left out; returns the path, or None if none had one.
    """
    groups = {}
    for r in results:
        s, curve = r["spec"], r.get("drive_curve") or {}
        if s["sensors"] != sensors or not curve.get("iteration") or s["agent"] not in ("qtable", "mlpq"):
            continue
        if s["agent"] == "mlpq" and (s["batch_size"] != config.table2_batch_size
                                     or s["buffer_size"] != config.table2_buffer_size):
            continue
        groups.setdefault((s["agent"], run_reward(r)), []).append(curve)
    if not groups:
        return None
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    panels = (("crashes_per_km", "crashes per km"), ("net_km_per_1000", "net forward km per 1,000 steps"),
              ("reverse_share", "reverse share"))
    for (agent, reward), curves in sorted(groups.items()):
        n = min(len(c["iteration"]) for c in curves)
        x = np.array(curves[0]["iteration"][:n])
        style = dict(color="tab:blue" if agent == "mlpq" else "tab:orange",
                     ls="-" if reward == "progress" else "--", lw=1.5,
                     label=f"{'MLPQ' if agent == 'mlpq' else 'Q-table'}, {reward} reward")
        for ax, (name, _) in zip(axes, panels):
            y = np.mean([np.asarray(c[name][:n], dtype=float) for c in curves], axis=0)
            ax.plot(x, y, **style)
    for ax, (_, title) in zip(axes, panels):
        ax.set_xlabel("training iteration")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[1].axhline(1.0, color="grey", lw=0.8, ls=":")
    axes[2].axhline(0.5, color="grey", lw=0.8, ls=":")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"Does it drive? Greedy checks during training, {sensors} sensors, mean over seeds "
                 "(1.0 km per 1,000 steps = always forward; reverse share 0.5 = rocking)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def fig4(results, config, path, window_bins=20):
    """Write the paper's Fig. 4 to ``path`` (PNG): moving-average loss, full run and 20,000-iteration zoom.

    ``window_bins``: moving-average window in cached loss bins (a bin is iterations/1000,
    so the default 20 averages over 2% of the run: 2,000 iterations of a 100,000 run).
    """
    plt = _pyplot()
    curves, agent = loss_curves(results, config)
    zoom = min(ZOOM_ITERATIONS, config.iterations)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for sensors, (x, y) in curves.items():
        smooth = moving_average(y, window_bins)
        for ax in axes:
            ax.plot(x, smooth, color=SENSOR_COLOURS.get(sensors, None), label=f"{sensors} sensors", lw=1.2)
    kind = "MLP (Huber TD loss)" if agent == "mlpq" else "Q-table (|TD error|)"
    axes[0].set_title(f"(a) {kind}, {config.iterations:,} iterations")
    axes[1].set_title(f"(b) first {zoom:,} iterations")
    axes[0].set_xlim(0, config.iterations)
    axes[1].set_xlim(0, zoom)
    for ax in axes:
        ax.set_xlabel("iteration")
        ax.set_ylabel("moving-average training loss")
        ax.grid(alpha=0.3)
        ax.legend()
    if agent == "mlpq":
        fig.suptitle(f"Fig. 4 reproduced: hidden {list(config.hidden)}, batch {config.table2_batch_size}, "
                     f"buffer {config.table2_buffer_size:,}, mean over seeds")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def drive_frames(agent, world, steps, seed=None):
    """Frames of ``agent``'s greedy policy driving ``world`` (render_mode "rgb_array") for ``steps`` steps.

    The car restarts after a crash or truncation, as in evaluation (the same drive loop,
    :func:`qavoid.evaluation.drive`). Returns a list of ``steps + 1`` (H, W, 3) uint8 frames
    (the start, then one per step).
    """
    from qavoid.evaluation import drive

    obs, _ = world.reset(seed=seed)
    frames = [world.render()]
    for _ in drive(agent, world, obs, steps):
        frames.append(world.render())
    return frames


def best_agent_animation(best, config, out_dir, gif_path, frames_dir, n_png=10):
    """GIF and ``n_png`` PNG frames of the run ``best`` (a cached result) driving the test layout.

    Returns the list of PNG paths written. The GIF holds every other step at half size to
    stay small; the PNGs are full size.
    """
    from qavoid.models import load_agent
    from qavoid.render import save_gif, save_png
    from qavoid.world import World

    agent = load_agent(os.path.join(out_dir, "runs", best["model"]))
    spec = best["spec"]
    world = World(layout=spec["test_layout"], sensors=spec["sensors"], seed=spec["eval_seed"],
                  render_mode="rgb_array", **spec.get("world_options", {}))
    try:
        frames = drive_frames(agent, world, config.gif_steps)
    finally:
        world.close()
    save_gif([f[::2, ::2] for f in frames[::2]], gif_path, fps=5)
    os.makedirs(frames_dir, exist_ok=True)
    for old in os.listdir(frames_dir):
        if old.startswith("frame_") and old.endswith(".png"):
            os.remove(os.path.join(frames_dir, old))
    picks = np.unique(np.linspace(0, len(frames) - 1, n_png).round().astype(int))
    written = []
    for i in picks:
        p = os.path.join(frames_dir, f"frame_{i:04d}.png")
        save_png(frames[i], p)
        written.append(p)
    return written
