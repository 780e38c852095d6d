"""The reproduction's report: Table 2 beside the paper's, checks against the paper, report.md.

:mod:`qavoid.reproduce` trains the grid; this module turns its results (one dict per run)
into summaries over seeds (:func:`summarise`), the Table 2 cells (:func:`table2_rows`), the
checks of our Table 2 against the paper's claims (:func:`targets`), the best run to animate
(:func:`best_result`), the numbered deviations from the paper (:func:`deviations`) and the
Markdown report (:func:`write_report`).
"""
import json
import math
import os

import numpy as np

from qavoid.io import write_text

#: The paper's Table 2 (section 3.3): (agent, sensors) -> counts and scores over 17,492 test steps.
#: The MLP rows are "Hidden layer [256], Batch Size = 100". Note the paper's own accounting:
#: for Q-learning TP + FP = 17,492 and FN comes on top; for the MLP rows the sums vary
#: (17,487 + 46, 17,492 + 32, 17,494 + 4), so the paper's 17,492 is not a partition of its steps.
PAPER_TABLE2 = {
    ("qtable", 3): {"tp": 17131, "fp": 361, "fn": 399, "precision": 0.9793, "recall": 0.9772, "f1": 0.9782},
    ("qtable", 5): {"tp": 17268, "fp": 224, "fn": 227, "precision": 0.9871, "recall": 0.9870, "f1": 0.9871},
    ("qtable", 7): {"tp": 17330, "fp": 162, "fn": 171, "precision": 0.9907, "recall": 0.9902, "f1": 0.9904},
    ("mlpq", 3): {"tp": 17451, "fp": 36, "fn": 46, "precision": 0.9979, "recall": 0.9973, "f1": 0.9976},
    ("mlpq", 5): {"tp": 17462, "fp": 30, "fn": 32, "precision": 0.9982, "recall": 0.9981, "f1": 0.9982},
    ("mlpq", 7): {"tp": 17486, "fp": 8, "fn": 4, "precision": 0.9995, "recall": 0.9996, "f1": 0.9995},
}
PAPER_EVAL_STEPS = 17_492

AGENT_NAMES = {"qtable": "Q-learning (table)", "mlpq": "Q-learning with MLP"}


# ---- summaries --------------------------------------------------------------------------------

SCORES = ("tp", "fp", "fn", "precision", "recall", "f1", "crashes", "crashes_per_km", "reverse_share",
          "net_forward_km", "cells_visited")
BASELINE_NAMES = {"reflex": "Reflex (examples/drive.py)", "lane-keeper": "Lane keeper (hand-written)",
                  "rocking": "Rocking on the spot"}


def summarise(results, config):
    """Group results by grid cell; mean, standard deviation and n over seeds of every score.

    Returns a list of dicts with ``agent, sensors, hidden, batch_size, buffer_size, reward,
    n, seeds`` and, per score in :data:`SCORES` plus ``train_s``, ``<score>_mean`` and
    ``<score>_std`` (sample standard deviation, ddof=1; 0.0 with a single seed).
    """
    cells = {}
    for r in results:
        s = r["spec"]
        reward = dict(s.get("world_options", {})).get("reward", "paper")
        cell = (s["agent"], s["sensors"], tuple(s["hidden"] or ()), s["batch_size"], s["buffer_size"], reward)
        cells.setdefault(cell, []).append(r)
    rows = []
    for (agent, sensors, hidden, batch, buffer, reward), rs in sorted(cells.items(),
                                                                      key=lambda kv: _cell_order(kv[0])):
        row = {"agent": agent, "sensors": sensors, "hidden": list(hidden) or None, "batch_size": batch,
               "buffer_size": buffer, "reward": reward, "n": len(rs),
               "seeds": sorted(r["spec"]["seed"] for r in rs)}
        for name in SCORES + ("train_s",):
            values = np.array([r["report"].get(name, 0) if name in SCORES else r[name] for r in rs],
                              dtype=float)
            row[f"{name}_mean"] = float(values.mean())
            row[f"{name}_std"] = float(values.std(ddof=1)) if len(values) > 1 else 0.0
        rows.append(row)
    return rows


def _cell_order(cell):
    agent, sensors, hidden, batch, buffer, reward = cell
    kind = {"qtable": 0, "mlpq": 1}.get(agent, 2)
    return (reward != "paper", kind, agent, sensors, batch or 0, buffer or 0)


def table2_rows(rows, config, reward=None):
    """The Table 2 cells under ``reward`` (default: the grid's): QTable and MLPQ at the Table 2
    batch and buffer, per sensors."""
    reward = config.reward if reward is None else reward
    out = []
    for row in rows:
        if row["reward"] != reward or row["agent"] not in ("qtable", "mlpq"):
            continue
        if row["agent"] == "qtable" or (row["batch_size"] == config.table2_batch_size
                                        and row["buffer_size"] == config.table2_buffer_size):
            out.append(row)
    return out


def baseline_rows(rows):
    """The rows of the hand-written baseline policies (:mod:`qavoid.policies`)."""
    return [row for row in rows if row["agent"] in BASELINE_NAMES]


def best_result(results):
    """The run with the fewest test crashes among those that really drive; None without results.

    "Really drive" means reversing on at most a quarter of the steps, so at least half the
    distance is net forward progress: a car shuffling on the spot crashes least of all and
    would otherwise win. If no run qualifies, the fewest crashes overall. Ties: the higher
    F1, then MLPQ, then more sensors.
    """
    results = [r for r in results if r["spec"]["agent"] in ("qtable", "mlpq")]
    if not results:
        return None
    driving = [r for r in results if r["report"]["reverse_share"] <= 0.25] or results
    return min(driving, key=lambda r: (r["report"]["crashes"], -r["report"]["f1"],
                                       r["spec"]["agent"] != "mlpq", -r["spec"]["sensors"]))


