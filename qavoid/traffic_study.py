"""The traffic study: both agents in a town with 0 / 5 / 10 / 20 other cars, trained and compared.

``python -m qavoid reproduce --traffic-study`` (or :func:`traffic_study`) trains every run of
:class:`TrafficStudyConfig` with the grid's machinery (:func:`qavoid.reproduce.run_grid`:
worker processes, the ``runs/`` cache), evaluates each on the test layout with the same
traffic, and writes into its output directory:

========================  ===================================================================
``traffic_report.md``     the table: crashes per km (by kind), net forward km, reverse share
``traffic_crashes.png``   crashes per km against the number of other cars, one line per setting
``traffic_agent.gif``     the best agent in the densest traffic; ``traffic_frames/*.png``
``traffic_results.json``  every number of every run
========================  ===================================================================

A cell of the study is (agent, reward, obs_history, traffic); each has ``seeds`` runs. With
``pedestrians_per_car`` (default 1) a town with ``n`` other cars also has ``n`` pedestrians;
the 0-car cell is the static town. World options left at their defaults are not written into
a run's settings, so the static cells share the cache with ``reproduce``'s own grid.
"""
import dataclasses
import os
import time
from dataclasses import dataclass, field

import numpy as np

from qavoid.io import write_text
from qavoid.reproduce import RunSpec, write_json, output_lock, parse_world_options, run_finished

#: scores summarised per cell (keys of Report.to_dict)
STUDY_SCORES = ("crashes_per_km", "vehicle_crashes", "pedestrian_crashes", "crashes", "distance_km",
                "net_forward_km", "reverse_share")

#: the best agent "really drives": it reverses on at most this share of the steps
MAX_REVERSE_SHARE = 0.25


