"""The reproduction's report: report.md, with Table 2 beside the paper's, the checks and the deviations.

:mod:`qavoid.reproduce` trains the grid and :mod:`qavoid.results` summarises its results and
checks them against the paper (its names are importable from here too); this module writes
the numbered deviations from the paper (:func:`deviations`), the drive study's section
(:func:`drive_study_lines`), the Markdown report (:func:`write_report`) and the summary
``qavoid reproduce`` prints at the end (:func:`summary_lines`).
"""
import json
import os

import numpy as np

from qavoid.atomic import write_text
from qavoid.results import (AGENT_NAMES, AGENT_SHORT, BASELINE_NAMES, PAPER_EVAL_STEPS,  # noqa: F401
                            PAPER_TABLE2, SCORES, baseline_rows, best_result, drive_checks, summarise,
                            table2_rows, targets, whole_crashes)


def _drive_row(name, row, fmt_reward=True):
    reward = f" | {row['reward']}" if fmt_reward else " | -"
    return (f"| {name} | {row['sensors']}{reward} | {plus_minus(row, 'crashes', '.1f')} | "
            f"{plus_minus(row, 'net_forward_km', '.2f')} | {plus_minus(row, 'reverse_share', '.2f')} | "
            f"{plus_minus(row, 'cells_visited', '.0f')} | {plus_minus(row, 'f1', '.4f')} |")


def drive_study_lines(results, rows, config, checks):
    """report.md's drive study: Table 2's cells under both rewards, the baselines, the checks."""
    progress = table2_rows(rows, config, reward="progress")
    if not progress and not baseline_rows(rows):
        return []
    out = ["## The drive study: the paper's reward beside the progress reward", "",
           "Table 2's cells trained again with `reward=\"progress\"` (+5 for a step straight on, -20 for a "
           "step back, 0 for a full-lock turn, -500 for a crash: rocking loses, circling earns nothing; "
           "chapter 07), beside the same cells under the paper's reward and the hand-written baselines, "
           f"all scored by the same evaluation ({config.eval_steps:,} greedy steps on "
           f"`{config.test_layout}`, seed {config.eval_seed}; mean ± std over seeds). *Net km* is "
           "kilometres forwards minus backwards; *cells* counts the distinct 10 m x 10 m squares entered.",
           "", "| policy | sensors | reward | crashes | net forward km | reverse share | cells | F1 |",
           "|---|---:|---|---:|---:|---:|---:|---:|"]
    for row in table2_rows(rows, config, reward="paper") + progress:
        out.append(_drive_row(AGENT_NAMES[row["agent"]], row))
    for row in baseline_rows(rows):
        out.append(_drive_row(BASELINE_NAMES[row["agent"]], row, fmt_reward=False))
    out += ["", "Checks (does the learned car drive?):", ""]
    out += [f"- {'PASS' if ok else 'FAIL'}: {text}" for text, ok in checks] or ["- (the cells did not run)"]
    out += ["", "![driving curves](drive_curves.png)", "",
            "Driving during training: every few thousand iterations the greedy policy drives 1,000 steps "
            "on the test town (seed 0 each time); crashes per km, net km per 1,000 steps and the reverse "
            "share, mean over seeds, for Table 2's 7-sensor cells under both rewards.", ""]
    return out


# ---- report.md ------------------------------------------------------------------------------

def plus_minus(row, name, fmt):
    """A summary row's score ``name`` as text, ``mean ± std`` in format ``fmt`` (the mean alone for one seed)."""
    mean, std = row[f"{name}_mean"], row[f"{name}_std"]
    return f"{mean:{fmt}} ± {std:{fmt}}" if row["n"] > 1 else f"{mean:{fmt}}"


def flattering_f1(every_k_steps):
    """F1 of an agent that crashes once every ``k`` steps (half into obstacles, half into borders).

    Scored by :class:`~qavoid.evaluation.Report` itself over ``2k`` steps: 2 crashes, one FP and one FN.
    """
    from qavoid.evaluation import Report

    k = every_k_steps
    return Report(steps=2 * k, tp=2 * k - 2, fp=1, fn=1, distance_km=0.0).f1


