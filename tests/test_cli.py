"""The qavoid command line, run as users run it: ``python -m qavoid ...`` in a subprocess."""
import os
import subprocess
import sys

import pytest


def run(*args, cwd=None):
    env = dict(os.environ, SDL_VIDEODRIVER="dummy", MPLBACKEND="Agg", PYGAME_HIDE_SUPPORT_PROMPT="1")
    return subprocess.run([sys.executable, "-m", "qavoid", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=120)


def assert_one_line_error(result, code):
    assert result.returncode == code, (result.returncode, result.stdout, result.stderr)
    assert "Traceback" not in result.stderr and "Traceback" not in result.stdout
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0], result.stderr
    return lines[0]


@pytest.mark.parametrize("command, expect", [
    ((), ["train", "eval", "render", "reproduce"]),
    (("train",), ["--agent", "--sensors", "--layout", "--iterations", "--seed", "--out"]),
    (("eval",), ["model", "--steps", "--layout", "--seed"]),
    (("render",), ["--policy", "--gif", "--png-dir", "--window"]),
    (("reproduce",), ["--quick", "--jobs", "--out", "--seeds", "--iterations", "--batch-sizes"]),
])
def test_help_of_every_command_lists_its_options(command, expect):
    result = run(*command, "--help")
    assert result.returncode == 0, result.stderr
    for word in expect:
        assert word in result.stdout


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """A tiny trained model of each kind, written by ``qavoid train``."""
    d = tmp_path_factory.mktemp("models")
    out = {}
    for agent, sensors in (("qtable", 3), ("mlpq", 5)):
        path = d / f"{agent}.npz"
        result = run("train", "--agent", agent, "--sensors", sensors, "--iterations", 1200, "--seed", 3,
                     "--out", path)
        assert result.returncode == 0, result.stderr
        assert path.exists() and f"saved {path}" in result.stdout
        out[agent] = (path, sensors)
    return out


@pytest.mark.parametrize("agent", ["qtable", "mlpq"])
def test_eval_prints_a_report_whose_counts_add_up_with_the_sensors_from_the_model(models, agent):
    path, sensors = models[agent]
    result = run("eval", path, "--steps", 250)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert f"{agent}, {sensors} sensors" in lines[0]
    header = lines[1].split()
    assert header[:4] == ["steps", "TP", "FP", "FN"]
    steps, tp, fp, fn = (int(v) for v in lines[2].split()[:4])
    assert steps == 250 and tp + fp + fn == 250
    again = run("eval", path, "--steps", 250)
    assert again.stdout == result.stdout  # deterministic for the default test seed


def test_eval_of_a_missing_model_file_is_a_one_line_error(tmp_path):
    line = assert_one_line_error(run("eval", tmp_path / "nope.npz"), 1)
    assert "nope.npz" in line and "does not exist" in line


