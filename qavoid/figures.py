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
            if s["agent"] != agent:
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


def drive_frames(agent, world, steps, seed=None, hud=False):
    """Frames of ``agent``'s greedy policy driving ``world`` (render_mode "rgb_array") for ``steps`` steps.

    The car restarts after a crash or truncation, as in evaluation. Returns a list of
    ``steps + 1`` (H, W, 3) uint8 frames (the start, then one per step). ``hud=True`` writes a
    :class:`qavoid.render.Hud` (step, action, reward, return, crashes, readings) on each frame.
    """
    from qavoid.render import Hud

    board = Hud() if hud else None
    obs, _ = world.reset(seed=seed)
    frames = [world.render(hud=board)]
    for _ in range(steps):
        action = agent.act(obs, explore=False)
        obs, reward, terminated, truncated, _ = world.step(action)
        if board is not None:
            board.record(action, reward, terminated)
        frames.append(world.render(hud=board))
        if terminated or truncated:
            obs, _ = world.reset()
            if board is not None:
                board.new_episode()
    return frames


def load_agent(path):
    """Load a QTable or MLPQ model file, whichever kind it holds (``ValueError``/``OSError`` if bad)."""
    from qavoid.io import KIND_KEY
    from qavoid.mlpq import MLPQ
    from qavoid.qtable import QTable

    kinds = {"qtable": QTable, "mlpq": MLPQ}
    kind = None
    try:
        with np.load(os.fspath(path), allow_pickle=False) as npz:
            kind = str(npz[KIND_KEY][()])
    except Exception:  # not readable: QTable.load below raises the precise, named error
        kind = None
    if kind is not None and kind not in kinds:
        raise ValueError(f"model file {os.fspath(path)!r} holds a {kind!r}; qavoid reads 'qtable' and 'mlpq' models")
    return kinds.get(kind, QTable).load(path)


def model_sensors(agent):
    """Number of sensors an agent was trained with (its observation size)."""
    discretiser = getattr(agent, "discretiser", None)
    if discretiser is not None:
        return discretiser.n_sensors
    return int(agent.obs_dim)


# The GIF's camera: a 60 m square around the car at 6 px/m (360 x 360 px), where the 4.5 m car
# is 27 px long; the whole test town at that scale would be 1,120 px wide.
GIF_VIEW_M, GIF_PX_PER_M = 60.0, 6.0


def best_agent_animation(best, config, out_dir, gif_path, frames_dir, n_png=10):
    """GIF and ``n_png`` PNG frames of the run ``best`` (a cached result) driving the test layout.

    Returns the list of PNG paths written. The frames follow the car (``GIF_VIEW_M``) and carry
    the HUD. The GIF keeps every step's frame at 10 frames/s, the World's real time: a GIF of
    every k-th step would hide any motion that repeats every k steps (a car rocking
    FORWARD-REVERSE repeats every 2, and looked parked in a GIF of every other step).
    """
    from qavoid.render import save_gif, save_png
    from qavoid.world import World

    agent = load_agent(os.path.join(out_dir, "runs", best["model"]))
    spec = best["spec"]
    options = dict(dict(spec.get("world_options", {})), view_m=GIF_VIEW_M, px_per_m=GIF_PX_PER_M)
    world = World(layout=spec["test_layout"], sensors=spec["sensors"], seed=spec["eval_seed"],
                  render_mode="rgb_array", **options)
    try:
        frames = drive_frames(agent, world, config.gif_steps, hud=True)
    finally:
        world.close()
    save_gif(frames, gif_path, fps=10)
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
