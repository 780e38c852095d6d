"""The generalization study's report: the table, the recipe's seeds, the plot and the JSON.

What :func:`qavoid.generalization.generalization_study` writes from its runs' results.
"""
import dataclasses
import json
import os

import numpy as np

from qavoid.generalization import RECIPE_TARGETS, TRAIN_SAMPLE


def summarise(results, config):
    """One row per (agent, towns) cell of the study (the recipe's extra seeds left out): means
    and standard deviations over seeds of crashes per km and median net km, training vs held-out."""
    rows = []
    for agent, sensors in config.agents:
        for towns in config.towns:
            cell = [r for r in results if r["run"]["agent"] == agent and r["run"]["towns"] == towns
                    and r["run"]["seed"] < config.seeds]
            if not cell:
                continue
            row = {"agent": agent, "sensors": sensors, "towns": towns, "n": len(cell)}
            for part in ("training", "heldout"):
                for score in ("crashes_per_km", "median_net_km", "median_crashes", "worst_crashes"):
                    v = np.array([r[part][score] for r in cell], dtype=float)
                    row[f"{part}_{score}_mean"] = float(v.mean())
                    row[f"{part}_{score}_std"] = float(v.std(ddof=1)) if len(v) > 1 else 0.0
            rows.append(row)
    return rows


def recipe_rows(results, config):
    """The recipe's seeds (MLPQ, 7 sensors, 16 towns): per seed, the test town's numbers and the
    held-out suite's median and worst town, and whether each target is met."""
    rows = []
    for r in sorted((r for r in results if r["run"]["agent"] == "mlpq" and r["run"]["towns"] == 16
                     and r["run"]["sensors"] == 7), key=lambda r: r["run"]["seed"]):
        h = r["heldout"]
        test = h["towns"][0]
        row = {"seed": r["run"]["seed"], "test_crashes": test["crashes"],
               "test_net_km": test["net_forward_km"], "test_reverse_share": test["reverse_share"],
               "median_crashes": h["median_crashes"], "median_net_km": h["median_net_km"],
               "worst_crashes": h["worst_crashes"], "crashes_per_km": h["crashes_per_km"],
               "train_cpu_s": r["train_cpu_s"]}
        row["met"] = {k: (row[k] >= v if k.endswith("net_km") else row[k] <= v) for k, v in RECIPE_TARGETS.items()}
        rows.append(row)
    return rows