@dataclass(frozen=True)
class TrafficStudyConfig:
    """Settings of the traffic study (the CLI's ``reproduce --traffic-study`` reads these fields)."""

    iterations: int = field(default=100_000, metadata={"help": "training iterations per run (Table 1: 100,000)"})
    seeds: int = field(default=3, metadata={"help": "seeds per cell (0..seeds-1)"})
    sensors: int = field(default=7, metadata={"help": "sensors of every run"})
    traffic: tuple = field(default=(0, 5, 10, 20), metadata={"help": "numbers of other cars, one cell each"})
    pedestrians_per_car: int = field(default=1, metadata={"help": "pedestrians per other car"})
    obs_history: tuple = field(default=(1, 2), metadata={"help": "stacked readings k, one cell each"})
    rewards: tuple = field(default=("progress", "paper"), metadata={"help": "World reward options, one cell each"})
    agents: tuple = field(default=("qtable", "mlpq"), metadata={"help": "agents, one cell each"})
    hidden: tuple = field(default=(256,), metadata={"help": "MLP hidden widths"})
    batch_size: int = field(default=100, metadata={"help": "MLP minibatch size (Table 2's)"})
    buffer_size: int = field(default=50_000, metadata={"help": "MLP replay buffer size"})
    eval_steps: int = field(default=17_492, metadata={"help": "test steps per evaluation (Table 2: 17,492)"})
    eval_seed: int = field(default=1, metadata={"help": "seed of the test World"})
    train_layout: str = field(default="train", metadata={"help": "layout trained on"})
    test_layout: str = field(default="test", metadata={"help": "layout evaluated on"})
    gif_steps: int = field(default=300, metadata={"help": "steps of the best agent recorded in the GIF"})
    world_options: tuple = field(default=(), metadata={"help": "further World options for every run"})

    def __post_init__(self):
        for name in ("iterations", "seeds", "sensors", "batch_size", "buffer_size", "eval_steps", "gif_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        for name, least in (("traffic", 0), ("obs_history", 1), ("hidden", 1)):
            v = tuple(getattr(self, name))
            if not v or any(isinstance(x, bool) or not isinstance(x, (int, np.integer)) or x < least for x in v):
                raise ValueError(f"{name} must be a non-empty sequence of integers >= {least}, got {v!r}")
            object.__setattr__(self, name, tuple(int(x) for x in v))
        p = self.pedestrians_per_car
        if isinstance(p, bool) or not isinstance(p, (int, np.integer)) or p < 0:
            raise ValueError(f"pedestrians_per_car must be an integer >= 0, got {p!r}")
        for name, allowed in (("agents", ("qtable", "mlpq")), ("rewards", ("paper", "progress"))):
            v = tuple(getattr(self, name))
            if not v or any(x not in allowed for x in v):
                raise ValueError(f"{name} must be a non-empty sequence of {allowed}, got {v!r}")
            object.__setattr__(self, name, v)
        options = parse_world_options(self.world_options)
        taken = {"traffic", "pedestrians", "obs_history", "reward"} & {k for k, _ in options}
        if taken:
            raise ValueError(f"world_options must not set {sorted(taken)}: the study varies them")
        object.__setattr__(self, "world_options", options)

    @classmethod
    def quick(cls, **overrides):
        """A small study that runs in a few minutes on two cores (a smoke test, not results)."""
        settings = dict(iterations=3_000, seeds=1, eval_steps=1_000, gif_steps=60)
        settings.update(overrides)
        return cls(**settings)

    def cell_options(self, traffic, obs_history, reward):
        """The World options of one cell, as ``parse_world_options`` gives them (defaults left out)."""
        from qavoid.world import DEFAULT_OPTIONS

        chosen = {"traffic": traffic, "pedestrians": traffic * self.pedestrians_per_car,
                  "obs_history": obs_history, "reward": reward}
        chosen = {k: v for k, v in chosen.items() if v != DEFAULT_OPTIONS[k]}
        return parse_world_options(dict(self.world_options, **chosen))

    def runs(self):
        """Every :class:`qavoid.reproduce.RunSpec` of the study, cell by cell, seed by seed."""
        specs = []
        for agent in self.agents:
            for reward in self.rewards:
                for k in self.obs_history:
                    for traffic in self.traffic:
                        mlp = (dict(hidden=self.hidden, batch_size=self.batch_size, buffer_size=self.buffer_size)
                               if agent == "mlpq" else {})
                        for seed in range(self.seeds):
                            specs.append(RunSpec(
                                agent=agent, sensors=self.sensors, seed=seed, iterations=self.iterations,
                                train_layout=self.train_layout, test_layout=self.test_layout,
                                eval_steps=self.eval_steps, eval_seed=self.eval_seed,
                                world_options=self.cell_options(traffic, k, reward), **mlp))
        return specs

    def to_dict(self):
        """The fields as a JSON-able dict."""
        d = dataclasses.asdict(self)
        d["world_options"] = dict(self.world_options)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


def cell_of(result):
    """``(agent, reward, obs_history, traffic)`` of a run's result dict."""
    from qavoid.world import DEFAULT_OPTIONS

    options = dict(DEFAULT_OPTIONS, **result["spec"].get("world_options", {}))
    return result["spec"]["agent"], options["reward"], options["obs_history"], options["traffic"]


def summarise_study(results):
    """One row per cell: ``agent, reward, obs_history, traffic, n`` and ``<score>_mean`` /
    ``<score>_std`` (ddof=1; 0.0 for one seed) of every score in :data:`STUDY_SCORES`.

    A run that never moved and never crashed has 0 crashes per km; one that crashed without
    moving has ``None`` (inf) in its report and counts as inf here.
    """
    cells = {}
    for r in results:
        cells.setdefault(cell_of(r), []).append(r)
    rows = []
    for (agent, reward, k, traffic), rs in sorted(cells.items(), key=lambda kv: (kv[0][0] != "qtable",) + kv[0][1:]):
        row = {"agent": agent, "reward": reward, "obs_history": k, "traffic": traffic, "n": len(rs)}
        for name in STUDY_SCORES:
            values = np.array([np.inf if r["report"][name] is None else r["report"][name] for r in rs], dtype=float)
            row[f"{name}_mean"] = float(values.mean())
            with np.errstate(invalid="ignore"):    # inf - inf: the spread of inf is nan, said so
                row[f"{name}_std"] = float(values.std(ddof=1)) if len(values) > 1 else 0.0
        rows.append(row)
    return rows


def best_in_traffic(results):
    """The run with the fewest crashes per km in the densest traffic among those that really drive
    (reversing on at most :data:`MAX_REVERSE_SHARE` of the steps, net forward km > 0); if none
    drives, the one with the most net forward km. None without results."""
    if not results:
        return None
    densest = max(cell_of(r)[3] for r in results)
    pool = [r for r in results if cell_of(r)[3] == densest]
    driving = [r for r in pool if r["report"]["reverse_share"] <= MAX_REVERSE_SHARE
               and r["report"]["net_forward_km"] > 0]
    if driving:
        return min(driving, key=lambda r: (r["report"]["crashes_per_km"], -r["report"]["net_forward_km"]))
    return max(pool, key=lambda r: r["report"]["net_forward_km"])


def study_table(rows):
    """The study's Markdown table (one line per cell), mean ± standard deviation over seeds."""
    from qavoid.report import AGENT_NAMES
    from qavoid.report import plus_minus as pm    # "mean ± std", the mean alone for one seed

    lines = ["| agent | reward | obs_history | other cars | seeds | crashes / km | into cars | "
             "into pedestrians | net forward km | reversing |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {AGENT_NAMES[r['agent']]} | {r['reward']} | {r['obs_history']} | {r['traffic']} | "
                     f"{r['n']} | {pm(r, 'crashes_per_km', '.2f')} | {r['vehicle_crashes_mean']:.1f} | "
                     f"{r['pedestrian_crashes_mean']:.1f} | {pm(r, 'net_forward_km', '.2f')} | "
                     f"{100 * r['reverse_share_mean']:.0f}% |")
    return "\n".join(lines)


def plot_study(rows, path):
    """Crashes per km against the number of other cars, one line per (agent, obs_history), one
    panel per reward; error bars are the spread over seeds. Writes ``path`` (PNG)."""
    from qavoid.figures import pyplot
    from qavoid.report import AGENT_NAMES

    plt = pyplot()
    rewards = sorted({r["reward"] for r in rows})
    fig, axes = plt.subplots(1, len(rewards), figsize=(5.5 * len(rewards), 4), squeeze=False, sharey=True)
    for ax, reward in zip(axes[0], rewards):
        lines = sorted({(r["agent"], r["obs_history"]) for r in rows if r["reward"] == reward})
        for agent, k in lines:
            cell = sorted((r for r in rows if (r["reward"], r["agent"], r["obs_history"]) == (reward, agent, k)),
                          key=lambda r: r["traffic"])
            x = [r["traffic"] for r in cell]
            ax.errorbar(x, [r["crashes_per_km_mean"] for r in cell], yerr=[r["crashes_per_km_std"] for r in cell],
                        marker="o", capsize=3, linestyle="-" if k == 1 else "--",
                        label=f"{AGENT_NAMES[agent]}, obs_history {k}")
        ax.set_title(f"reward '{reward}'")
        ax.set_xlabel("other cars (and as many pedestrians)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel("test crashes per km")
    fig.tight_layout()
    from qavoid.figures import save_figure

    save_figure(fig, path)  # atomic
    plt.close(fig)
    return path


def write_study_report(path, config, rows, best, stats, frame_files):
    """``traffic_report.md``: the settings, the table, the plot, the best agent and the run times."""
    from qavoid.report import AGENT_NAMES

    lines = ["# Traffic study", "",
             f"{len(config.agents)} agents x rewards {', '.join(config.rewards)} x obs_history "
             f"{', '.join(map(str, config.obs_history))} x other cars {', '.join(map(str, config.traffic))} "
             f"(and {config.pedestrians_per_car} pedestrian(s) per car) x {config.seeds} seed(s); "
             f"{config.sensors} sensors, {config.iterations:,} training iterations on '{config.train_layout}', "
             f"{config.eval_steps:,} test steps on '{config.test_layout}' with the same traffic"
             + (f"; World options {dict(config.world_options)}" if config.world_options else "") + ".",
             "", study_table(rows), "", "![crashes per km against traffic](traffic_crashes.png)", ""]
    if best is not None:
        agent, reward, k, traffic = cell_of(best)
        r = best["report"]
        per_km = float("inf") if r["crashes_per_km"] is None else r["crashes_per_km"]
        lines += [f"Best agent in the densest traffic ({traffic} cars): {AGENT_NAMES[agent]}, reward '{reward}', "
                  f"obs_history {k}, seed {best['spec']['seed']}: {per_km:.2f} "
                  f"crashes per km ({r['vehicle_crashes']} into cars, {r['pedestrian_crashes']} into pedestrians), "
                  f"net forward {r['net_forward_km']:.2f} km, reversing {100 * r['reverse_share']:.0f}% "
                  f"(`traffic_agent.gif`, {len(frame_files)} PNG frames in `traffic_frames/`).", ""]
    lines += [f"{stats['total']} runs: {stats['cached']} cached, {stats['trained']} trained, "
              f"{len(stats['failed'])} failed, {stats['wall_s']:.0f} s on {stats['jobs']} worker(s)."]
    lines += [f"- FAILED {f}" for f in stats["failed"]]
    write_text(path, "\n".join(lines) + "\n")  # atomic: the old report or the whole new one
    return path


def traffic_study(config=None, out_dir="qavoid-results", jobs=None, log=print, scheduler=None):
    """Run the study (cached in ``out_dir/runs``), then write its report, plot, GIF and results.

    ``jobs`` and ``scheduler`` choose where the runs train, as in :func:`qavoid.reproduce.run_grid`.

    Returns a dict with ``paths``, ``stats`` (from :func:`qavoid.reproduce.run_grid`), ``rows``
    (:func:`summarise_study`) and ``best`` (:func:`best_in_traffic`).
    """
    from qavoid import figures

    config = TrafficStudyConfig() if config is None else config
    t0 = time.perf_counter()
    results, stats = run_finished(config, out_dir, jobs=jobs, log=log, scheduler=scheduler)
    rows = summarise_study(results)
    best = best_in_traffic(results)
    paths = {name: os.path.join(out_dir, f) for name, f in (
        ("report", "traffic_report.md"), ("plot", "traffic_crashes.png"), ("gif", "traffic_agent.gif"),
        ("frames", "traffic_frames"), ("results", "traffic_results.json"))}
    with output_lock(out_dir):  # several studies into one folder write their sets one after another
        plot_study(rows, paths["plot"])
        frame_files = figures.best_agent_animation(best, config, out_dir, paths["gif"], paths["frames"])
        stats["total_s"] = time.perf_counter() - t0
        write_study_report(paths["report"], config, rows, best, stats, frame_files)
        write_json(paths["results"], {"config": config.to_dict(), "summary": rows, "best": best["key"],
                                       "stats": stats, "runs": results})
    log(f"[traffic] wrote {out_dir}: traffic_report.md, traffic_crashes.png, traffic_agent.gif, "
        f"{len(frame_files)} PNG frames, traffic_results.json ({stats['cached']} of {stats['total']} runs "
        f"cached, {stats['total_s']:.1f} s)")
    return {"paths": paths, "stats": stats, "rows": rows, "best": best}
