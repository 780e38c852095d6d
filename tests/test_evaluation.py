"""evaluate() and Report: the paper's counts and scores, checked by hand and against Table 2."""
import json
import math

import numpy as np
import pytest

from qavoid import Action, BatchWorld, QTable, World
from qavoid.evaluation import Report, evaluate


# ---- Report arithmetic on hand-made counts ----------------------------------------------------

def test_report_scores_match_hand_computation():
    r = Report(steps=1000, tp=990, fp=4, fn=6, distance_km=1.0, reverse_steps=100)
    assert r.precision == pytest.approx(990 / 994)
    assert r.recall == pytest.approx(990 / 996)
    # F1 = 2 TP / (2 TP + FP + FN): the same number by another route
    assert r.f1 == pytest.approx(1980 / 1990)
    assert r.crashes == 10
    assert r.crashes_per_km == pytest.approx(10.0)
    assert r.mean_km_between_crashes == pytest.approx(0.1)
    assert r.reverse_share == pytest.approx(0.1)
    assert r.net_forward_km == pytest.approx(0.9 - 0.1)  # 900 steps forwards, 100 back, 1 m each


@pytest.mark.parametrize("tp, fp, fn, p, rc, f1", [
    (17131, 361, 399, 0.9793, 0.9772, 0.9782),   # the paper's Table 2, Q-learning, 3 sensors
    (17268, 224, 227, 0.9871, 0.9870, 0.9871),   # 5 sensors
    (17330, 162, 171, 0.9907, 0.9902, 0.9904),   # 7 sensors
    (17451, 36, 46, 0.9979, 0.9973, 0.9976),     # MLP, 3 sensors
])
def test_report_reproduces_the_papers_published_scores_from_its_counts(tp, fp, fn, p, rc, f1):
    r = Report(steps=tp + fp + fn, tp=tp, fp=fp, fn=fn, distance_km=1.0)
    # the paper truncates to 4 digits, so allow one unit in the last place either way
    assert r.precision == pytest.approx(p, abs=1.5e-4)
    assert r.recall == pytest.approx(rc, abs=1.5e-4)
    assert r.f1 == pytest.approx(f1, abs=1.5e-4)


def test_report_without_true_positives_scores_zero_instead_of_dividing_by_zero():
    r = Report(steps=5, tp=0, fp=0, fn=5, distance_km=0.005)
    assert (r.precision, r.recall, r.f1) == (0.0, 0.0, 0.0)
    r = Report(steps=0, tp=0, fp=0, fn=0, distance_km=0.0)
    assert (r.precision, r.recall, r.f1, r.crashes_per_km, r.reverse_share) == (0.0, 0.0, 0.0, 0.0, 0.0)


def test_report_without_crashes_is_perfect_with_infinite_distance_between_crashes():
    r = Report(steps=50, tp=50, fp=0, fn=0, distance_km=0.05)
    assert (r.precision, r.recall, r.f1, r.crashes_per_km) == (1.0, 1.0, 1.0, 0.0)
    assert math.isinf(r.mean_km_between_crashes)
    d = r.to_dict()
    assert d["mean_km_between_crashes"] is None
    json.dumps(d, allow_nan=False)  # strict JSON: no Infinity/NaN


def test_report_crashes_per_km_is_infinite_when_crashing_without_distance():
    assert math.isinf(Report(steps=1, tp=0, fp=1, fn=0, distance_km=0.0).crashes_per_km)


def test_report_rejects_counts_that_do_not_add_up_or_are_negative():
    with pytest.raises(ValueError, match="add up"):
        Report(steps=10, tp=9, fp=2, fn=0, distance_km=0.01)
    with pytest.raises(ValueError, match="fp"):
        Report(steps=10, tp=11, fp=-1, fn=0, distance_km=0.01)
    with pytest.raises(ValueError, match="reverse_steps"):
        Report(steps=10, tp=10, fp=0, fn=0, distance_km=0.01, reverse_steps=11)


def test_report_prints_a_fixed_precision_table():
    text = str(Report(steps=1000, tp=990, fp=4, fn=6, distance_km=1.0, reverse_steps=100))
    lines = text.splitlines()
    assert lines[0].split() == ["steps", "TP", "FP", "FN", "precision", "recall", "F1"]
    assert lines[1].split() == ["1000", "990", "4", "6", "0.9960", "0.9940", "0.9950"]
    driving, crashes = lines[2], lines[3]  # what the car did, then its crashes against the odometer
    assert "net forward 0.800 km" in driving and "10.0%" in driving   # 1 km - 2 x 0.1 km driven back
    assert "10.000 per km" in crashes and "one every 0.100 km" in crashes


@pytest.mark.parametrize("cells, words", [(0, "0 cells of"), (1, "1 cell of"), (2, "2 cells of")])
def test_report_counts_its_cells_in_words_that_agree_with_the_number(cells, words):
    driving = str(Report(steps=10, tp=10, fp=0, fn=0, distance_km=0.01, cells_visited=cells)).splitlines()[2]
    assert driving.endswith(f"{words} 10 m x 10 m entered"), driving


def test_report_to_dict_holds_every_count_and_score():
    d = Report(steps=1000, tp=990, fp=4, fn=6, distance_km=1.0).to_dict()
    assert {"steps", "tp", "fp", "fn", "precision", "recall", "f1", "crashes", "distance_km",
            "crashes_per_km", "mean_km_between_crashes", "reverse_share"} <= set(d)
    assert d["f1"] == pytest.approx(1980 / 1990)


