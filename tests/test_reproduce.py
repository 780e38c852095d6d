"""The reproduction pipeline: the grid, the cache, the summaries and every artefact written."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from qavoid import figures
from qavoid import report
from qavoid import reproduce as rp


# ---- the grid and its cache keys ----------------------------------------------------------------

def test_default_grid_is_table_1():
    config = rp.ReproduceConfig()
    assert (config.iterations, config.eval_steps, config.hidden) == (100_000, 17_492, (256,))
    runs = [r for r in config.runs() if r.reward == "paper" and not r.is_baseline]
    # Q-table: 3 sensor counts x 3 seeds; MLP: 3 sensors x 3 batch sizes x 2 buffers x 3 seeds
    assert len(runs) == 3 * 3 + 3 * 3 * 2 * 3
    mlp = {(r.sensors, r.batch_size, r.buffer_size) for r in runs if r.agent == "mlpq"}
    assert mlp == {(s, b, m) for s in (3, 5, 7) for b in (40, 100, 400) for m in (10_000, 50_000)}
    assert {r.seed for r in runs} == {0, 1, 2}
    assert all(r.test_layout == "test" and r.eval_seed == 1 for r in runs)


def test_drive_study_is_table_2s_cells_under_progress_plus_one_run_per_baseline_and_sensors():
    runs = rp.ReproduceConfig().runs()
    drive = [r for r in runs if r.reward == "progress"]
    assert {(r.agent, r.sensors, r.seed, r.batch_size, r.buffer_size) for r in drive} == {
        (a, s, seed, b, m) for s in (3, 5, 7) for seed in (0, 1, 2)
        for a, b, m in (("qtable", None, None), ("mlpq", 100, 50_000))}
    baselines = [r for r in runs if r.is_baseline]
    assert sorted((r.agent, r.sensors) for r in baselines) == sorted(
        (a, s) for a in ("lane-keeper", "reflex", "rocking") for s in (3, 5, 7))
    assert all(r.iterations == 0 for r in baselines)
    # a grid trained under progress already holds the study's cells: only the baselines are added
    assert not [r for r in rp.ReproduceConfig(reward="progress").runs() if r.reward == "paper" and not r.is_baseline]
    off = rp.ReproduceConfig(drive_study=False).runs()
    assert len(off) == 63 and all(r.reward == "paper" and not r.is_baseline for r in off)


def test_reward_is_set_with_its_own_field_not_as_a_world_option():
    with pytest.raises(ValueError, match="not as a world option"):
        rp.ReproduceConfig(world_options=("reward=progress",))
    with pytest.raises(ValueError, match="reward must be one of"):
        rp.ReproduceConfig(reward="speed")


def test_quick_grid_is_small():
    runs = [r for r in rp.ReproduceConfig.quick().runs() if not r.is_baseline]
    assert len(runs) <= 12 and all(r.iterations <= 5_000 for r in runs)


def test_cache_key_is_stable_and_changes_with_any_setting(monkeypatch):
    spec = rp.RunSpec(agent="mlpq", sensors=7, seed=0, iterations=100, hidden=(256,), batch_size=100,
                      buffer_size=50_000)
    same = rp.RunSpec(agent="mlpq", sensors=7, seed=0, iterations=100, hidden=(256,), batch_size=100,
                      buffer_size=50_000)
    assert spec.key() == same.key()
    keys = {spec.key(),
            rp.RunSpec(agent="mlpq", sensors=7, seed=1, iterations=100, hidden=(256,), batch_size=100,
                       buffer_size=50_000).key(),
            rp.RunSpec(agent="mlpq", sensors=7, seed=0, iterations=100, hidden=(256,), batch_size=40,
                       buffer_size=50_000).key(),
            rp.RunSpec(agent="qtable", sensors=7, seed=0, iterations=100).key()}
    assert len(keys) == 4
    # a changed World default (here the control step) must invalidate cached runs
    from qavoid.world import DEFAULT_OPTIONS

    before = spec.key()
    monkeypatch.setitem(DEFAULT_OPTIONS, "dt", 0.05)
    assert spec.key() != before


def test_cache_key_includes_the_agents_full_default_hyperparameters():
    settings = rp.RunSpec(agent="mlpq", sensors=3, seed=0, iterations=10, hidden=(256,), batch_size=40,
                          buffer_size=10_000).settings()
    from qavoid.mlpq import MLPQConfig

    expected = MLPQConfig(hidden=(256,), batch_size=40, buffer_size=10_000, reward_scale=0.01, seed=0).to_dict()
    assert settings["agent"] == expected
    q = rp.RunSpec(agent="qtable", sensors=3, seed=0, iterations=10).settings()["agent"]
    assert {"alpha", "gamma", "epsilon", "bins"} <= set(q)


@pytest.mark.parametrize("bad, message", [
    (dict(sensors=(4,)), r"sensors must be chosen from 3, 5, 7, got \(4,\)"),
    (dict(iterations=0), "iterations must be an integer >= 1, got 0"),
    (dict(seeds=True), "seeds must be an integer >= 1, got True"),
    (dict(batch_sizes=()), r"batch_sizes must be a non-empty sequence of integers >= 1, got \(\)"),
    (dict(hidden=(256, 0)), r"hidden\[1\] must be an integer >= 1, got 0"),
    (dict(table2_batch_size=64), "table2_batch_size 64 and table2_buffer_size 50000 must be in"),
    (dict(eval_seed=-1), "eval_seed must be an integer >= 0, got -1"),
    (dict(train_layout="town"), r"train_layout must be one of \('train', 'test', 'random'\), got 'town'"),
    (dict(test_layout=None), "test_layout must be one of"),
    (dict(reward="Paper"), r"reward must be one of \('paper', 'progress'\), got 'Paper'"),
    (dict(drive_study="no"), "drive_study must be True or False, got 'no'"),
    (dict(curve_points=-1), r"curve_points must be an integer in 0\.\.100000, got -1"),
    (dict(iterations=10, curve_points=11), r"curve_points must be an integer in 0\.\.10, got 11"),
    (dict(curve_points=2.5), "curve_points must be an integer in 0..100000, got float 2.5"),
    (dict(world_options=("max_steps=-5",)), "world_options {'max_steps': -5} with reward 'paper': option "
                                             "max_steps must be an integer >= 1, got -5"),
    (dict(world_options=("max_steps=10",), reward="progress"), None),  # the same options, fine
    (dict(world_options=("reward_reverse=0",)), "with reward 'progress' in the drive study "
                                                 r"\(drive_study=False leaves it out\): option reward_reverse"),
    (dict(world_options=("reward_reverse=0",), drive_study=False), None),
])
def test_config_rejects_bad_settings_naming_the_field(bad, message):
    if message is None:
        rp.ReproduceConfig(**bad)
        return
    with pytest.raises(ValueError, match=message):
        rp.ReproduceConfig(**bad)


# ---- the numbers it reports ------------------------------------------------------------------

def test_loss_curve_matches_a_brute_force_loop():
    rng = np.random.default_rng(0)
    loss = rng.random(1003)
    loss[:250] = np.nan  # before learning starts
    loss[rng.random(1003) < 0.2] = np.nan
    got = rp.loss_curve(loss, 100)
    expected = []
    for i in range(0, 1003, 100):
        chunk = [v for v in loss[i:i + 100] if not np.isnan(v)]
        expected.append(sum(chunk) / len(chunk) if chunk else np.nan)
    np.testing.assert_allclose(got, expected)


def test_moving_average_matches_a_brute_force_loop():
    rng = np.random.default_rng(1)
    v = rng.random(60)
    v[:5] = np.nan
    v[rng.random(60) < 0.3] = np.nan
    got = figures.moving_average(v, 7)
    for i in range(60):
        window = [x for x in v[max(0, i - 6):i + 1] if not np.isnan(x)]
        if window:
            assert got[i] == pytest.approx(sum(window) / len(window))
        else:
            assert np.isnan(got[i])


def test_f1_on_steps_flatters_an_agent_that_crashes_every_100_steps():
    # 99 crash-free steps and one crash (half obstacle, half border) per 100: P = R = 99 / 99.5
    assert report.flattering_f1(100) == pytest.approx(99 / 99.5)
    assert report.flattering_f1(100) > 0.994


def _result(agent, sensors, seed, crashes, batch=100, buffer=50_000, steps=1000):
    fp = crashes // 2
    report = {"steps": steps, "tp": steps - crashes, "fp": fp, "fn": crashes - fp, "crashes": crashes,
              "precision": 0.0, "recall": 0.0, "f1": 1 - crashes / steps, "crashes_per_km": crashes / 0.1,
              "reverse_share": 0.0, "net_forward_km": 0.1}
    spec = {"agent": agent, "sensors": sensors, "seed": seed,
            "hidden": [256] if agent == "mlpq" else None,
            "batch_size": batch if agent == "mlpq" else None, "buffer_size": buffer if agent == "mlpq" else None}
    return {"spec": spec, "report": report, "train_s": 1.0, "key": f"{agent}{sensors}{seed}{batch}{buffer}"}


def test_summary_gives_mean_and_sample_std_over_seeds():
    config = rp.ReproduceConfig(seeds=3)
    results = [_result("mlpq", 7, s, c) for s, c in enumerate((4, 8, 12))]
    (row,) = report.summarise(results, config)
    assert row["n"] == 3 and row["seeds"] == [0, 1, 2]
    assert row["crashes_mean"] == pytest.approx(8.0)
    assert row["crashes_std"] == pytest.approx(4.0)   # sqrt(((4-8)^2 + 0 + (12-8)^2) / 2)


def test_checks_against_the_paper_compare_crashes_with_its_counts():
    config = rp.ReproduceConfig(seeds=1, eval_steps=17_492)
    good = [_result("mlpq", s, 0, c) for s, c in ((3, 40), (5, 20), (7, 10))] + \
           [_result("qtable", s, 0, c) for s, c in ((3, 500), (5, 400), (7, 300))]
    checks = report.targets(report.summarise(good, config), config)
    assert checks and all(ok for _, ok in checks)
    bad = [_result("mlpq", 7, 0, 13), _result("qtable", 7, 0, 12)]
    verdicts = dict(report.targets(report.summarise(bad, config), config))
    assert list(verdicts.values()).count(False) == 2  # MLPQ > 12 crashes, and not better than QTable


def test_best_result_has_fewest_crashes_among_runs_that_drive():
    results = [_result("qtable", 7, 0, 3), _result("mlpq", 5, 0, 1), _result("mlpq", 7, 1, 2)]
    assert report.best_result(results)["spec"]["sensors"] == 5
    shuffler = _result("mlpq", 3, 0, 0)
    shuffler["report"]["reverse_share"] = 0.5       # no crash, but it never gets anywhere
    assert report.best_result(results + [shuffler])["spec"]["sensors"] == 5
    assert report.best_result([shuffler]) is shuffler   # nothing drives: fewest crashes overall


# ---- the whole job --------------------------------------------------------------------------

TINY = dict(iterations=1_100, eval_steps=150, gif_steps=20)  # the MLPs learn from 1,000 on: 100 steps


def _reproduce_cli(out):
    env = dict(os.environ, SDL_VIDEODRIVER="dummy", MPLBACKEND="Agg", PYGAME_HIDE_SUPPORT_PROMPT="1")
    args = [sys.executable, "-m", "qavoid", "reproduce", "--quick", "--jobs", "2", "--out", str(out),
            "--iterations", str(TINY["iterations"]), "--eval-steps", str(TINY["eval_steps"]),
            "--gif-steps", str(TINY["gif_steps"])]
    return subprocess.run(args, capture_output=True, text=True, env=env, timeout=300)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    first = _reproduce_cli(out)
    assert first.returncode == 0, first.stderr
    return out, first


def test_reproduce_quick_writes_every_artefact(quick_run):
    out, result = quick_run
    n_runs = len(rp.ReproduceConfig.quick(**TINY).runs())
    report = (out / "report.md").read_text()
    for heading in ("## Table 2", "## The full grid", "## Deviations from the paper", "## Discussion",
                    "## Settings and cost"):
        assert heading in report
    assert "1. **" in report and "17131" in report and "0.9995" in report  # numbered list, paper's numbers
    assert (out / "fig4.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from PIL import Image

    with Image.open(out / "best_agent.gif") as im:
        assert im.format == "GIF" and im.n_frames > 1
    pngs = sorted((out / "frames").glob("frame_*.png"))
    assert len(pngs) >= 5 and all(p.read_bytes()[:4] == b"\x89PNG" for p in pngs)
    data = json.loads((out / "results.json").read_text())
    assert len(data["runs"]) == n_runs and data["stats"]["failed"] == []
    for run in data["runs"]:
        r = run["report"]
        assert r["steps"] == TINY["eval_steps"] and r["tp"] + r["fp"] + r["fn"] == r["steps"]
        if run["model"] is None:  # a baseline policy: evaluated, nothing trained or saved
            assert run["spec"]["agent"] in ("reflex", "lane-keeper", "rocking") and run["spec"]["iterations"] == 0
        else:
            assert (out / "runs" / run["model"]).exists()
    assert "## The drive study" in report and (out / "drive_curves.png").read_bytes()[:4] == b"\x89PNG"
    assert f"{n_runs} runs: 0 skipped" in result.stdout


def test_reproduce_prints_the_summary_and_progress_lines_its_recorded_runs_make(quick_run):
    # what docs/make_quick_output.py relies on to write chapter 5's copy from recorded runs
    from qavoid.report import summary_lines
    from qavoid.results import grid_checks

    out, result = quick_run
    data = json.loads((out / "results.json").read_text())
    config = rp.ReproduceConfig.quick(**TINY)
    _, targets, drive = grid_checks(data["runs"], config)
    assert result.stdout.splitlines() == summary_lines(config, data["stats"], str(out), targets, drive)
    by_label = {run["label"]: run for run in data["runs"]}
    lines = [m for m in map(rp.PROGRESS_LINE.match, result.stderr.splitlines()) if m]
    assert len(lines) == len(data["runs"])
    for m in lines:
        i, n, label, elapsed, eta = m.groups()
        assert m.group(0) == rp.progress_line(int(i), int(n), by_label[label.rstrip()], int(elapsed), int(eta))


def test_reproduce_second_run_skips_cached_runs_and_says_so(quick_run):
    out, _ = quick_run
    n_runs = len(rp.ReproduceConfig.quick(**TINY).runs())
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()}
    again = _reproduce_cli(out)
    assert again.returncode == 0, again.stderr
    assert f"{n_runs} runs: {n_runs} skipped (cached" in again.stdout and f"{n_runs} cached (skipped)" in again.stderr
    assert {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()} == stamps  # nothing retrained


def test_run_grid_retrains_a_run_whose_cache_file_is_corrupt(tmp_path):
    config = rp.ReproduceConfig(iterations=200, seeds=1, sensors=(3,), batch_sizes=(40,), buffer_sizes=(10_000,),
                                table2_batch_size=40, table2_buffer_size=10_000, eval_steps=50, gif_steps=5,
                                drive_study=False)
    lines = []
    results, stats = rp.run_grid(config, str(tmp_path), jobs=1, log=lines.append)
    assert stats["trained"] == 2 and stats["cached"] == 0
    victim = tmp_path / "runs" / f"{config.runs()[0].key()}.json"
    victim.write_text("{not json")
    results, stats = rp.run_grid(config, str(tmp_path), jobs=1, log=lines.append)
    assert (stats["cached"], stats["trained"]) == (1, 1)
    assert json.loads(victim.read_text())["key"] == config.runs()[0].key()


def test_world_options_reach_the_runs_and_their_keys_but_leave_default_keys_alone():
    plain = rp.ReproduceConfig(seeds=1).runs()[0]
    assert "world_options" not in plain.settings()["run"]   # keys of default runs never change
    config = rp.ReproduceConfig(seeds=1, world_options=("reward_reverse=0", "dt=0.05"), drive_study=False)
    assert config.world_options == (("dt", 0.05), ("reward_reverse", 0))
    spec = config.runs()[0]
    assert spec.world_options == config.world_options and spec.key() != plain.key()
    with pytest.raises(ValueError, match="unknown World option"):
        rp.ReproduceConfig(world_options=("warp=9",))
