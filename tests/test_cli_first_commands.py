"""The first commands a new user types say what is true: `qavoid train` with its defaults ends by
saying why the car does not drive and what to add, shows its elapsed time and an ETA, and its
--help gives the reward scale it really uses; `qavoid eval` prints net km and reversing beside
the odometer, each with what it measures, and a drive without a crash says "no crash"."""
import os
import re
import subprocess
import sys

import numpy as np

from qavoid.cli import _drives, _why_not_driving
from qavoid.evaluation import Report


def run(*args, cwd=None):
    env = dict(os.environ, SDL_VIDEODRIVER="dummy", MPLBACKEND="Agg", PYGAME_HIDE_SUPPORT_PROMPT="1")
    return subprocess.run([sys.executable, "-m", "qavoid", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=300)


def test_train_under_the_papers_reward_ends_by_saying_why_the_car_rocks_and_what_to_add(tmp_path):
    result = run("train", "--agent", "qtable", "--sensors", 5, "--iterations", 4_000, "--out", tmp_path / "q.npz")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert re.search(r"for 4,000 iterations in \d+ s:", lines[0]), lines[0]
    assert lines[-1].startswith("note: the car does not drive yet") and "reversing" in lines[-1]
    assert "add --reward progress" in lines[-1] and "rocking" in lines[-1]
    # progress lines come by themselves from 20,000 iterations (or with --progress), not on this run
    assert not [line for line in result.stderr.splitlines() if line.startswith("[train]")], result.stderr
    # the check line it explains: a car that rocks (the greedy check's numbers, by the thresholds)
    net, reverse = re.search(r"net (-?[\d.]+) km per 1,000 steps, reversing (\d+)%", lines[1]).groups()
    assert not _drives(float(net), int(reverse) / 100)


def test_train_prints_elapsed_time_and_an_eta_on_its_progress_lines(tmp_path):
    result = run("train", "--agent", "qtable", "--sensors", 3, "--iterations", 2_000, "--progress",
                 "--out", tmp_path / "q.npz")
    assert result.returncode == 0, result.stderr
    progress = [line for line in result.stderr.splitlines() if line.startswith("[train]")]
    assert progress, result.stderr
    assert all(re.search(r"elapsed \d+ (s|min)", line) and re.search(r"ETA \d+ (s|min)", line) for line in progress)
    assert re.search(r"2,000/2,000 it .* ETA 0 s", progress[-1]), progress[-1]  # the last: nothing left


def test_train_takes_progress_or_no_progress_not_both(tmp_path):
    result = run("train", "--agent", "qtable", "--iterations", 10, "--progress", "--no-progress",
                 "--out", tmp_path / "q.npz")
    assert result.returncode == 2 and "not allowed with argument --progress" in result.stderr, result.stderr
    assert not (tmp_path / "q.npz").exists()


def test_a_car_that_drives_gets_no_note_and_one_that_rocks_under_progress_is_told_to_train_longer():
    assert _drives(1.0, 0.0) and _drives(0.6, 0.1)
    assert not _drives(0.01, 0.5) and not _drives(1.0, 0.45) and not _drives(0.1, 0.0)
    line = _why_not_driving("progress", 0.05, 0.48)
    assert "train longer" in line and "--reward progress" not in line and "0.05 km net" in line


def test_train_help_shows_the_reward_scale_train_uses(tmp_path):
    helptext = re.sub(r"\s+", " ", run("train", "--help").stdout)
    default = float(re.search(r"--reward-scale FLOAT .*?\(default: ([\d.]+)\)", helptext).group(1))
    result = run("train", "--agent", "mlpq", "--sensors", 3, "--iterations", 200, "--hidden", 8,
                 "--out", tmp_path / "m.npz")
    assert result.returncode == 0, result.stderr
    from qavoid.mlpq import MLPQ

    assert MLPQ.load(tmp_path / "m.npz").config.reward_scale == default == 0.01


def test_a_report_prints_net_km_and_reversing_beside_the_odometer_and_what_each_is():
    # 1,000 steps, 400 of them backwards: 1 km on the odometer, 0.6 - 0.4 = 0.2 km net; 2 crashes
    report = Report(steps=1_000, tp=998, fp=1, fn=1, distance_km=1.0, reverse_steps=400, cells_visited=7)
    text = str(report)
    assert "net forward 0.200 km (metres forwards minus metres backwards)" in text
    assert "reversing on 40.0% of the steps" in text and "7 cells of 10 m x 10 m entered" in text
    assert "crashes 2 in an odometer of 1.000 km (every metre driven, forwards or backwards)" in text
    assert "2.000 per km, one every 0.500 km" in text


def test_a_report_without_a_crash_says_no_crash_once():
    text = str(Report(steps=500, tp=500, fp=0, fn=0, distance_km=0.5))
    last = text.splitlines()[-1]
    assert last.endswith(": no crash") and "inf" not in text and "between crashes no crash" not in text


def test_eval_prints_the_report_lines(tmp_path):
    model = tmp_path / "q.npz"
    assert run("train", "--agent", "qtable", "--sensors", 3, "--iterations", 500, "--out", model).returncode == 0
    out = run("eval", model, "--steps", 300).stdout
    assert "net forward" in out and "odometer" in out and np.isfinite(float(re.search(r"odometer of ([\d.]+) km", out).group(1)))
