"""The grid's results: summaries over seeds, Table 2's cells, the checks against the paper.

:mod:`qavoid.reproduce` trains the grid; this module turns its results (one dict per run)
into summaries over seeds (:func:`summarise`), the Table 2 cells (:func:`table2_rows`), the
checks of our Table 2 against the paper's claims (:func:`targets`), the checks that the
learned car drives (:func:`drive_checks`), both from a grid's results (:func:`grid_checks`),
and the best run to animate (:func:`best_result`).
:mod:`qavoid.report` writes them into report.md.
"""
import math

import numpy as np

from qavoid.evaluation import counted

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
            (f"MLPQ, 7 sensors, progress reward, seed 0: {counted(r['crashes'], 'crash', 'crashes')} in {config.eval_steps:,} test steps, "
             f"at most {allowed} allowed", r["crashes"] <= allowed),
            (f"... {r['net_forward_km']:.2f} km net forward, at least {12 * scale:.2f} wanted",
             r["net_forward_km"] >= 12 * scale),
            (f"... reversing on {100 * r['reverse_share']:.1f}% of the steps, at most 15% wanted",
             r["reverse_share"] <= 0.15),
            (f"... {counted(r['cells_visited'], 'cell')} of 10 m entered, at least {100 * scale:.0f} wanted",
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


def grid_checks(results, config):
    """A grid's summary rows and both lists of checks: ``(rows, targets, drive_checks)``.

    What :func:`qavoid.reproduce.reproduce` writes into report.md and ``qavoid reproduce``
    prints (:func:`qavoid.report.summary_lines`), from the runs' results alone.
    """
    rows = summarise(results, config)
    return rows, targets(rows, config), drive_checks(results, rows, config)