def _pm(mean, std, digits):
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def write_report(results, stats, config, out_dir):
    """Write the report, the recipe's page, the plot and the JSON of every number; returns the paths."""
    from qavoid.io import atomic_write

    rows = summarise(results, config)
    lines = ["# The generalization study", "",
             f"Each agent trained for {config.iterations:,} iterations on a pool of random towns (layout "
             f"seeds 0 to towns - 1), progress reward, {config.seeds} seeds a cell; scored "
             f"{config.eval_steps:,} greedy steps a town on its training towns (at most {TRAIN_SAMPLE}, "
             "evenly spaced) and on the held-out suite (the test town and layout seeds 1000-1019). "
             "Mean ± standard deviation over seeds.", "",
             "| agent | towns | training crashes/km | held-out crashes/km | training net km (median town) "
             "| held-out net km (median town) | held-out worst town, crashes |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for row in rows:
        lines.append(
            f"| {row['agent']}-{row['sensors']} | {row['towns']} | "
            f"{_pm(row['training_crashes_per_km_mean'], row['training_crashes_per_km_std'], 3)} | "
            f"{_pm(row['heldout_crashes_per_km_mean'], row['heldout_crashes_per_km_std'], 3)} | "
            f"{_pm(row['training_median_net_km_mean'], row['training_median_net_km_std'], 2)} | "
            f"{_pm(row['heldout_median_net_km_mean'], row['heldout_median_net_km_std'], 2)} | "
            f"{_pm(row['heldout_worst_crashes_mean'], row['heldout_worst_crashes_std'], 1)} |")
    lines += ["", "The hand-written policies of `qavoid.policies` (7 sensors) on the held-out suite, scored the same way:",
              "", "| policy | held-out crashes/km | held-out net km (median town) | held-out median crashes "
              "| held-out worst town, crashes |", "|---|---:|---:|---:|---:|"]
    for name, b in stats.get("baselines", {}).items():
        lines.append(f"| {name} | {b['crashes_per_km']:.3f} | {b['median_net_km']:.2f} | {b['median_crashes']:g} "
                     f"| {b['worst_crashes']} |")
    cpu = sum(r["train_cpu_s"] + r["eval_cpu_s"] for r in results)
    lines += ["", f"{len(results)} runs, {cpu:,.0f} CPU s in all (training and scoring; "
                  f"`generalization_results.json` holds every number)."]
    paths = {"report": os.path.join(out_dir, "generalization_report.md"),
             "recipe": os.path.join(out_dir, "recipe_report.md"),
             "json": os.path.join(out_dir, "generalization_results.json"),
             "plot": os.path.join(out_dir, "generalization.png")}
    text = "\n".join(lines) + "\n"
    atomic_write(paths["report"], lambda f: f.write(text.encode()))
    recipe = recipe_rows(results, config)
    lines = ["# The recipe, seed by seed", "",
             "`World(layout=\"random\", towns=16, sensors=7, seed=s, reward=\"progress\")`, "
             "`MLPQ.for_world(world, seed=s)`, `train(agent, world, iterations=100_000)`; scored "
             f"{config.eval_steps:,} greedy steps a town. Targets: test town at most "
             f"{RECIPE_TARGETS['test_crashes']} crashes, at least {RECIPE_TARGETS['test_net_km']:g} km net, "
             f"at most {100 * RECIPE_TARGETS['test_reverse_share']:.0f}% reversing; held-out suite median town "
             f"at most {RECIPE_TARGETS['median_crashes']} crashes and at least {RECIPE_TARGETS['median_net_km']:g} "
             f"km net, worst town at most {RECIPE_TARGETS['worst_crashes']} crashes.", "",
             "| seed | test crashes | test net km | test reversing | held-out median crashes "
             "| held-out median net km | held-out worst crashes | held-out crashes/km | targets met |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for row in recipe:
        met = sum(row["met"].values())
        lines.append(f"| {row['seed']} | {row['test_crashes']} | {row['test_net_km']:.2f} | "
                     f"{100 * row['test_reverse_share']:.1f}% | {row['median_crashes']:g} | "
                     f"{row['median_net_km']:.2f} | {row['worst_crashes']} | {row['crashes_per_km']:.3f} | "
                     f"{met}/{len(row['met'])}" + ("" if met == len(row["met"]) else
                                                   " (missed: " + ", ".join(k for k, v in row["met"].items() if not v) + ")")
                     + " |")
    for name, b in stats.get("baselines", {}).items():
        test = b["towns"][0]
        lines.append(f"| {name} (hand-written) | {test['crashes']} | {test['net_forward_km']:.2f} | "
                     f"{100 * test['reverse_share']:.1f}% | {b['median_crashes']:g} | {b['median_net_km']:.2f} | "
                     f"{b['worst_crashes']} | {b['crashes_per_km']:.3f} | |")
    text = "\n".join(lines) + "\n"
    atomic_write(paths["recipe"], lambda f: f.write(text.encode()))
    data = json.dumps({"config": dataclasses.asdict(config), "summary": rows, "recipe": recipe,
                       "baselines": stats.get("baselines", {}), "runs": results}, indent=1, sort_keys=True, default=str)
    atomic_write(paths["json"], lambda f: f.write(data.encode()))
    plot(rows, paths["plot"])
    return paths


def headline_table(results, baselines):
    """The README's short table: the recipe's seeds and the hand-written policies on the held-out
    suite (Markdown lines)."""
    lines = ["| policy | test town: crashes, net km | held-out median town: crashes, net km | held-out worst town: crashes |",
             "|---|---|---|---:|"]
    config_rows = [r for r in results if r["run"]["agent"] == "mlpq" and r["run"]["towns"] == 16]
    for r in sorted(config_rows, key=lambda r: r["run"]["seed"]):
        h = r["heldout"]
        t = h["towns"][0]
        lines.append(f"| recipe, seed {r['run']['seed']} | {t['crashes']}, {t['net_forward_km']:.2f} | "
                     f"{h['median_crashes']:g}, {h['median_net_km']:.2f} | {h['worst_crashes']} |")
    for name, b in baselines.items():
        t = b["towns"][0]
        lines.append(f"| {name} (hand-written) | {t['crashes']}, {t['net_forward_km']:.2f} | "
                     f"{b['median_crashes']:g}, {b['median_net_km']:.2f} | {b['worst_crashes']} |")
    return lines


def rewrite_from_json(json_path, out_dir):
    """Write the reports and the plot again from a ``generalization_results.json``: what a test
    does to show that the committed reports are what their numbers make."""
    from qavoid.generalization import GeneralizationConfig

    with open(json_path) as f:
        data = json.load(f)
    config = GeneralizationConfig(**{k: tuple(map(tuple, v)) if k == "agents" else
                                     tuple(v) if isinstance(v, list) else v for k, v in data["config"].items()})
    os.makedirs(out_dir, exist_ok=True)
    return write_report(data["runs"], {"baselines": data.get("baselines", {})}, config, out_dir)


def plot(rows, path):
    """Crashes per km and net km against the number of training towns, training vs held-out."""
    from qavoid.figures import pyplot
    from qavoid.io import atomic_write

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for agent in sorted({r["agent"] for r in rows}):
        cell = sorted((r for r in rows if r["agent"] == agent), key=lambda r: r["towns"])
        x = [r["towns"] for r in cell]
        for part, style in (("training", "--"), ("heldout", "-")):
            for ax, score in zip(axes, ("crashes_per_km", "median_net_km")):
                ax.errorbar(x, [r[f"{part}_{score}_mean"] for r in cell], yerr=[r[f"{part}_{score}_std"] for r in cell],
                            linestyle=style, marker="o", capsize=3,
                            label=f"{agent}-{cell[0]['sensors']}, {'held-out' if part == 'heldout' else 'training'} towns")
    for ax, title in zip(axes, ("crashes per km (lower is better)", "net km, median town (higher is better)")):
        ax.set_xscale("log", base=2)
        ax.set_xlabel("training towns")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=100))
    plt.close(fig)