def deviations(config):
    """The numbered "Deviations from the paper" list: (what, paper, ours, reason) per item."""
    from qavoid.mlpq import WORLD_REWARD_SCALE, MLPQConfig
    from qavoid.qtable import QTableConfig

    q, m = QTableConfig(), MLPQConfig(reward_scale=WORLD_REWARD_SCALE)  # as the grid makes it (reproduce.make_agent)
    edges = ", ".join(f"{e:g}" for e in q.bins)
    return [
        ("Learning rate", "α = 0.9 (Table 1)",
         f"Q-table alpha = {q.alpha:g}; MLP {m.optimiser} step size lr = {m.lr:g}",
         "0.9 is no usable step size for a gradient optimiser, and for the table it lets one noisy "
         "transition overwrite what many taught (the paper's own Algorithm 1 text uses 0.1)"),
        ("Discount factor", "γ = 0.1 (Table 1)",
         f"Q-table gamma = {q.gamma:g}; MLP gamma = {m.gamma:g}",
         "with γ = 0.1 a crash 3 steps (3 m) ahead is worth 0.1% of one now, so the car cannot learn to "
         "turn early; its turning circle is several metres"),
        ("Learning library", "TensorFlow", "hand-written numpy MLP (qavoid.mlp, qavoid.optim)",
         "qavoid is a from-scratch teaching library; the maths is the same"),
        ("Epochs and minibatches", "Table 1: 1 epoch of 100,000 iterations; Algorithm 2: 5 epochs, minibatch 64",
         f"one pass of {config.iterations:,} iterations (one car transition each), one minibatch step "
         f"every {m.train_every} transition(s) after {m.learning_starts:,}; batch sizes from Table 1",
         "the paper contradicts itself; we follow Table 1, which Table 2 reports"),
        ("Loss", "eq. 2: L1, 1/n Σ|x_i - Q(S,A)|; the text also says RMSE is minimised",
         f"{m.loss} loss on Q(s,a) - td_target, rewards scaled by {m.reward_scale:g}; target network "
         f"({m.target_update}, every {m.target_update_every} steps), double DQN = {m.double_dqn}, "
         f"gradient clip {m.grad_clip:g}",
         "standard, stable DQN practice (Mnih et al. 2015, van Hasselt et al. 2016); Fig. 4's loss "
         "values are therefore not on the paper's scale, only their shape compares"),
        ("Exploration", "not stated",
         f"epsilon-greedy, MLP {m.epsilon_start:g} -> {m.epsilon_end:g} over {m.epsilon_decay_steps:,} "
         f"transitions; Q-table {q.epsilon:g} -> {q.epsilon_end:g} over {q.epsilon_decay_steps:,}",
         "the paper gives no schedule"),
        ("Q-table states", "not stated",
         f"each sensor's distance cut into bins at {edges} m, combined into one state ({len(q.bins) + 1}^sensors states)",
         "the paper does not say how continuous readings index its table"),
        ("Evaluation accounting", "17,492 steps; for Q-learning TP + FP = 17,492 and FN comes on top, "
         "the MLP rows add up to 17,498-17,533",
         f"{config.eval_steps:,} steps, each exactly one of TP / FP / FN (TP + FP + FN = steps); the car "
         f"restarts after a crash or after the World's max_steps",
         "a partition of the steps is the only reading that makes all three counts well defined"),
        ("Table 2's MLP buffer", "Table 2 states batch 100, not the buffer",
         f"buffer {config.table2_buffer_size:,} for the Table 2 rows; the full grid has both",
         "the paper's Table 1 offers 10,000 and 50,000"),
        ("Fig. 4 settings", "caption: batch 100; text: batch 40", f"batch {config.table2_batch_size}",
         "the caption matches Table 2"),
        ("5-sensor angles", "not stated (Table 1 lists 0, 45, 60, 75 deg)", "0, ±45, ±75 deg",
         "the outer pair of the 7-sensor set, as World documents"),
        ("The world", "an unpublished pygame simulation (Figs. 3 and 5)",
         "our reconstruction: layouts 'train' and 'test', dt, turning rate, car size, 15-degree sensor "
         "cones and episode truncation are World's documented defaults",
         "the paper does not give its geometry or physics"),
        ("Seeds", "one run per setting", f"{config.seeds} seed(s) per cell, mean ± sample std (ddof = 1)",
         "a single run cannot tell a result from luck"),
    ]


