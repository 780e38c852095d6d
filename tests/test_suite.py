"""The held-out suite: which towns it holds, scoring a policy town by town, and the aggregate."""
import subprocess
import sys

import numpy as np
import pytest

from qavoid import World, evaluate
from qavoid.evaluation import HELDOUT_SEEDS, SuiteReport, TRAINING_SEEDS, evaluate_suite, suite_towns
from qavoid.policies import LaneKeeper, Rocking


def test_the_heldout_suite_is_the_test_town_and_layout_seeds_1000_to_1019():
    towns = suite_towns("heldout")
    assert [t.name for t in towns] == ["test"] + [f"random {s}" for s in range(1000, 1020)]
    assert towns[0].world == {"layout": "test"}
    assert [t.world["layout_seed"] for t in towns[1:]] == list(HELDOUT_SEEDS)
    assert not set(HELDOUT_SEEDS) & set(TRAINING_SEEDS)


@pytest.mark.parametrize("suite, error", [("train", ValueError), ([], ValueError), ([1.5], ValueError),
                                          ([-1], ValueError), (3, TypeError)])
def test_a_bad_suite_is_refused_naming_what_is_accepted(suite, error):
    with pytest.raises(error, match="suite must|layout seed"):
        suite_towns(suite)


def test_each_town_is_scored_as_evaluate_scores_its_own_world():
    world = World(layout="random", layout_seed=3, sensors=7, seed=1)
    policy = LaneKeeper.for_world(world)
    suite = evaluate_suite(policy, [3, 4, 5], sensors=7, steps=300, seed=1, progress=False)
    assert suite.towns == ["random 3", "random 4", "random 5"]
    for seed, report in zip((3, 4, 5), suite.reports):
        alone = evaluate(policy, World(layout="random", layout_seed=seed, sensors=7, seed=1), steps=300, seed=1)
        assert report.to_dict() == alone.to_dict()


def test_the_aggregate_is_the_median_worst_and_total_of_the_towns():
    from qavoid.evaluation import Report

    reports = [Report(steps=1000, tp=1000 - c, fp=c, fn=0, distance_km=1.0, reverse_steps=r,
                      truncations=0, cells_visited=10) for c, r in ((0, 0), (3, 100), (1, 50), (8, 0))]
    suite = SuiteReport(["a", "b", "c", "d"], reports)
    assert suite.median_crashes == 2.0 and suite.worst_crashes == 8 and suite.total_crashes == 12
    assert suite.crashes_per_km == pytest.approx(12 / 4.0)
    assert suite.reverse_share == pytest.approx(150 / 4000)
    assert suite.cells_visited == 40
    text = str(suite)
    assert text.splitlines()[0].split()[:2] == ["town", "crashes"] and "median 2 crashes (worst 8)" in text


def test_rocking_on_the_spot_scores_no_net_km_on_the_suite():
    world = World(layout="random", layout_seed=1000, sensors=7, seed=1)
    suite = evaluate_suite(Rocking.for_world(world), [1000, 1001], steps=200, progress=False)
    assert suite.median_net_km == pytest.approx(0.0, abs=0.002) and suite.reverse_share == pytest.approx(0.5)


def test_evaluate_suite_refuses_options_the_towns_set():
    with pytest.raises(ValueError, match="option towns is set by the suite"):
        evaluate_suite(Rocking(), "heldout", towns=3)


def test_qavoid_eval_suite_heldout_prints_every_town_and_the_aggregate(tmp_path):
    from qavoid import QTable

    model = tmp_path / "q.npz"
    QTable.for_world(World(sensors=5), seed=0).save(model)
    out = subprocess.run([sys.executable, "-m", "qavoid", "eval", str(model), "--suite", "heldout", "--steps", "40",
                          "--no-progress"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert "suite heldout" in lines[0] and "never trained on" in lines[0]
    rows = [line.split()[0] for line in lines[2:23]]
    assert rows == ["test"] + ["random"] * 20
    assert lines[-1].startswith("21 towns, 40 steps each: median")
    np.testing.assert_equal(len(lines), 24)