def targets(rows, config):
    """Our Table 2 cells checked against the paper's claims: list of (text, agrees).

    Three claims, each line saying which: our MLP crashes no more than the paper's MLP at 7
    sensors (its FP + FN, scaled to our number of test steps and rounded to a whole crash:
    :func:`whole_crashes`), and likewise the Q-table; the MLP crashes no more than the Q-table
    at each sensor count (the paper's Table 2 has it crash less; a tie does not contradict it);
    and more sensors do not crash more (the paper's Fig. 4 text: "more sensors will help").
    Each text names what was compared and both numbers. They describe the result; they are
    not a test of the code: a run with a failing check still succeeds.
    """
    t2 = {(r["agent"], r["sensors"]): r for r in table2_rows(rows, config)}
    steps = f"{config.eval_steps:,} test steps"
    checks = []
    for agent, paper in (("mlpq", (8, 4)), ("qtable", (162, 171))):
        if (agent, 7) in t2:
            c = t2[(agent, 7)]["crashes_mean"]
            allowed = whole_crashes(sum(paper), config)
            checks.append((f"{AGENT_SHORT[agent]}, 7 sensors: {c:.1f} crashes in {steps}, at most {allowed} allowed "
                           f"(the paper's: {paper[0]} + {paper[1]} = {sum(paper)} in {PAPER_EVAL_STEPS:,})",
                           c <= allowed))
    for s in config.sensors:
        if ("mlpq", s) in t2 and ("qtable", s) in t2:
            m, q = t2[("mlpq", s)]["crashes_mean"], t2[("qtable", s)]["crashes_mean"]
            verdict = "a tie" if m == q else ("fewer" if m < q else "more")
            # the paper's MLP crashes less than its Q-table; a tie (0 and 0 in a short run) does not say otherwise
            checks.append((f"{s} sensors: MLPQ {m:.1f} crashes, QTable {q:.1f}: {verdict} "
                           f"(the paper: the MLP crashes less)", m <= q))
    for agent in ("qtable", "mlpq"):
        cs = [t2[(agent, s)]["crashes_mean"] for s in sorted(config.sensors) if (agent, s) in t2]
        if len(cs) > 1:
            ok = all(b <= a * 1.1 + 1 for a, b in zip(cs, cs[1:]))  # within noise: 10% + 1 crash
            checks.append((f"{AGENT_SHORT[agent]}: crashes by sensors {', '.join(f'{c:.1f}' for c in cs)} "
                           f"(the paper: more sensors do not crash more; 10% + 1 crash of noise allowed)", ok))
    return checks


AGENT_SHORT = {"qtable": "QTable", "mlpq": "MLPQ"}


def whole_crashes(paper_crashes, config):
    """The paper's crash count over its 17,492 steps, scaled to ``config.eval_steps`` and rounded to a
    whole crash (half up): a threshold a run can meet or miss (a car crashes 0 or 1 times, never 0.6)."""
    return math.floor(paper_crashes * config.eval_steps / PAPER_EVAL_STEPS + 0.5)


def _seed0(results, agent, sensors, reward, config):
    """The seed-0 result of a Table 2 cell under ``reward`` (None if it did not run)."""
    for r in results:
        s = r["spec"]
        if (s["agent"], s["sensors"], s["seed"], dict(s.get("world_options", {})).get("reward", "paper")) \
                == (agent, sensors, 0, reward) and (agent == "qtable" or (
                    s["batch_size"] == config.table2_batch_size and s["buffer_size"] == config.table2_buffer_size)):
            return r["report"]
    return None


def drive_checks(results, rows, config):
    """Does the learned car drive? Checks of the drive study: list of (text, passed).

    On MLPQ with 7 sensors, seed 0, under the progress reward: at most 5 crashes (a whole
    number after scaling, :func:`whole_crashes`), at least
    12 km net forward, reversing on at most 15% of the steps, at least 100 cells of 10 m
    visited (counts and km over 17,492 steps, scaled to ``eval_steps``). The Q-table with the
    same reward must get at least as far as the reflex policy.
    """
    scale = config.eval_steps / PAPER_EVAL_STEPS
    checks = []
    r = _seed0(results, "mlpq", 7, "progress", config)
    if r is not None:
        allowed = whole_crashes(5, config)
        checks += [
            (f"MLPQ, 7 sensors, progress reward, seed 0: {r['crashes']} crash{'' if r['crashes'] == 1 else 'es'} in {config.eval_steps:,} test steps, "
             f"at most {allowed} allowed", r["crashes"] <= allowed),
            (f"... {r['net_forward_km']:.2f} km net forward, at least {12 * scale:.2f} wanted",
             r["net_forward_km"] >= 12 * scale),
            (f"... reversing on {100 * r['reverse_share']:.1f}% of the steps, at most 15% wanted",
             r["reverse_share"] <= 0.15),
            (f"... {r['cells_visited']} cells of 10 m entered, at least {100 * scale:.0f} wanted",
             r["cells_visited"] >= 100 * scale),
        ]
    reflex = {row["sensors"]: row for row in baseline_rows(rows) if row["agent"] == "reflex"}
    for row in table2_rows(rows, config, reward="progress"):
        if row["agent"] == "qtable" and row["sensors"] in reflex:
            ref = reflex[row["sensors"]]["net_forward_km_mean"]
            got = row["net_forward_km_mean"]
            checks.append((f"QTable, {row['sensors']} sensors, progress reward: {got:.2f} km net forward (mean), "
                           f"at least the reflex policy's {ref:.2f} wanted", got >= ref))
    return checks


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
         "the MLP rows add up to 17,490-17,533",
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
