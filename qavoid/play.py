"""Drive the World yourself (``qavoid play``), or watch a trained agent drive it (``qavoid watch``).

Both open a pygame window on the town with a follow camera and the heads-up display of
:mod:`qavoid.render` (step, action, reward, return, crashes, the readings in metres).

``play``: the arrow keys are the four actions (Up FORWARD, Down REVERSE, Left LEFT, Right
RIGHT). The World's car never stands still (the paper's car always drives at 10 m/s), so
here time stands still instead: with no key held nothing happens; a key press makes one
step at once, and a held key one more every 0.1 s (the World's ``dt``: real time). After a
crash the crash stays on screen, and the next arrow key starts a new episode.

``watch``: the agent drives at 10 steps/s; beside the town, its Q-values for the four
actions as bars, the action it chooses highlighted (for a Q-table, the row of the state it
reads, with the state's number and distance bins). Space pauses; while paused, N or Right
makes one step; + and - change the speed.

Both: R restarts (a new episode, the counts back to 0), Esc (or closing the window) quits
with status 0, ``record`` writes every step's frame to a GIF at 10 frames/s.
"""
import os
import time

import numpy as np

from qavoid.actions import Action
from qavoid.io import atomic_path
from qavoid.render import Hud, Renderer, import_pygame, init_display, save_gif, surface_to_array

STEP_S = 0.1                       # one step per 0.1 s of held key: the World's dt, real time
SPEEDS = (1, 2, 5, 10, 20, 50)     # watch: steps per second that + and - choose from
WATCH_SPEED = 10
PANEL_W = 250                      # watch: width in pixels of the Q-value panel
VIEW_M, PX_PER_M = 60.0, 8.0       # the window's camera: 60 m around the car, 480 x 480 px
BAR = (120, 150, 200)
BAR_CHOSEN = (30, 80, 230)         # the car's blue: the action the car is about to take
PANEL_BG = (240, 240, 240)


class _Session:
    """A World, its window and HUD, the drive loop's state and the recorded frames."""

    def __init__(self, world, seed, title, panel_w, record, view_m, px_per_m, window=True):
        pg = self.pg = import_pygame()
        self.world = world
        self.renderer = Renderer(world.layout, px_per_m, view_m=view_m)
        w, h = self.renderer.size
        self.window = window
        if window:
            init_display(pg, screen=True)  # a person drives or watches: a headless driver would hang
            self.screen = pg.display.set_mode((w + panel_w, h))
            pg.display.set_caption(title)
        else:  # off-screen: the same pictures, for GIFs and the docs
            self.screen = pg.Surface((w + panel_w, h))
        self.record = record
        self.frames = []
        self.hud = Hud()
        self.restart(seed)

    def restart(self, seed=None):
        """A new episode and a fresh HUD, its title kept (R)."""
        self.hud = Hud(title=self.hud.title)
        self._reset(seed)

    def new_episode(self):
        """The next episode after a crash or truncation; the HUD counts on."""
        self.hud.new_episode()
        self._reset()

    def _reset(self, seed=None):
        self.obs, info = self.world.reset(seed=seed)
        self.distances = info["distances"]
        self.done = False
        self.renderer.camera = None  # the camera jumps to the new start

    def step(self, action):
        """One World step; returns the collision's name (None if none). Sets ``done`` at an episode's end."""
        self.obs, reward, terminated, truncated, info = self.world.step(action)
        self.distances = info["distances"]
        self.hud.record(action, reward, terminated)
        self.done = terminated or truncated
        return info["collision"]

    def show(self, draw_panel=None, keep=True):
        """Draw the town, the HUD and (watch) the panel into the window; with ``keep``, record the frame."""
        w = self.world
        view = self.renderer.draw_surface(np.array([w.pose]), w.sensor_angles, self.distances[None, :],
                                          w.car_length, w.car_width, self.hud, **w.mover_drawing())
        self.screen.blit(view, (0, 0))
        if draw_panel is not None:
            draw_panel(self.screen, view.get_width())
        if self.window:
            self.pg.display.flip()
        if self.record and keep:
            self.frames.append(surface_to_array(self.pg, self.screen))

    def close(self):
        """Write the recording (if any), close the window; returns a one-line summary."""
        h = self.hud
        line = f"{h.step} steps, {h.crashes} crashes, ended in episode {h.episode}"
        if self.window:
            self.pg.display.quit()
        saved = self.save_recording()
        return line + (f"; {saved}" if saved else "")

    def save_recording(self):
        """Write the frames recorded so far to ``record`` (atomically), once; returns ``"wrote PATH (N frames)"`` or ``""``.

        Called by :meth:`close`, and when the drive loop ends by an exception (Ctrl-C above
        all), so that what was recorded is never lost.
        """
        if not (self.record and self.frames):
            return ""
        with atomic_path(self.record) as tmp:
            save_gif(self.frames, tmp, fps=round(1 / STEP_S))
        n, self.frames = len(self.frames), []
        return f"wrote {self.record} ({n} frames)"


