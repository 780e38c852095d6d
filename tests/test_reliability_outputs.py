"""Outputs written whole: atomic files and frame folders, concurrent runs into one folder, recordings.

Every file the CLI and ``reproduce`` write goes through a temporary file (or folder) beside it
and ``os.replace``: a writer killed with SIGKILL at any moment leaves the old file or the new
one, whole; several processes writing one folder at once never fail and never mix their files.
``--record`` is checked before a window opens, and Ctrl-C writes what was recorded.
"""
import json
import os
import pathlib
import random
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from qavoid import reproduce as rp
from qavoid.io import atomic_directory, atomic_path

ROOT = pathlib.Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "SDL_VIDEODRIVER": "dummy", "MPLBACKEND": "Agg",
       "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
TIMEOUT_S = 120  # a bound on every subprocess, for a busy 2-core machine


def leftovers(folder):
    """Temporary files or folders left in ``folder`` (or below it)."""
    return [str(p) for p in pathlib.Path(folder).rglob("*") if ".tmp" in p.name]


def gif_frames(path):
    from PIL import Image

    with Image.open(path) as im:
        n = im.n_frames
        im.seek(n - 1)
        im.load()  # the last frame decodes: the file is whole
    return n


# ---- atomic files ------------------------------------------------------------------------
def test_an_exception_while_writing_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "fig.png"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_path(path) as tmp:
            assert tmp.endswith(".png") and os.path.dirname(tmp) == str(tmp_path)  # same folder, same format
            pathlib.Path(tmp).write_bytes(b"half")
            raise RuntimeError("killed mid-write")
    assert path.read_bytes() == b"old" and os.listdir(tmp_path) == ["fig.png"]


def test_a_temporary_file_of_a_killed_writer_is_removed_by_the_next_write(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".best.gif.{int(dead.stdout)}.abc123.tmp.gif"
    stale.write_bytes(b"half a gif")
    with atomic_path(tmp_path / "best.gif") as tmp:
        pathlib.Path(tmp).write_bytes(b"GIF89a")
    assert sorted(os.listdir(tmp_path)) == ["best.gif"]


WRITER = textwrap.dedent("""
    import sys, numpy as np
    from qavoid.figures import write_frames
    from qavoid.io import atomic_path
    from qavoid.render import save_gif
    path, folder, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
    rng = np.random.default_rng()
    while True:   # a writer that never stops, to be killed at a random moment
        frames = [rng.integers(0, 255, (64, 64, 3), dtype=np.uint8) for _ in range(n)]
        with atomic_path(path) as tmp:
            save_gif(frames, tmp)
        write_frames(frames[:4], folder)
        print("wrote", flush=True)
""")


def test_a_writer_killed_at_random_moments_always_leaves_a_whole_gif_and_a_whole_frame_folder(tmp_path):
    gif, folder = tmp_path / "best_agent.gif", tmp_path / "frames"
    rng = random.Random(0)
    for kill in range(4):
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(gif), str(folder), "20"], env=ENV,
                                stdout=subprocess.PIPE, text=True)
        try:
            assert proc.stdout.readline().strip() == "wrote"  # one whole pass: both exist from now on
            time.sleep(rng.uniform(0.0, 1.0))  # then killed inside some later write
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=TIMEOUT_S)
            proc.stdout.close()
        assert gif_frames(gif) == 20
        assert sorted(os.listdir(folder)) == [f"frame_{i:04d}.png" for i in range(4)]


SWAPPER = textwrap.dedent("""
    import sys, numpy as np
    from qavoid.figures import write_frames
    folder, colour = sys.argv[1], int(sys.argv[2])
    for _ in range(15):   # the same names each time, in this writer's own colour
        write_frames([np.full((8, 8, 3), colour, np.uint8)] * 6, folder)
""")


def test_processes_writing_one_frame_folder_at_once_never_fail_and_never_mix_their_frames(tmp_path):
    from PIL import Image

    folder = tmp_path / "frames"
    procs = [subprocess.Popen([sys.executable, "-c", SWAPPER, str(folder), str(colour)], env=ENV,
                              stderr=subprocess.PIPE, text=True) for colour in (10, 100, 200, 250)]
    for proc in procs:
        _, err = proc.communicate(timeout=TIMEOUT_S)
        assert proc.returncode == 0, err
    names = sorted(os.listdir(folder))
    assert names == [f"frame_{i:04d}.png" for i in range(6)]
    colours = {int(np.asarray(Image.open(folder / name))[0, 0, 0]) for name in names}
    assert len(colours) == 1 and colours <= {10, 100, 200, 250}  # one writer's set, whole
    assert leftovers(tmp_path) == []


# ---- reproduce: several runs into one --out ------------------------------------------------
CONFIG = rp.ReproduceConfig(iterations=200, seeds=1, sensors=(3,), batch_sizes=(40,), buffer_sizes=(10_000,),
                            table2_batch_size=40, table2_buffer_size=10_000, eval_steps=50, gif_steps=12,
                            drive_study=False, curve_points=0)


