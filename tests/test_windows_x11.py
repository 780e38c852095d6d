"""``qavoid play`` and ``qavoid watch`` in real windows on a virtual X display, driven by real keys.

Xvfb gives an X server with no screen; the apps run with ``SDL_VIDEODRIVER=x11`` on it;
xdotool types keys through the X server's XTEST extension (what a keyboard does, not events
posted inside the program); ImageMagick's ``import`` photographs the screen; ``xwininfo``
finds the window. ``.ci/run`` installs them with apt-get when they are missing; without them
these tests skip and say which tool is missing.
"""
import io
import os
import re
import select
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from qavoid.world import Action, World

TOOLS = {"Xvfb": "xvfb", "xdotool": "xdotool", "import": "imagemagick", "xwininfo": "x11-utils"}
HUD_BOX = (slice(0, 70), slice(0, 300))  # the HUD's top-left box in the window (rows, columns)


@pytest.fixture
def display():
    """A fresh Xvfb display (":N"), killed afterwards."""
    for tool, package in TOOLS.items():
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} is not installed (Debian package {package}; .ci/run installs it with apt-get)")
    read_fd, write_fd = os.pipe()
    # -noreset: by default an X server resets when its last client leaves, and a client that
    # connects during the reset is refused (SDL then says "x11 not available"): here the
    # readiness probe below is such a last client, and the app connects right after it
    server = subprocess.Popen(["Xvfb", "-displayfd", str(write_fd), "-screen", "0", "1024x768x24", "-nolisten", "tcp",
                               "-noreset"], pass_fds=(write_fd,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write_fd)
    try:
        ready, _, _ = select.select([read_fd], [], [], 20)
        assert ready, "Xvfb did not start within 20 s"
        number = os.read(read_fd, 64).decode().strip()  # Xvfb writes its display number when ready
        assert number.isdigit(), f"Xvfb wrote {number!r} instead of a display number"
        deadline = time.monotonic() + 20
        # a client that gets an answer from the server: it now takes connections
        while subprocess.run(["xwininfo", "-display", f":{number}", "-root"], capture_output=True).returncode:
            assert time.monotonic() < deadline, f"Xvfb on :{number} takes no connections after 20 s"
            time.sleep(0.1)
        yield f":{number}"
    finally:
        os.close(read_fd)
        server.terminate()  # SIGTERM: Xvfb removes its lock file and socket on the way out
        try:
            server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait(timeout=10)


class App:
    """A ``qavoid`` command running in a window on ``display``: keys in, screenshots out."""

    def __init__(self, display, args, title, timeout_s=60):
        self.display = display
        self.env = dict(os.environ, DISPLAY=display, SDL_VIDEODRIVER="x11")
        self.env.pop("WAYLAND_DISPLAY", None)
        self.proc = subprocess.Popen([sys.executable, "-m", "qavoid", *args], env=self.env, text=True,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        deadline = time.monotonic() + timeout_s
        while True:
            info = subprocess.run(["xwininfo", "-display", display, "-name", title], capture_output=True, text=True)
            if info.returncode == 0:
                break
            if self.proc.poll() is not None:
                raise AssertionError(f"qavoid {args[0]} exited with {self.proc.returncode} before its window "
                                     f"showed: {self.proc.stderr.read()}")
            assert time.monotonic() < deadline, f"no window {title!r} after {timeout_s} s"
            time.sleep(0.2)
        field = lambda name: int(re.search(rf"{name}:\s+(-?\d+)", info.stdout).group(1))  # noqa: E731
        self.x, self.y = field("Absolute upper-left X"), field("Absolute upper-left Y")
        self.w, self.h = field("Width"), field("Height")
        window_id = re.search(r"Window id: (0x[0-9a-f]+)", info.stdout).group(1)
        self.xdotool("windowfocus", window_id)
        self.wait_until(lambda shot: len(np.unique(shot.reshape(-1, 3), axis=0)) > 4, "the first frame")

    def xdotool(self, *args):
        subprocess.run(["xdotool", *args], env=self.env, check=True, timeout=20)

    def keys(self, *names):
        """Press and release keys, 50 ms apart."""
        self.xdotool("key", "--delay", "50", *names)

    def hold(self, name, seconds):
        self.xdotool("keydown", name)
        time.sleep(seconds)
        self.xdotool("keyup", name)

    def shot(self):
        """A screenshot of the window: (h, w, 3) uint8, taken from the X server."""
        from PIL import Image

        png = subprocess.run(["import", "-display", self.display, "-window", "root", "png:-"],
                             capture_output=True, check=True, timeout=20).stdout
        screen = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
        return screen[self.y:self.y + self.h, self.x:self.x + self.w]

    def wait_until(self, condition, what, timeout_s=20):
        """Screenshots until ``condition(shot)`` holds (the app may lag on a busy machine); the last one."""
        deadline = time.monotonic() + timeout_s
        while True:
            shot = self.shot()
            if condition(shot):
                return shot
            assert time.monotonic() < deadline, f"the window never showed {what}"
            time.sleep(0.2)

    def quit(self):
        """Esc; returns (exit status, stdout, stderr)."""
        self.keys("Escape")
        out, err = self.proc.communicate(timeout=60)
        return self.proc.returncode, out, err

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate(timeout=10)


def car_centroid(shot):
    """(row, column) of the blue car's pixels, CAR = (30, 80, 230)."""
    blue = np.all(np.abs(shot.astype(int) - (30, 80, 230)) < 12, axis=2)
    blue[:, 480:] = False  # watch's panel uses the same blue for the chosen action
    assert blue.sum() > 50, "no car in the window"
    return np.argwhere(blue).mean(axis=0)


def test_play_drives_with_arrow_keys_in_a_real_window_and_records_every_step(display, tmp_path):
    gif = tmp_path / "drive.gif"
    app = App(display, ["play", "--layout", "test", "--sensors", "5", "--seed", "3", "--record", str(gif)],
              "qavoid play - test")
    try:
        start = app.shot()
        app.keys("Up", "Up", "Up")  # three taps: three steps forward, 3 m = 24 px at 8 px/m
        moved = app.wait_until(lambda s: np.any(s[HUD_BOX] != start[HUD_BOX]), "a new HUD after Up")
        time.sleep(0.5)
        moved = app.shot()
        shift = np.hypot(*(car_centroid(moved) - car_centroid(start)))
        assert 16 < shift < 32, f"3 steps moved the car {shift:.1f} px, expected about 24"
        app.hold("Down", 0.45)  # held: one step at once, then one every 0.1 s
        time.sleep(0.5)
        assert np.any(app.shot()[HUD_BOX] != moved[HUD_BOX])
        status, out, err = app.quit()
    finally:
        app.kill()
    assert status == 0, err
    steps = int(re.search(r"qavoid play: (\d+) steps", out).group(1))
    assert steps >= 5
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == steps + 1  # the start and one frame per step


def test_play_r_restarts_the_counts_and_a_progress_reward_run_records_every_frame(display, tmp_path):
    gif = tmp_path / "restart.gif"
    app = App(display, ["play", "--seed", "3", "--reward", "progress", "--record", str(gif)], "qavoid play - test")
    try:
        app.keys("Up", "Up", "Up", "r", "Up", "Up")  # 3 steps, a restart, 2 steps of the new episode
        status, out, err = app.quit()
    finally:
        app.kill()
    assert status == 0, err
    # R sets the counts back to 0: the summary counts only the 2 steps after it
    assert "qavoid play: 2 steps, 0 crashes, ended in episode 1" in out, out
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == 1 + 3 + 1 + 2  # start, 3 steps, the restart, 2 steps


def test_watch_shows_the_agent_q_values_pauses_and_single_steps(display, tmp_path):
    from qavoid.qtable import QTable

    agent = QTable.for_world(World(sensors=3))
    agent.q[:, Action.FORWARD] = 2.0  # a table that always prefers FORWARD, then LEFT
    agent.q[:, Action.LEFT] = 1.0
    model = tmp_path / "forward.npz"
    agent.save(model)
    app = App(display, ["watch", str(model), "--speed", "5"], "qavoid watch - test")
    try:
        assert app.w == 480 + 250  # the town's view and the Q-value panel
        app.keys("space")
        time.sleep(1.0)
        paused = app.shot()
        time.sleep(1.0)
        assert np.array_equal(app.shot(), paused), "the window changed while paused"
        # the chosen action's bar is the car's blue, in FORWARD's row of the panel (rows 108-122)
        panel = paused[:, 480:]
        chosen = np.all(np.abs(panel.astype(int) - (30, 80, 230)) < 12, axis=2)
        assert chosen[108:122].sum() > 100 and chosen[160:174].sum() == 0
        app.keys("plus")  # the status line at the panel's foot: "PAUSED at 5 steps/s" -> "... 10 ..."
        status_rows = (slice(paused.shape[0] - 60, None), slice(480, None))
        faster = app.wait_until(lambda s: np.any(s[status_rows] != paused[status_rows]), "a new speed after +")
        town = np.ones(faster.shape[:2], bool)
        town[:, 480:] = False
        assert np.array_equal(faster[town], paused[town]), "+ moved the car while paused"
        paused = faster
        app.keys("n")
        stepped = app.wait_until(lambda s: np.any(s[HUD_BOX] != paused[HUD_BOX]), "a step after N")
        town = np.ones(stepped.shape[:2], bool)
        town[HUD_BOX], town[:, 480:] = False, False
        assert np.any(stepped[town] != paused[town]), "N did not move the car"
        status, out, err = app.quit()
    finally:
        app.kill()
    assert status == 0, err
    assert re.search(r"qavoid watch: \d+ steps", out)


def test_a_window_without_a_display_is_a_one_line_error():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER")}
    for args in (["render", "--policy", "random", "--window", "--steps", "2"], ["play"]):
        run = subprocess.run([sys.executable, "-m", "qavoid", *args], env=env, capture_output=True, text=True,
                             timeout=120)
        assert run.returncode == 1
        assert run.stderr.count("\n") == 1 and "no display" in run.stderr, run.stderr


def _without_display(**extra):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER")}
    env["XDG_RUNTIME_DIR"] = env.get("XDG_RUNTIME_DIR", "/nonexistent-runtime-dir")
    return dict(env, **extra)


WINDOW_COMMANDS = (["play"], ["watch", "no-such-model.npz"], ["render", "--policy", "random", "--window", "--steps", "2"])


@pytest.mark.parametrize("setting", [{"DISPLAY": ":97"}, {"WAYLAND_DISPLAY": "wayland-97"},
                                     {"DISPLAY": ":97", "WAYLAND_DISPLAY": "wayland-97"},
                                     {"SDL_VIDEODRIVER": "dummy"}, {"SDL_VIDEODRIVER": "offscreen"},
                                     {"SDL_VIDEODRIVER": "x11", "DISPLAY": ":97"}],
                         ids=lambda s: ",".join(f"{k}={v}" for k, v in s.items()))
@pytest.mark.parametrize("args", WINDOW_COMMANDS, ids=lambda a: a[0])
def test_a_display_that_shows_nothing_is_a_one_line_error_in_under_10_s(setting, args):
    # no X server on :97 and no Wayland socket: SDL would fall back to drawing off-screen, and
    # play would wait for keys for ever; the dummy and offscreen drivers show nothing either
    start = time.monotonic()
    run = subprocess.run([sys.executable, "-m", "qavoid", *args], env=_without_display(**setting),
                         capture_output=True, text=True, timeout=60)
    seconds = time.monotonic() - start
    assert run.returncode == 1, (run.returncode, run.stdout, run.stderr)
    assert run.stderr.count("\n") == 1 and "needs a display" in run.stderr, run.stderr
    named = [f"{k}={v}" for k, v in setting.items()]
    assert all(n in run.stderr for n in named), (named, run.stderr)  # says what was tried
    assert seconds < 10, f"took {seconds:.1f} s to refuse"


def test_a_window_opens_on_a_real_display_when_sdl_picks_the_driver_itself(display):
    # no SDL_VIDEODRIVER: SDL chooses x11 for the Xvfb display, and the refusal above stays out of the way
    env = {k: v for k, v in os.environ.items() if k not in ("WAYLAND_DISPLAY", "SDL_VIDEODRIVER")}
    run = subprocess.run([sys.executable, "-m", "qavoid", "render", "--policy", "random", "--window", "--steps", "3"],
                         env=dict(env, DISPLAY=display), capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
