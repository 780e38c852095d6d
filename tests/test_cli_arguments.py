"""Argument errors of the command line are caught before any training starts, and exit non-zero.

Issue 11, finding 5: before, `train --out /tmp` failed only after training, `--out
/nonexistent/dir/m.npz` created the directories, `reproduce --eval-seed -1` failed after
training every run and `render --window` without a display exited 0.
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
                              table2_batch_size=40, table2_buffer_size=10_000, eval_steps=50, gif_steps=5)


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