def test_concurrent_reproduce_runs_into_one_out_folder_all_succeed_and_leave_one_whole_set(tmp_path):
    out = tmp_path / "out"
    rp.run_grid(CONFIG, str(out), jobs=1, log=lambda line: None)  # the cache: the runs need no training
    code = textwrap.dedent(f"""
        import qavoid.reproduce as rp
        config = rp.ReproduceConfig(iterations=200, seeds=1, sensors=(3,), batch_sizes=(40,), buffer_sizes=(10_000,),
                                    table2_batch_size=40, table2_buffer_size=10_000, eval_steps=50, gif_steps=12,
                                    drive_study=False, curve_points=0)
        rp.reproduce(config, {str(out)!r}, jobs=1, log=lambda line: None)
    """)
    procs = [subprocess.Popen([sys.executable, "-c", code], env=ENV, stderr=subprocess.PIPE, text=True)
             for _ in range(3)]
    for proc in procs:
        _, err = proc.communicate(timeout=TIMEOUT_S * 2)
        assert proc.returncode == 0, err
    frames = sorted(os.listdir(out / "frames"))
    assert len(frames) == 10 and all(name.startswith("frame_") and name.endswith(".png") for name in frames)
    assert gif_frames(out / "best_agent.gif") == CONFIG.gif_steps + 1
    report = (out / "report.md").read_text()
    for name in frames:
        assert f"frames/{name}" in report  # the report shows the frames that are there
    json.loads((out / "results.json").read_text())
    assert leftovers(out) == []


# ---- recordings ----------------------------------------------------------------------------
def run_cli(args, timeout=TIMEOUT_S, cwd=None):
    return subprocess.run([sys.executable, "-m", "qavoid", *args], env=ENV, capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)


@pytest.mark.parametrize("record,says", [("rec.txt", "must end in one of ['.gif', '.png']"),
                                         ("rec", "got 'no extension'"),
                                         ("missing_dir/rec.gif", "does not exist (create it first)"),
                                         (".", "is a directory")])
def test_play_refuses_a_record_path_it_could_not_write_before_the_window_opens(tmp_path, record, says):
    # with SDL's dummy driver a window that opened would wait for keys forever: the timeout
    # would fail the test
    done = run_cli(["play", "--record", record], timeout=60, cwd=tmp_path)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 1 and len(lines) == 1, done.stderr
    assert lines[0].startswith("qavoid play: error: --record") and says in lines[0]
    assert os.listdir(tmp_path) == []


def test_watch_refuses_a_bad_record_path_before_the_window_opens(tmp_path):
    from qavoid.qtable import QTable
    from qavoid.world import World

    QTable.for_world(World(sensors=3, seed=0), seed=0).save(tmp_path / "q.npz")
    done = run_cli(["watch", str(tmp_path / "q.npz"), "--record", str(tmp_path / "rec.mp4")], timeout=60)
    assert done.returncode == 1 and "--record" in done.stderr and "'.mp4'" in done.stderr, done.stderr


def test_the_library_play_checks_the_record_path_before_opening_a_window(tmp_path):
    from qavoid.play import play, watch
    from qavoid.world import World

    with pytest.raises(ValueError, match=r"record '.*rec\.txt' must end in one of"):
        play(World(sensors=3, seed=0), record=str(tmp_path / "rec.txt"))
    with pytest.raises(ValueError, match=r"record '.*rec' must end in one of"):
        watch(None, World(sensors=3, seed=0), record=str(tmp_path / "rec"))


def test_render_refuses_a_gif_path_that_is_not_a_gif_before_rendering(tmp_path):
    done = run_cli(["render", "--policy", "random", "--gif", str(tmp_path / "x.txt"), "--steps", "5"], timeout=60)
    assert done.returncode == 1 and "--gif" in done.stderr and "must end in .gif" in done.stderr, done.stderr
    assert os.listdir(tmp_path) == []


CTRL_C = textwrap.dedent("""
    import pathlib, sys
    import pygame
    from qavoid import cli, display, play
    # the windows refuse SDL's dummy driver (a person would see nothing); this test drives the
    # recording with no person watching, so it lets the window open on the dummy driver
    display.init_display = play.init_display = lambda pg, screen=False: pg.display.init()
    marker = pathlib.Path(sys.argv[1])
    get = pygame.event.get
    def watched_get(*args, **kwargs):   # the drive loop is waiting for keys: say so, once
        if not marker.exists():
            marker.write_text("waiting")
        return get(*args, **kwargs)
    pygame.event.get = watched_get
    sys.exit(cli.main(sys.argv[2:]))
""")


@pytest.mark.parametrize("command", ["play", "watch"])
def test_ctrl_c_while_recording_writes_what_was_recorded(tmp_path, command):
    gif, marker = tmp_path / "x.gif", tmp_path / "waiting"
    args = ["play"]
    if command == "watch":
        from qavoid.qtable import QTable
        from qavoid.world import World

        QTable.for_world(World(sensors=7, seed=0), seed=0).save(tmp_path / "q.npz")
        args = ["watch", str(tmp_path / "q.npz")]
    proc = subprocess.Popen([sys.executable, "-c", CTRL_C, str(marker), *args, "--record", str(gif)], env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + TIMEOUT_S
        while not marker.exists():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the drive loop never started"
            time.sleep(0.05)
        time.sleep(0.5 if command == "play" else 1.0)  # watch drives at 10 steps/s meanwhile
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    n = gif_frames(gif)
    assert n >= 1 and f"interrupted; wrote {gif} ({n} frames)" in err, err
    if command == "watch":
        assert n > 2  # the agent drove while the test waited
    assert leftovers(tmp_path) == []