def test_eval_of_a_corrupt_model_file_is_a_one_line_error(tmp_path, models):
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"this is not a model")
    assert "garbage.npz" in assert_one_line_error(run("eval", garbage), 1)
    cut = tmp_path / "cut.npz"
    data = models["mlpq"][0].read_bytes()
    cut.write_bytes(data[: len(data) // 2])  # a download cut short
    assert "cut.npz" in assert_one_line_error(run("eval", cut), 1)
    import numpy as np

    plain = tmp_path / "plain.npz"
    np.savez(plain, w=np.zeros(3))  # an archive, but no qavoid model
    assert "plain.npz" in assert_one_line_error(run("eval", plain), 1)
    from qavoid.io import save_npz

    other = tmp_path / "history.npz"
    save_npz(other, "history", 1, {"loss": np.zeros(3)}, {})
    assert "'history'" in assert_one_line_error(run("eval", other), 1)


@pytest.mark.parametrize("args", [
    ("train", "--agent", "foo", "--out", "x.npz"),
    ("train", "--sensors", "4", "--out", "x.npz"),
    ("train", "--iterations", "-5", "--out", "x.npz"),
    ("train",),                                  # --out missing
    ("eval",),                                   # model missing
    ("fly",),                                    # no such command
    (),                                          # no command
    ("reproduce", "--jobs", "0"),
])
def test_bad_arguments_exit_2_with_one_line(args, tmp_path):
    assert_one_line_error(run(*args, cwd=tmp_path), 2)


def test_bad_settings_that_pass_parsing_are_one_line_errors(tmp_path):
    line = assert_one_line_error(run("reproduce", "--sensors", "4", "--out", tmp_path / "r"), 1)
    assert "sensors" in line
    assert_one_line_error(run("render", "--policy", "random", "--steps", 3), 1)  # no output chosen


def test_render_random_policy_writes_a_gif_and_png_frames(tmp_path):
    gif, png_dir = tmp_path / "r.gif", tmp_path / "png"
    result = run("render", "--policy", "random", "--steps", 12, "--gif", gif, "--png-dir", png_dir)
    assert result.returncode == 0, result.stderr
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == 13  # the start and one per step
    pngs = sorted(png_dir.glob("frame_*.png"))
    assert len(pngs) == 13 and pngs[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_render_draws_the_hud_and_follow_camera_and_the_reward_only_changes_the_hud(tmp_path):
    import numpy as np

    from qavoid.figures import GIF_PX_PER_M, GIF_VIEW_M

    def frames(*extra):
        out = tmp_path / f"f{len(list(tmp_path.iterdir()))}"
        result = run("render", "--policy", "random", "--steps", 6, "--seed", 4, "--png-dir", out, *extra)
        assert result.returncode == 0, result.stderr
        return [pygame_png(p) for p in sorted(out.glob("frame_*.png"))]

    side = round(GIF_VIEW_M * GIF_PX_PER_M)
    paper, progress = frames("--title", "t"), frames("--title", "t", "--reward", "progress")
    assert len(paper) == 7 and paper[0].shape == (side, side, 3)
    # the same seeded random drive, the same pictures, except the HUD's reward and return
    box = np.zeros((side, side), bool)
    box[:90, :side] = True
    for a, b in zip(paper, progress):
        assert np.array_equal(a[~box], b[~box])
    assert any(np.any(a[box] != b[box]) for a, b in zip(paper[1:], progress[1:]))
    town = frames("--no-follow", "--no-hud")
    assert town[0].shape[0] != side and town[0].shape[1] > 2 * side  # the whole town, 4 px/m
    line = assert_one_line_error(run("render", "--policy", "random", "--gif", tmp_path / "x.gif",
                                     "--title", "t", "--no-hud"), 1)
    assert "--title" in line and "--no-hud" in line


def pygame_png(path):
    from PIL import Image
    import numpy as np

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def test_render_a_trained_model(models, tmp_path):
    path, _ = models["qtable"]
    result = run("render", path, "--steps", 5, "--png-dir", tmp_path / "f")
    assert result.returncode == 0, result.stderr
    assert len(list((tmp_path / "f").glob("*.png"))) == 6


def test_console_script_is_the_same_command_line():
    import pathlib

    script = pathlib.Path(sys.executable).parent / "qavoid"
    if not script.exists():
        pytest.skip("the qavoid console script is not installed next to this interpreter")
    result = subprocess.run([str(script), "eval", "--help"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and "--steps" in result.stdout


def test_render_window_refuses_the_dummy_video_driver_which_shows_nothing():
    # SDL_VIDEODRIVER=dummy draws into nothing: a window there used to run and exit 0 unseen
    line = assert_one_line_error(run("render", "--policy", "random", "--window", "--steps", 3), 1)
    assert "--window needs a display" in line and "SDL_VIDEODRIVER=dummy" in line


def test_train_exposes_every_mlpq_config_field_as_an_option(tmp_path):
    path = tmp_path / "m.npz"
    result = run("train", "--agent", "mlpq", "--sensors", 3, "--iterations", 200, "--lr", "0.01",
                 "--double-dqn", "false", "--loss", "l1", "--out", path)
    assert result.returncode == 0, result.stderr
    from qavoid.mlpq import MLPQ

    config = MLPQ.load(path).config
    assert (config.lr, config.double_dqn, config.loss) == (0.01, False, "l1")
    line = assert_one_line_error(run("train", "--agent", "qtable", "--lr", "0.1", "--out", tmp_path / "q.npz"), 1)
    assert "--lr" in line