def small_settings(config):
    """True for settings below the paper's (``--quick``): a smoke test, whose agents have not learnt."""
    return config.iterations < 100_000 or config.eval_steps < PAPER_EVAL_STEPS


def what_checks_mean(config):
    """One sentence on how to read the PASS/FAIL lines for these settings (printed under them)."""
    if small_settings(config):
        return (f"These checks describe results, not the code (the exit status ignores them). With "
                f"{config.iterations:,} iterations and {config.eval_steps:,} test steps the agents have not "
                "learnt to drive yet, so a FAIL here is expected and says nothing about the code: run "
                "'qavoid reproduce' without --quick for results to compare with the paper.")
    return (f"These checks describe results, not the code (the exit status ignores them). With a handful "
            f"of crashes per {config.eval_steps:,} steps, a FAIL on the sensor ordering is usually seed noise: "
            "compare the ± columns in report.md.")


def runs_line(stats, out_dir):
    """The line counting a grid's runs (``stats`` of :func:`qavoid.reproduce.run_grid`): skipped
    because cached in ``out_dir/runs``, trained, failed."""
    return (f"{stats['total']} runs: {stats['cached']} skipped (cached in {os.path.join(out_dir, 'runs')}), "
            f"{stats['trained']} trained, {len(stats['failed'])} failed")


def checks_lines(config, targets, drive):
    """The checks as ``qavoid reproduce`` prints them: a title over each list, a PASS or FAIL line
    per check, and how to read them (:func:`what_checks_mean`)."""
    seeds = f"mean over {config.seeds} seed{'s' if config.seeds > 1 else ''}"
    lines = []
    for title, checks in ((f"Checks against the paper's Table 2 ({seeds}):", targets),
                          ("Does the learned car drive? (the drive study, progress reward)", drive)):
        if checks:
            lines.append(title)
            lines += [f"  {'PASS' if ok else 'FAIL'}  {text}" for text, ok in checks]
    if targets or drive:
        lines.append(what_checks_mean(config))
    return lines


def summary_lines(config, stats, out_dir, targets, drive):
    """What ``qavoid reproduce`` prints at the end (stdout): the runs counted (:func:`runs_line`),
    the checks (:func:`checks_lines`) and the report's path."""
    return [runs_line(stats, out_dir), *checks_lines(config, targets, drive),
            f"report: {os.path.join(out_dir, 'report.md')}"]