#: The files a recording can be written to: Pillow writes every frame into these (a GIF, or an
#: animated PNG); any other extension would fail only when the window closes.
RECORD_EXTENSIONS = (".gif", ".png")


def check_record_path(record, name="record"):
    """Refuse, before a window opens, a recording path that could not be written at the end.

    ``record``: ``None`` (no recording) or a file path ending in one of
    :data:`RECORD_EXTENSIONS`, in a folder that exists and is writable. Returns it as a str.
    """
    if record is None:
        return None
    from qavoid.io import check_writable

    path = check_writable(name, record)
    extension = os.path.splitext(path)[1].lower()
    if extension not in RECORD_EXTENSIONS:
        raise ValueError(f"{name} {path!r} must end in one of {list(RECORD_EXTENSIONS)} (a GIF, or an animated "
                         f"PNG), got {extension or 'no extension'!r}")
    return path


def _recorded(session):
    """On an exception in a drive loop: write what was recorded, and say so in the exception."""
    try:
        saved = session.save_recording()
    except Exception as exc:  # noqa: BLE001 (the first exception is the one to report)
        saved = f"the recording could not be written: {type(exc).__name__}: {exc}"
    return saved


def play(world, seed=None, record=None, view_m=VIEW_M, px_per_m=PX_PER_M):
    """Drive ``world`` (a :class:`qavoid.world.World`) with the arrow keys until Esc; returns a summary line.

    ``record``: a .gif (or animated .png) path, checked before the window opens; the frames
    are written at Esc, and also when the loop ends otherwise (Ctrl-C: then the exception's
    text says what was written).
    """
    record = check_record_path(record)
    session = _Session(world, seed, f"qavoid play - {world.layout.name}", 0, record, view_m, px_per_m)
    pg = session.pg
    keys = {pg.K_UP: Action.FORWARD, pg.K_DOWN: Action.REVERSE, pg.K_LEFT: Action.LEFT, pg.K_RIGHT: Action.RIGHT}
    help_line = "arrows drive   R restart   Esc quit"
    held, next_step = [], 0.0  # arrow keys down, the last pressed last; when a held key steps again
    clock = pg.time.Clock()

    def drive(key):
        """One step with ``key``'s action (a new episode first after a crash), shown at once."""
        if session.done:
            session.new_episode()
        crash = session.step(keys[key])
        session.hud.title = f"CRASH ({crash}): an arrow key starts again" if crash else help_line
        session.show()

    session.hud.title = help_line
    session.show()
    try:
        while True:
            for event in pg.event.get():
                if event.type == pg.QUIT or (event.type == pg.KEYDOWN and event.key == pg.K_ESCAPE):
                    return session.close()
                if event.type == pg.KEYDOWN and event.key == pg.K_r:
                    session.restart()
                    session.hud.title, held = help_line, []
                    session.show()
                elif event.type == pg.KEYDOWN and event.key in keys:
                    held = [k for k in held if k != event.key] + [event.key]
                    drive(event.key)  # a tap is one step, at once
                    next_step = time.monotonic() + STEP_S
                elif event.type == pg.KEYUP and event.key in held:
                    held.remove(event.key)
            if held and time.monotonic() >= next_step:
                drive(held[-1])
                next_step += STEP_S
            clock.tick(60)
    except KeyboardInterrupt:
        raise KeyboardInterrupt(_recorded(session)) from None
    except BaseException:
        _recorded(session)
        raise
    finally:
        pg.display.quit()


def q_row(agent, obs):
    """The agent's Q-values for ``obs``, (n_actions,) float64, and a line saying where they come from.

    For a QTable: the row of the state it reads (``"state 1234: <2 | 2-5 | >=10"``); for an
    MLPQ: the network's output (``"MLP output"``).
    """
    if hasattr(agent, "q_values"):
        return np.asarray(agent.q_values(obs), dtype=np.float64).reshape(-1), "MLP output"
    state = int(agent.state_of(obs))
    where = f"state {state}"
    if agent.discretiser is not None:
        where += f": {agent.discretiser.describe(state)}"
    return np.asarray(agent.q[state], dtype=np.float64), where


_FONTS = []  # the panel's (large, small) pygame fonts


def _draw_q_panel(pg, screen, x0, q, chosen, where, status):
    """The Q-value bars in the panel right of the town (at pixel column ``x0``)."""
    if not _FONTS:  # loaded once: opening a font file per frame would be most of a frame's time
        pg.font.init()
        _FONTS.extend([pg.font.Font(None, 22), pg.font.Font(None, 16)])
    font, small = _FONTS
    h = screen.get_height()
    pg.draw.rect(screen, PANEL_BG, (x0, 0, PANEL_W, h))
    screen.blit(font.render("Q-values", False, (0, 0, 0)), (x0 + 10, 10))
    for i, text in enumerate(_wrap(where, 34)):
        screen.blit(small.render(text, False, (60, 60, 60)), (x0 + 10, 34 + 14 * i))
    # bars from the row's lowest value (a stub) to its highest (full width): what decides the
    # action is the order of the four values, so the bars stretch their spread over the panel
    lo, hi = float(q.min()), float(q.max())
    full = PANEL_W - 20
    for a, value in enumerate(q):
        y = 90 + 52 * a
        frac = 1.0 if hi == lo else (value - lo) / (hi - lo)
        colour = BAR_CHOSEN if a == chosen else BAR
        label = ("> " if a == chosen else "  ") + Action(a).name
        screen.blit(font.render(label, False, colour if a == chosen else (0, 0, 0)), (x0 + 10, y))
        pg.draw.rect(screen, colour, (x0 + 10, y + 18, max(3, int(round(0.1 * full + 0.9 * full * frac))), 14))
        screen.blit(small.render(f"{value:.2f}", False, (0, 0, 0)), (x0 + 14, y + 35))
    for i, text in enumerate(status):
        screen.blit(small.render(text, False, (0, 0, 0)), (x0 + 10, h - 16 * (len(status) - i) - 6))


