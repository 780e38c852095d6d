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


def pyplot():
    try:
        import matplotlib
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("plotting needs matplotlib: pip install matplotlib") from exc
    matplotlib.use("Agg")  # files only, never a window
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path, dpi=100):
    """``fig.savefig`` into ``path`` atomically: a killed run leaves the old picture or the new one, whole."""
    from qavoid.io import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi)
    return path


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
    plt = pyplot()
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
    save_figure(fig, path)
    plt.close(fig)
    return path


def zoom_iterations(iterations):
    """The span of Fig. 4's panel (b): the paper's first 20,000 iterations of its 100,000; a run of
    20,000 or fewer (``--quick``) shows its first fifth, as the paper's panel does, so that the two
    panels never draw the same plot."""
    return ZOOM_ITERATIONS if iterations > ZOOM_ITERATIONS else max(iterations // 5, 1)


def fig4(results, config, path, window_bins=20):
    """Write the paper's Fig. 4 to ``path`` (PNG): moving-average loss, full run and 20,000-iteration zoom.

    ``window_bins``: moving-average window in cached loss bins (a bin is iterations/1000,
    so the default 20 averages over 2% of the run: 2,000 iterations of a 100,000 run).
    """
    plt = pyplot()
    curves, agent = loss_curves(results, config)
    zoom = zoom_iterations(config.iterations)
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
    save_figure(fig, path)
    plt.close(fig)
    return path


def drive_with_hud(agent, world, steps, hud=None, seed=None):
    """Reset ``world`` (with ``seed``) and drive ``agent`` greedily for ``steps`` steps, keeping ``hud`` up to date.

    A generator of the moments to draw a frame: it yields once before the first step and once
    after each step (``steps + 1`` times), when ``hud`` (a :class:`qavoid.render.Hud`, or None)
    holds that step's action, reward and counts and the World still shows the step, also the
    one that ended an episode. The loop is :func:`qavoid.evaluation.drive`'s: the car restarts
    after a crash or truncation, as in evaluation.
    """
    from qavoid.evaluation import drive

    obs, _ = world.reset(seed=seed)
    yield
    for action, reward, terminated, truncated, _ in drive(agent, world, obs, steps):
        if hud is not None:
            hud.record(action, reward, terminated)
        yield
        if hud is not None and (terminated or truncated):
            hud.new_episode()


def drive_frames(agent, world, steps, seed=None, hud=False):
    """Frames of ``agent``'s greedy policy driving ``world`` (render_mode "rgb_array") for ``steps`` steps.

    The car restarts after a crash or truncation, as in evaluation (:func:`drive_with_hud`).
    Returns a list of ``steps + 1`` (H, W, 3) uint8 frames (the start, then one per step).
    ``hud=True`` writes a :class:`qavoid.render.Hud` (step, action, reward, return, crashes,
    readings) on each frame; a :class:`~qavoid.render.Hud` instance is used as given (its
    ``title`` is the first line).
    """
    from qavoid.render import Hud

    board = hud if isinstance(hud, Hud) else (Hud() if hud else None)
    return [world.render(hud=board) for _ in drive_with_hud(agent, world, steps, board, seed)]


# The GIF's camera: a 60 m square around the car at 6 px/m (360 x 360 px), where the 4.5 m car
# is 27 px long and one step (1 m) moves it 6 px; the whole test town at that scale would be
# 1,120 px wide.
GIF_VIEW_M, GIF_PX_PER_M = 60.0, 6.0
GIF_FPS = 10  # every step's frame at the World's 10 steps/s: real time


def agent_frames(agent, layout="test", sensors=None, seed=1, steps=300, title="", hud=True, follow=True,
                 **world_options):
    """Frames of ``agent`` driving greedily a fresh World: what a GIF of an agent shows.

    The World is ``World(layout, sensors, seed, render_mode="rgb_array", **world_options)``
    (``sensors`` None: the agent's own; ``reward="progress"`` and other World options pass
    through), closed afterwards. ``follow``: the GIF camera (:data:`GIF_VIEW_M` m at
    :data:`GIF_PX_PER_M` px/m) instead of the whole town at the World's scale; ``hud``: the
    heads-up display on every frame, ``title`` its first line (a caption such as "paper
    reward: it rocks"). Returns ``steps + 1`` (H, W, 3) uint8 frames, one per step: keep them
    all (:func:`write_gif` does), since a car rocking FORWARD-REVERSE repeats every 2 steps
    and a GIF of every other step shows it parked.
    """
    from qavoid.models import check_fits, model_sensors
    from qavoid.render import Hud
    from qavoid.world import World

    if title and not hud:
        raise ValueError(f"title {title!r} is written on the HUD: it needs hud=True")
    if follow:
        world_options = dict(world_options, view_m=GIF_VIEW_M, px_per_m=GIF_PX_PER_M)
    sensors = model_sensors(agent, world_options.get("obs_history", 1)) if sensors is None else sensors
    world = World(layout=layout, sensors=sensors, seed=seed, render_mode="rgb_array", **world_options)
    try:
        check_fits(agent, world)
        return drive_frames(agent, world, steps, hud=Hud(title=str(title)) if hud else False)
    finally:
        world.close()


def write_gif(model, path, steps=300, title="", fps=GIF_FPS, layout="test", seed=1, reward="paper",
              hud=True, follow=True, **world_options):
    """Write a GIF of the saved model ``model`` (a file path, or an agent) driving; returns its frames.

    The one way to picture an agent: ``qavoid render MODEL --gif PATH [--title TEXT]`` and the
    reproduction's ``best_agent.gif`` go through here. ``title`` is a caption on the first HUD
    line; ``reward`` ("paper" or "progress") is the World's, so the HUD's rewards and return are
    the ones the agent was trained for; the rest as :func:`agent_frames`. Every step is one frame
    shown for ``1 / fps`` s (10: real time).
    """
    from qavoid.io import atomic_path
    from qavoid.models import load_agent
    from qavoid.render import save_gif

    agent = load_agent(model) if isinstance(model, (str, os.PathLike)) else model
    frames = agent_frames(agent, layout=layout, seed=seed, steps=steps, title=title, hud=hud, follow=follow,
                          reward=reward, **world_options)
    with atomic_path(path) as tmp:  # a killed run leaves the old GIF or the new one, never half of one
        save_gif(frames, tmp, fps=fps)
    return frames


def best_agent_animation(best, config, out_dir, gif_path, frames_dir, n_png=10):
    """GIF and ``n_png`` PNG frames of the run ``best`` (a cached result) driving the test layout.

    Returns the list of PNG paths written. The frames follow the car (``GIF_VIEW_M``) and carry
    the HUD. The GIF keeps every step's frame at 10 frames/s, the World's real time: a GIF of
    every k-th step would hide any motion that repeats every k steps (a car rocking
    FORWARD-REVERSE repeats every 2, and looked parked in a GIF of every other step).

    Both are written whole: the GIF atomically, the PNGs into a private folder that then takes
    ``frames_dir``'s place (:func:`qavoid.io.atomic_directory`), so a killed run or several runs
    into one folder leave the frames of one run, all of them.
    """
    from qavoid.io import atomic_directory

    spec = best["spec"]
    options = dict(spec.get("world_options", {}))
    title = f"{spec['agent']}, {spec['sensors']} sensors, seed {spec['seed']}, reward {options.get('reward', 'paper')}"
    frames = write_gif(os.path.join(out_dir, "runs", best["model"]), gif_path, steps=config.gif_steps,
                       title=title, layout=spec["test_layout"], seed=spec["eval_seed"], **options)
    picks = np.unique(np.linspace(0, len(frames) - 1, n_png).round().astype(int))
    return write_frames([frames[i] for i in picks], frames_dir, [f"frame_{i:04d}.png" for i in picks])


def write_frames(frames, frames_dir, names=None):
    """Write (H, W, 3) uint8 ``frames`` as PNGs into ``frames_dir``, replacing the folder whole.

    ``names``: the file names (default ``frame_0000.png``, ...). The PNGs go into a private
    folder beside ``frames_dir`` that then takes its place (:func:`qavoid.io.atomic_directory`):
    readers see the old frames or all the new ones, and concurrent writers never mix theirs.
    Returns the paths of the frames in ``frames_dir``.
    """
    from qavoid.io import atomic_directory
    from qavoid.render import save_png

    names = [f"frame_{i:04d}.png" for i in range(len(frames))] if names is None else list(names)
    with atomic_directory(frames_dir) as tmp:
        for frame, name in zip(frames, names):
            save_png(frame, os.path.join(tmp, name))
    return [os.path.join(frames_dir, name) for name in names]