# ---- evaluate against scripted policies whose crashes follow from geometry -------------------

class _Always:
    """A scripted policy: the same action every step."""

    def __init__(self, action):
        self.action = int(action)

    def act(self, obs, explore=True):
        assert explore is False  # evaluate must ask for the greedy policy
        return self.action


class _FixedStart:
    """A World whose every reset puts the car at the same pose (so crashes repeat exactly)."""

    def __init__(self, world, pose):
        self.world, self.pose = world, pose
        self.speed, self.dt = world.speed, world.dt

    def reset(self, seed=None):
        return self.world.reset(seed=seed, options={"pose": self.pose})

    def step(self, action):
        return self.world.step(action)


def _steps_to_cover(gap_m, step_m):
    """Steps driving straight until the car has moved more than ``gap_m`` metres (first contact)."""
    return math.floor(gap_m / step_m) + 1


def test_evaluate_counts_a_border_crash_every_k_steps_driving_into_the_outer_wall():
    world = World(layout="train", sensors=3, seed=0)
    x_min, y_min = world.layout.bounds[:2]      # the outer wall runs along y = y_min
    y0 = 40.4                                    # on the west outer road (centre line x = 0), heading south
    step_m = world.speed * world.dt
    k = _steps_to_cover(y0 - world.car_length / 2 - y_min, step_m)   # 42 with the defaults
    steps = 5 * k + 7
    report = evaluate(_Always(Action.FORWARD), _FixedStart(world, (0.0, y0, -math.pi / 2)), steps=steps)
    assert (report.fn, report.fp, report.tp) == (5, 0, steps - 5)
    assert report.distance_km == pytest.approx(steps * step_m / 1000)
    assert report.reverse_share == 0.0


def test_evaluate_counts_an_obstacle_crash_every_k_steps_driving_into_a_parked_car():
    world = World(layout="train", sensors=3, seed=0)
    corners = world.layout.obstacles[0]          # a parked car along the south outer road
    x_rear = corners[:, 0].min()
    y_mid = corners[:, 1].mean()
    assert np.ptp(corners[:, 0]) > np.ptp(corners[:, 1]), "expected a car parked along an east-west road"
    gap = 10.4                                   # metres from our front bumper to its rear
    x0 = x_rear - gap - world.car_length / 2
    k = _steps_to_cover(gap, world.speed * world.dt)                 # 11
    report = evaluate(_Always(Action.FORWARD), _FixedStart(world, (x0, y_mid, 0.0)), steps=3 * k)
    assert (report.fp, report.fn, report.tp) == (3, 0, 3 * k - 3)


def test_evaluate_counts_reversing_steps():
    world = World(layout="train", sensors=3, seed=0)
    report = evaluate(_Always(Action.REVERSE), world, steps=30)
    assert report.reverse_steps == 30 and report.reverse_share == 1.0
    assert report.tp + report.fp + report.fn == 30


def test_evaluate_is_deterministic_for_a_world_seed_and_leaves_the_agent_unchanged():
    def fresh():
        return QTable.for_world(World(layout="test", sensors=3), seed=5)  # untrained: every choice is a tie

    agent = fresh()
    state = agent.rng.bit_generator.state
    a = evaluate(agent, World(layout="test", sensors=3, seed=1), steps=400)
    assert agent.rng.bit_generator.state == state      # tie-breaking randomness restored
    b = evaluate(agent, World(layout="test", sensors=3, seed=1), steps=400)
    c = evaluate(fresh(), World(layout="test", sensors=3, seed=1), steps=400)
    assert a == b == c
    assert a.crashes > 0  # a random driver crashes, so the equality compares real counts


def test_evaluate_seed_argument_overrides_the_worlds_generator():
    agent = QTable.for_world(World(layout="test", sensors=3), seed=5)
    world = World(layout="test", sensors=3, seed=123)
    a = evaluate(agent, world, steps=300, seed=1)
    b = evaluate(agent, world, steps=300, seed=1)   # same World object, already used
    assert a == b


def test_evaluate_on_a_batchworld_scores_exactly_the_requested_steps():
    agent = QTable.for_world(World(layout="test", sensors=3), seed=5)
    report = evaluate(agent, BatchWorld(layout="test", sensors=3, n_cars=8, seed=1), steps=203)
    assert report.steps == 203 and report.tp + report.fp + report.fn == 203
    assert report.crashes > 0


@pytest.mark.parametrize("steps", [0, -3, 2.5, True])
def test_evaluate_rejects_bad_step_counts(steps):
    with pytest.raises(ValueError, match="steps"):
        evaluate(_Always(0), World(layout="train", sensors=3, seed=0), steps=steps)


@pytest.mark.parametrize("cells, words", [(1, "... 1 cell of 10 m entered"), (3, "... 3 cells of 10 m entered")])
def test_the_drive_study_check_counts_cells_in_words_that_agree_with_the_number(cells, words):
    from qavoid.experiment import ReproduceConfig
    from qavoid.results import drive_checks

    config = ReproduceConfig()
    spec = {"agent": "mlpq", "sensors": 7, "seed": 0, "world_options": {"reward": "progress"},
            "batch_size": config.table2_batch_size, "buffer_size": config.table2_buffer_size}
    report = {"crashes": 0, "net_forward_km": 1.0, "reverse_share": 0.1, "cells_visited": cells}
    texts = [text for text, _ in drive_checks([{"spec": spec, "report": report}], [], config)]
    assert any(text.startswith(words + ", at least") for text in texts), texts