def _wrap(text, width):
    words, lines = text.split(" "), [""]
    for w in words:
        if lines[-1] and len(lines[-1]) + 1 + len(w) > width:
            lines.append(w)
        else:
            lines[-1] = f"{lines[-1]} {w}".strip()
    return lines


def watch_frames(agent, world, steps, seed=None, view_m=VIEW_M, px_per_m=PX_PER_M):
    """What ``qavoid watch`` shows, drawn off-screen: ``steps + 1`` (H, W, 3) uint8 frames.

    Each frame is the town with the HUD and, on the right (``PANEL_W`` px), the agent's
    Q-values for the observation it sees, the action it takes next highlighted. As in the
    window, the step after a crash shows the next episode's start.
    """
    session = _Session(world, seed, None, PANEL_W, None, view_m, px_per_m, window=False)
    pg = session.pg
    session.hud.title = agent.kind
    frames = []
    for t in range(steps + 1):
        q, where = q_row(agent, session.obs)
        chosen = int(agent.act(session.obs, explore=False))
        session.show(lambda screen, x0: _draw_q_panel(pg, screen, x0, q, chosen, where, []))
        frames.append(surface_to_array(pg, session.screen))
        if t < steps:
            session.new_episode() if session.done else session.step(chosen)
    return frames


def watch(agent, world, seed=None, record=None, speed=WATCH_SPEED, view_m=VIEW_M, px_per_m=PX_PER_M):
    """Show ``agent``'s greedy policy driving ``world`` with its Q-values until Esc; returns a summary line.

    ``speed``: steps per second to start with, one of :data:`SPEEDS`.
    """
    if speed not in SPEEDS:
        raise ValueError(f"speed must be one of {SPEEDS} steps per second, got {speed!r}")
    record = check_record_path(record)  # before the window: as play()
    session = _Session(world, seed, f"qavoid watch - {world.layout.name}", PANEL_W, record, view_m, px_per_m)
    pg = session.pg
    level, paused, next_step = SPEEDS.index(speed), False, 0.0
    clock = pg.time.Clock()

    def decide():
        q, where = q_row(agent, session.obs)
        return q, where, int(agent.act(session.obs, explore=False))

    def refresh(keep):
        """Redraw: what the agent sees now and what it will do next; with ``keep``, record it."""
        nonlocal q, where, chosen
        q, where, chosen = decide()
        status = [f"{'PAUSED' if paused else 'driving'} at {SPEEDS[level]} steps/s",
                  "Space pause   N step (paused)", "+/- speed   R restart   Esc quit"]
        session.show(lambda screen, x0: _draw_q_panel(pg, screen, x0, q, chosen, where, status), keep)

    def advance():
        # after a crash, the step shows the next episode's start; then the agent drives on
        session.new_episode() if session.done else session.step(chosen)
        refresh(keep=True)

    q = where = chosen = None
    session.hud.title = agent.kind
    refresh(keep=True)
    try:
        while True:
            for event in pg.event.get():
                if event.type == pg.QUIT or (event.type == pg.KEYDOWN and event.key == pg.K_ESCAPE):
                    return session.close()
                if event.type != pg.KEYDOWN:
                    continue
                if event.key == pg.K_SPACE:
                    paused, next_step = not paused, time.monotonic()
                elif event.key in (pg.K_n, pg.K_RIGHT):
                    if paused:
                        advance()
                    continue
                elif event.key in (pg.K_PLUS, pg.K_EQUALS, pg.K_KP_PLUS):  # '+' is shift-'=' on many keyboards
                    level = min(level + 1, len(SPEEDS) - 1)
                elif event.key in (pg.K_MINUS, pg.K_KP_MINUS):
                    level = max(level - 1, 0)
                elif event.key == pg.K_r:
                    session.restart()
                else:
                    continue
                refresh(keep=False)
            if not paused and time.monotonic() >= next_step:
                next_step = time.monotonic() + 1.0 / SPEEDS[level]
                advance()
            clock.tick(120)
    except KeyboardInterrupt:
        raise KeyboardInterrupt(_recorded(session)) from None
    except BaseException:
        _recorded(session)
        raise
    finally:
        pg.display.quit()