def write_report(path, config, rows, results, best, stats, checks, frame_files, drive=()):
    """Write ``report.md``: Table 2 beside the paper's, the grid, the targets, deviations, discussion."""
    quick = small_settings(config)
    out = ["# qavoid: reproducing Arvinda & Senthilnath (2018)", ""]
    if quick:
        out += [f"> **Small settings** ({config.iterations:,} iterations, {config.eval_steps:,} test steps): "
                "a smoke test of the pipeline, not a reproduction. Run `qavoid reproduce` for the full grid.", ""]
    t2 = table2_rows(rows, config)
    out += ["## Table 2: ours beside the paper's", "",
            f"Ours: mean ± sample standard deviation over {config.seeds} seed(s), each trained "
            f"{config.iterations:,} iterations on layout `{config.train_layout}` and evaluated for "
            f"{config.eval_steps:,} greedy steps on `World(layout=\"{config.test_layout}\", sensors=s, "
            f"seed={config.eval_seed})`. MLP rows: hidden {list(config.hidden)}, batch "
            f"{config.table2_batch_size}, buffer {config.table2_buffer_size:,}. Paper's numbers in the "
            f"*paper* columns (17,492 steps)."
            + (f" World options: {', '.join(f'{k}={v}' for k, v in config.world_options)}."
               if config.world_options else ""), "",
            "| agent | sensors | TP | FP | FN | precision | recall | F1 | crashes/km | reverse share | net forward km "
            "| paper TP | paper FP | paper FN | paper P | paper R | paper F1 |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for row in t2:
        p = PAPER_TABLE2.get((row["agent"], row["sensors"]), {})
        out.append(f"| {AGENT_NAMES[row['agent']]} | {row['sensors']} | {plus_minus(row, 'tp', '.1f')} | "
                   f"{plus_minus(row, 'fp', '.1f')} | {plus_minus(row, 'fn', '.1f')} | {plus_minus(row, 'precision', '.4f')} | "
                   f"{plus_minus(row, 'recall', '.4f')} | {plus_minus(row, 'f1', '.4f')} | {plus_minus(row, 'crashes_per_km', '.3f')} | "
                   f"{plus_minus(row, 'reverse_share', '.3f')} | {plus_minus(row, 'net_forward_km', '.2f')} | {p.get('tp', '')} | {p.get('fp', '')} | {p.get('fn', '')} | "
                   f"{p.get('precision', '')} | {p.get('recall', '')} | {p.get('f1', '')} |")
    out += ["", "## Checks against the paper", "",
            "Each line compares our Table 2 with one claim of the paper, with both numbers: PASS where "
            "ours agrees, FAIL where it does not. `qavoid reproduce` exits 0 whatever they say (non-zero "
            "only when a run fails). " + what_checks_mean(config), ""]
    out += [f"- {'PASS' if ok else 'FAIL'}: {text}" for text, ok in checks] or ["- (no Table 2 cells ran)"]
    out += [""] + drive_study_lines(results, rows, config, drive)
    out += ["## The full grid (Table 1)", "",
            "| agent | sensors | batch | buffer | reward | n | crashes | F1 | crashes/km | train time (s) |",
            "|---|---:|---:|---:|---|---:|---:|---:|---:|---:|"]
    for row in rows:
        if row["agent"] not in AGENT_NAMES:
            continue
        out.append(f"| {row['agent']} | {row['sensors']} | {row['batch_size'] or '-'} | "
                   f"{row['buffer_size'] or '-'} | {row['reward']} | {row['n']} | {plus_minus(row, 'crashes', '.1f')} | "
                   f"{plus_minus(row, 'f1', '.4f')} | {plus_minus(row, 'crashes_per_km', '.3f')} | {plus_minus(row, 'train_s', '.1f')} |")
    b = best["report"]
    between = b["mean_km_between_crashes"]
    out += ["", "## Figures", "", "![Fig. 4 reproduced](fig4.png)", "",
            f"Best agent (fewest crashes among runs reversing on at most 25% of steps, if any; "
            f"{best['label'].split()[0]}, {best['spec']['sensors']} sensors, seed "
            f"{best['spec']['seed']}: {b['crashes']} crashes in {b['steps']:,} steps, "
            f"{'no crash' if between is None else f'{between:.2f} km between crashes'}, reversing on "
            f"{100 * b['reverse_share']:.0f}% of steps) driving the "
            f"test layout:", "", "![best agent](best_agent.gif)", "",
            "Frames: " + ", ".join(f"[{os.path.basename(f)}](frames/{os.path.basename(f)})" for f in frame_files), ""]
    out += ["## Deviations from the paper", ""]
    for i, (what, paper, ours, why) in enumerate(deviations(config), 1):
        out.append(f"{i}. **{what}.** Paper: {paper}. Ours: {ours}. Why: {why}.")
    worst = max(t2, key=lambda r: r["crashes_mean"]) if t2 else None
    out += ["", "## Discussion: what F1 on steps does and does not say", "",
            "The paper counts every crash-free step as a true positive. Crash-free steps outnumber "
            "crashes so heavily that precision, recall and F1 sit near 1 for any agent that is not "
            f"hopeless: one that crashes once every 100 steps (100 m at 10 m/s with the World's default "
            f"dt of 0.1 s) scores F1 = {flattering_f1(100):.4f}, one that crashes every 20 steps still "
            f"{flattering_f1(20):.4f}. The "
            "paper's Q-learning with 3 sensors (F1 0.9782) crashes once every 23 steps on average. "
            "Crashes per km and the distance between crashes are the numbers a driver would care "
            "about, so both are reported above.", "",
            "A second trap: a policy can avoid crashes by not going anywhere. Alternating FORWARD "
            "and REVERSE keeps the car in place and scores almost perfectly on steps. The *reverse "
            "share* column shows how much of its time each agent spent reversing; a share near 0.5 "
            "means the F1 was earned by shuffling on the spot, not by driving, and *net forward km* "
            "(kilometres forwards minus kilometres backwards) shows how far it really got."]
    shufflers = [r for r in t2 if r["reverse_share_mean"] > 0.4]
    if shufflers:
        out += ["", f"**In this run {len(shufflers)} of the {len(t2)} Table 2 cells reverse on more than 40% "
                f"of their steps** (" + ", ".join(f"{r['agent']} {r['sensors']} sensors "
                                                 f"{r['reverse_share_mean']:.2f}" for r in shufflers) +
                "): their near-perfect scores come from oscillating on the spot, not from driving "
                "around the obstacles. The reward (+5 for every step without a crash, whatever the "
                "car does) pays for that, in the paper as in our World."]
    if worst is not None:
        out += ["", f"In this run the Table 2 cell with the most crashes is {worst['agent']} with "
                f"{worst['sensors']} sensors: {worst['crashes_mean']:.1f} crashes in {config.eval_steps:,} "
                f"steps (F1 {worst['f1_mean']:.4f}, {worst['crashes_per_km_mean']:.3f} crashes per km)."]
    per_kind, cpu_total = {}, 0.0
    for r in results:
        k = f"mlpq b{r['spec']['batch_size']}" if r["spec"]["agent"] == "mlpq" else r["spec"]["agent"]
        cpu = r.get("train_cpu_s", r["train_s"]) + r.get("eval_cpu_s", r["eval_s"])
        per_kind.setdefault(k, []).append((r["train_s"], cpu))
        cpu_total += cpu
    out += ["", "## Settings and cost", "",
            f"- Grid: {len(results)} runs ({stats['cached']} from the cache, {stats['trained']} trained "
            f"now, {len(stats['failed'])} failed) on {stats['jobs']} worker(s); this invocation took "
            f"{stats['total_s']:.1f} s ({stats['wall_s']:.1f} s training).",
            "- Mean time per run, training wall clock / training + evaluation CPU: " + ", ".join(
                f"{k} {np.mean([w for w, _ in v]):.1f} s / {np.mean([c for _, c in v]):.1f} s"
                for k, v in sorted(per_kind.items())) + " (measured when each run was trained; wall "
            "clock grows when other programs share the cores, CPU time does not).",
            f"- CPU time of all runs: {cpu_total:.0f} s, i.e. about {cpu_total / 60 / max(stats['jobs'], 1):.1f} min "
            f"of wall clock on {stats['jobs']} otherwise idle core(s).",
            "- Grid settings (`ReproduceConfig`):", "", "```json", json.dumps(config.to_dict(), indent=1), "```", "",
            "- Agent settings of the best run, as used (defaults filled in):", "", "```json",
            json.dumps(best["settings"]["agent"], indent=1, default=str), "```", ""]
    if stats["failed"]:
        out += ["## Failed runs", ""] + [f"- {f}" for f in stats["failed"]] + [""]
    write_text(path, "\n".join(out) + "\n")  # atomic: the old report or the whole new one
    return path
