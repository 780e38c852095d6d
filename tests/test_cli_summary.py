"""What `qavoid reproduce` ends with: a short summary a newcomer can act on.

Each check names what was compared and both numbers; a threshold is a whole number of crashes
(the paper's count scaled to our test steps, rounded); a tie between the MLP and the Q-table is
not a FAIL; a sentence says what a FAIL means for the settings run (expected in ``--quick``);
and the two panels of Fig. 4 never draw the same span.
"""
import re

import numpy as np
import pytest

from qavoid import figures, report
from qavoid import reproduce as rp


def _result(agent, sensors, crashes, seed=0, reward="paper", loss_curve=None):
    batch, buffer = (100, 50_000) if agent == "mlpq" else (None, None)
    spec = {"agent": agent, "sensors": sensors, "seed": seed, "iterations": 3_000,
            "hidden": [256] if agent == "mlpq" else None, "batch_size": batch, "buffer_size": buffer,
            "world_options": {"reward": reward} if reward != "paper" else {}}
    rep = {"steps": 2_000, "tp": 2_000 - crashes, "fp": crashes, "fn": 0, "precision": 1.0, "recall": 1.0,
           "f1": 1.0, "crashes": crashes, "distance_km": 2.0, "crashes_per_km": crashes / 2.0,
           "mean_km_between_crashes": None, "net_forward_km": 2.0, "reverse_share": 0.0, "cells_visited": 50,
           "vehicle_crashes": 0, "pedestrian_crashes": 0}
    out = {"spec": spec, "report": rep, "train_s": 1.0, "key": f"{agent}{sensors}{seed}{reward}"}
    if loss_curve is not None:
        out.update(loss_curve=list(loss_curve), loss_bin=3)
    return out


@pytest.mark.parametrize("paper, steps, allowed", [(12, 2_000, 1), (333, 2_000, 38), (5, 2_000, 1), (12, 17_492, 12),
                                                   (5, 1_000, 0), (12, 1_458, 1)])
def test_a_threshold_is_the_papers_count_scaled_and_rounded_to_a_whole_crash(paper, steps, allowed):
    # by hand: 12 * 2,000 / 17,492 = 1.37; 333 * 2,000 / 17,492 = 38.07; 5 * 2,000 / 17,492 = 0.57;
    # 5 * 1,000 / 17,492 = 0.29; 12 * 1,458 / 17,492 = 1.0002
    assert report.whole_crashes(paper, rp.ReproduceConfig.quick(eval_steps=steps)) == allowed


def test_the_checks_name_both_numbers_and_whole_crash_thresholds_and_a_tie_passes():
    config = rp.ReproduceConfig.quick(sensors=(5, 7))
    results = [_result("mlpq", 5, 0), _result("qtable", 5, 0), _result("mlpq", 7, 1), _result("qtable", 7, 3)]
    checks = report.targets(report.summarise(results, config), config)
    lines = {text: ok for text, ok in checks}
    tie = next(t for t in lines if t.startswith("5 sensors"))
    assert lines[tie] and "a tie" in tie and "0.0" in tie, tie  # 0 vs 0 is not a FAIL
    mlpq7 = next(t for t in lines if t.startswith("MLPQ, 7 sensors"))
    assert "1.0 crashes in 2,000 test steps, at most 1 allowed" in mlpq7 and lines[mlpq7]
    assert "8 + 4 = 12 in 17,492" in mlpq7
    for text in lines:
        for number in re.findall(r"at most ([\d.,]+) allowed", text):
            assert "." not in number, f"a threshold in a fraction of a crash: {text}"


def test_fewer_mlp_crashes_than_the_table_passes_and_more_fails():
    config = rp.ReproduceConfig.quick(sensors=(3,))
    fewer = dict(report.targets(report.summarise([_result("mlpq", 3, 1), _result("qtable", 3, 4)], config), config))
    more = dict(report.targets(report.summarise([_result("mlpq", 3, 4), _result("qtable", 3, 1)], config), config))
    assert list(fewer.values()) == [True] and "fewer" in next(iter(fewer))
    assert list(more.values()) == [False] and "more" in next(iter(more))


def test_the_summary_says_what_a_fail_means_for_small_and_full_settings():
    quick = rp.ReproduceConfig.quick()
    out = report.checks_lines(quick, [("a check", False)], [("a drive check", True)])
    assert out[0].startswith("Checks against the paper's Table 2") and out[1] == "  FAIL  a check"
    assert out[2].startswith("Does the learned car drive?") and out[3] == "  PASS  a drive check"
    assert "a FAIL here is expected and says nothing about the code" in out[4] and "without --quick" in out[4]
    assert "3,000 iterations" in out[4]
    full = report.what_checks_mean(rp.ReproduceConfig())
    assert "seed noise" in full and "--quick" not in full


@pytest.mark.parametrize("iterations, zoom", [(100_000, 20_000), (3_000, 600), (20_000, 4_000), (20_001, 20_000)])
def test_fig4_zooms_on_a_fifth_of_a_short_run_so_its_two_panels_differ(iterations, zoom):
    assert figures.zoom_iterations(iterations) == zoom


def test_fig4_of_a_quick_run_draws_two_different_spans(tmp_path, monkeypatch):
    config = rp.ReproduceConfig.quick(sensors=(3, 5))
    rng = np.random.default_rng(0)
    results = [_result("mlpq", s, 0, loss_curve=rng.random(1_000)) for s in (3, 5)]
    drawn = []
    plt = figures.pyplot()  # imported here: collecting this file should not cost pyplot's import
    monkeypatch.setattr(plt, "close", lambda fig=None: drawn.append(fig))
    figures.fig4(results, config, tmp_path / "fig4.png")
    (fig,) = drawn
    a, b = fig.axes
    assert a.get_xlim() == (0, 3_000) and b.get_xlim() == (0, 600)
    assert "first 600 iterations" in b.get_title()
