"""Argument errors of the command line are caught before any training starts, and exit non-zero.

`train --out /tmp` (a folder), `--out /nonexistent/dir/m.npz` (a missing folder), `reproduce
--eval-seed -1` and `render --window` without a display are refused before any work, with one line.
"""
import json
import os
import subprocess
import sys
import time

import pytest

from qavoid import reproduce as rp


def run(*args, env=None):
    env = dict(os.environ, SDL_VIDEODRIVER="dummy", MPLBACKEND="Agg", PYGAME_HIDE_SUPPORT_PROMPT="1") \
        if env is None else env
    start = time.perf_counter()
    result = subprocess.run([sys.executable, "-m", "qavoid", *map(str, args)], capture_output=True, text=True,
                            env=env, timeout=120)
    return result, time.perf_counter() - start


# 10 million iterations would take an hour: an answer within seconds means nothing was trained
@pytest.mark.parametrize("out, message", [
    ("{tmp}", "is a directory"),
    ("{tmp}/nonexistent/dir/m.npz", "does not exist"),
])
def test_train_refuses_an_unwritable_output_before_training(tmp_path, out, message):
    out = out.format(tmp=tmp_path)
    result, seconds = run("train", "--iterations", 10_000_000, "--out", out)
    assert result.returncode == 1 and message in result.stderr, result.stderr
    assert seconds < 30 and not (tmp_path / "nonexistent").exists()


@pytest.mark.parametrize("args", [("reproduce", "--eval-seed", "-1"), ("train", "--seed", "-3", "--out", "m.npz"),
                                  ("eval", "m.npz", "--seed", "x")])
def test_a_negative_or_malformed_seed_is_a_usage_error(args):
    result, _ = run(*args)
    assert result.returncode == 2 and "expected a seed, an integer >= 0" in result.stderr, result.stderr


def test_render_window_without_a_display_fails_before_driving():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER")}
    result, _ = run("render", "--policy", "random", "--window", env=env)
    assert result.returncode == 1, (result.returncode, result.stderr)
    assert "--window needs a display" in result.stderr


def _tiny_grid():
    return rp.ReproduceConfig(iterations=200, seeds=1, sensors=(3,), batch_sizes=(40,), buffer_sizes=(10_000,),
                              table2_batch_size=40, table2_buffer_size=10_000, eval_steps=50, gif_steps=5,
                              drive_study=False, curve_points=0)


@pytest.mark.parametrize("damage", ["corrupt model", "empty record", "record without its model"])
def test_reproduce_retrains_an_unreadable_cache_entry_with_a_warning(tmp_path, damage):
    config = _tiny_grid()
    rp.run_grid(config, str(tmp_path), jobs=1, log=lambda line: None)
    key = config.runs()[1].key()  # the MLP run
    record, model = tmp_path / "runs" / f"{key}.json", tmp_path / "runs" / f"{key}.npz"
    if damage == "corrupt model":
        model.write_bytes(model.read_bytes()[:200])
    elif damage == "empty record":
        record.write_text("{}")
    else:
        model.unlink()
    lines = []
    results, stats = rp.run_grid(config, str(tmp_path), jobs=1, log=lines.append)
    assert (stats["cached"], stats["trained"], stats["failed"]) == (1, 1, [])
    assert json.loads(record.read_text())["key"] == key and len(results) == 2
    if damage != "record without its model":
        assert any(f"warning: cached run {key} is unreadable" in line for line in lines), lines


@pytest.mark.parametrize("kind", ["mlpq", "qtable"])
def test_eval_of_a_nan_model_fails_naming_the_weights(tmp_path, kind):
    # before: a NaN network acted as action 0 and 'qavoid eval' scored it F1 0.9882
    import numpy as np

    from qavoid.mlpq import MLPQ
    from qavoid.qtable import QTable
    from qavoid.world import World

    world = World(sensors=3, seed=0)
    agent = MLPQ.for_world(world, hidden=(8,), seed=0) if kind == "mlpq" else QTable.for_world(world, seed=0)
    weights = agent.online.params[0] if kind == "mlpq" else agent.q
    weights[0, 0] = np.nan
    path = tmp_path / "nan.npz"
    agent.save(path)
    result, _ = run("eval", path, "--steps", 100)
    assert result.returncode == 1 and "F1" not in result.stdout, result.stdout
    [line] = result.stderr.strip().splitlines()
    what = "weights 'online.0'" if kind == "mlpq" else "state['q']"
    assert line == (f"qavoid eval: error: file {str(path)!r}: {what} must be finite, got nan at flat index 0 "
                    "(1 non-finite value(s))"), line


# 10 million iterations x 3 seeds would take days: an answer within seconds means nothing was trained
@pytest.mark.parametrize("args, code, message", [
    (("--reward", "speed"), 2, "argument --reward: invalid choice: 'speed' (choose from 'paper', 'progress')"),
    (("--curve-points", "-1"), 1, "curve_points must be an integer in 0..10000000, got -1"),
    (("--curve-points", "x"), 2, "argument --curve-points: invalid int value: 'x'"),
    (("--drive-study", "maybe"), 2, "argument --drive-study: expected true or false, got 'maybe'"),
    (("--world-option", "reward=progress"), 1, "set the reward with ReproduceConfig.reward (--reward)"),
    (("--world-option", "reward_reverse=0"), 1, "with reward 'progress' in the drive study"),
    (("--world-option", "max_steps=0"), 1, "option max_steps must be an integer >= 1, got 0"),
    (("--train-layout", "town"), 2, "argument --train-layout: invalid choice: 'town'"),
])
def test_reproduce_refuses_bad_drive_study_settings_before_training(tmp_path, args, code, message):
    result, seconds = run("reproduce", "--iterations", 10_000_000, "--out", tmp_path / "r", *args)
    assert result.returncode == code and message in result.stderr, result.stderr
    assert seconds < 30 and not (tmp_path / "r").exists()


@pytest.mark.parametrize("command", [("train", "--out", "m.npz"), ("eval", "m.npz"), ("render", "--policy", "random")])
def test_every_command_refuses_an_unknown_reward_as_a_usage_error(command):
    result, _ = run(*command, "--reward", "speed")
    assert result.returncode == 2 and "argument --reward: invalid choice: 'speed'" in result.stderr, result.stderr


def test_render_refuses_a_png_dir_that_is_a_file_before_driving(tmp_path):
    taken = tmp_path / "frames"
    taken.write_text("not a directory")
    result, seconds = run("render", "--policy", "random", "--steps", 1_000_000, "--png-dir", taken)
    assert result.returncode == 1 and "--png-dir" in result.stderr and "is a file" in result.stderr, result.stderr
    assert seconds < 30 and taken.read_text() == "not a directory"
