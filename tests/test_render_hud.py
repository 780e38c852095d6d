"""The heads-up display, the follow camera and GIFs that show motion (off-screen, pygame dummy driver)."""
import os
import subprocess
import sys

import numpy as np
import pytest

from qavoid.figures import drive_frames
from qavoid.policies import Rocking  # FORWARD, REVERSE, ...: the paper reward's hack, a motion of period 2
from qavoid.render import Hud, Renderer, import_pygame, palette_indices, save_gif, surface_to_array
from qavoid.world import Action, World


def car_centroid(frame):
    """Mean (row, col) of the car's blue pixels (CAR = (30, 80, 230); the thresholds take a GIF's colours too)."""
    f = frame.astype(int)
    blue = (f[..., 2] > 170) & (f[..., 0] < 90) & (f[..., 1] < 140)
    assert blue.sum() > 20, "no car in the frame"
    rows, cols = np.nonzero(blue)
    return np.array([rows.mean(), cols.mean()])


def read_gif(path):
    from PIL import Image, ImageSequence

    with Image.open(path) as im:
        return [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)]


def test_hud_lines_count_steps_return_and_crashes_as_recorded():
    hud = Hud(title="agent")
    hud.record(Action.FORWARD, 5.0, False)
    hud.record(Action.LEFT, -500.0, True)
    hud.new_episode()
    hud.record(Action.REVERSE, 0.875, False)
    assert hud.lines([1.25, 30.0, 0.04]) == [
        "agent",
        "step 3   episode 2",
        "action REVERSE   reward +0.875",
        "return 0.9   crashes 1",
        "sensors (m, right to left): 1.2 30.0 0.0",
    ]
    assert Hud().lines([2.0])[1] == "action -   reward -"


def test_rocking_gif_moves_the_car_and_changes_the_hud_on_every_frame(tmp_path):
    world = World(layout="test", sensors=5, seed=1, render_mode="rgb_array")
    frames = drive_frames(Rocking.for_world(world), world, 6, hud=True)
    save_gif(frames, tmp_path / "rock.gif", fps=10)
    gif = read_gif(tmp_path / "rock.gif")
    # every step is a frame: rocking (period 2) is not sampled away
    assert len(gif) == 7
    centres = [car_centroid(f) for f in gif]
    for a, b in zip(centres, centres[1:]):
        # the car moves 1 m = 4 px a step at 4 px/m: forward, back, forward, ...
        assert 2.0 < np.hypot(*(a - b)) < 6.0
    # the car comes back: frames 1 and 3 (both after a FORWARD) show it in the same place
    assert np.hypot(*(centres[1] - centres[3])) < 1.0
    hud_box = (slice(0, 60), slice(0, 200))  # the HUD's top-left box (step and return lines)
    for a, b in zip(gif, gif[1:]):
        assert np.any(a[hud_box] != b[hud_box])


def test_follow_camera_keeps_a_driving_car_in_view_and_shows_rocking_as_motion():
    world = World(layout="test", sensors=7, seed=1, render_mode="rgb_array", view_m=60, px_per_m=6)
    frames = drive_frames(Rocking.for_world(world), world, 4)
    assert frames[0].shape == (360, 360, 3)
    centres = [car_centroid(f) for f in frames]
    # the camera's dead zone holds it still, so the car itself moves 6 px a step in the picture
    for a, b in zip(centres, centres[1:]):
        assert 4.0 < np.hypot(*(a - b)) < 8.0
    world.close()

    world = World(layout="test", sensors=7, seed=1, render_mode="rgb_array", view_m=60, px_per_m=6)
    world.reset()
    x0, y0, _ = world.pose
    for _ in range(40):  # 40 m, down the road and round a corner, with the camera following
        _, _, terminated, _, _ = world.step(Action.FORWARD if world.front_distance_m() > 8 else Action.LEFT)
        frame = world.render()
        # the camera's aim, 15 m (90 px) ahead of the car, stays in the middle third (120-240 px)
        r, c = car_centroid(frame)
        assert 120 - 90 - 15 <= r <= 240 + 90 + 15 and 120 - 90 - 15 <= c <= 240 + 90 + 15
        if terminated:
            break
    assert np.hypot(world.pose[0] - x0, world.pose[1] - y0) > 20  # it went well past one view third
    world.close()


def test_renderer_draws_the_same_town_with_and_without_hud_outside_its_box():
    world = World(layout="train", sensors=3, seed=0, render_mode="rgb_array")
    world.reset()
    plain, with_hud = world.render(), world.render(hud=Hud())
    assert plain.shape == with_hud.shape
    differs = np.any(plain != with_hud, axis=2)
    # mostly the HUD box at the top-left; the rest are the three ray labels by the ray ends
    assert differs.sum() > 1000
    assert differs[:70, :260].sum() > 0.7 * differs.sum()


@pytest.mark.parametrize("bad", [0, -5.0, float("nan"), "60", True])
def test_view_m_must_be_none_or_a_positive_number(bad):
    with pytest.raises(ValueError, match="view_m"):
        World(layout="test", view_m=bad)


def test_renderer_view_size_is_view_m_times_scale():
    world = World(layout="test", sensors=3, seed=0)
    r = Renderer(world.layout, px_per_m=5, view_m=30)
    assert r.size == (150, 150)
    # the whole test town, (-3.5, -3.5)-(183.5, 113.5) m, with a 3 m margin each side
    assert Renderer(world.layout, px_per_m=4).size == (round(193 * 4), round(123 * 4))


def test_watch_frames_show_the_q_row_of_the_state_read_and_highlight_its_best_action():
    from qavoid.play import PANEL_W, q_row, watch_frames
    from qavoid.qtable import QTable

    world = World(layout="test", sensors=3, seed=1)
    agent = QTable.for_world(world)
    agent.q[:, Action.LEFT] = 3.0  # every state prefers LEFT, then FORWARD
    agent.q[:, Action.FORWARD] = 1.0
    obs, _ = world.reset(seed=1)
    q, where = q_row(agent, obs)
    state = int(np.ravel_multi_index(tuple(agent.discretiser.bins(obs)), tuple(agent.discretiser.n_bins)))
    assert where.startswith(f"state {state}: ")
    assert q.tolist() == [1.0, 0.0, 3.0, 0.0]
    frames = watch_frames(agent, world, 3, seed=1)
    assert len(frames) == 4 and frames[0].shape == (480, 480 + PANEL_W, 3)
    panel = frames[0][:, 480:].astype(int)
    chosen = np.all(np.abs(panel - (30, 80, 230)) < 12, axis=2)  # the car's blue marks the chosen bar
    bar_rows = [chosen[90 + 52 * a + 18: 90 + 52 * a + 32].sum() for a in range(4)]
    assert bar_rows[Action.LEFT] > 100 and bar_rows[Action.FORWARD] == bar_rows[Action.REVERSE] == 0


def test_best_agent_gif_keeps_every_step_with_the_follow_camera(tmp_path):
    from types import SimpleNamespace

    from qavoid.figures import GIF_PX_PER_M, GIF_VIEW_M, best_agent_animation
    from qavoid.qtable import QTable

    (tmp_path / "runs").mkdir()
    agent = QTable.for_world(World(sensors=3))
    agent.q[:, Action.FORWARD] = 1.0
    agent.save(tmp_path / "runs" / "car.npz")
    best = {"model": "car.npz", "spec": {"agent": "qtable", "sensors": 3, "seed": 0, "test_layout": "test",
                                          "eval_seed": 1}}
    pngs = best_agent_animation(best, SimpleNamespace(gif_steps=6), str(tmp_path), tmp_path / "car.gif",
                                tmp_path / "frames", n_png=3)
    gif = read_gif(tmp_path / "car.gif")
    side = round(GIF_VIEW_M * GIF_PX_PER_M)
    assert len(gif) == 7 and gif[0].shape == (side, side, 3) and len(pngs) == 3
    for a, b in zip(gif, gif[1:]):  # each step its own frame: the HUD's step count changes every time
        assert np.any(a[:60, :200] != b[:60, :200])


def test_write_gif_of_a_rocking_car_alternates_between_two_places_every_frame(tmp_path):
    from qavoid.figures import GIF_PX_PER_M, write_gif

    frames = write_gif(Rocking.for_world(World(sensors=5)), tmp_path / "rock.gif", steps=8, sensors=5,
                       title="rocks")
    gif = read_gif(tmp_path / "rock.gif")
    assert len(gif) == len(frames) == 9
    centres = [car_centroid(f) for f in gif[1:]]  # after each step: FORWARD, REVERSE, FORWARD, ...
    for a, b in zip(centres, centres[1:]):
        # each step moves the car 1 m = GIF_PX_PER_M px in the picture: forward, back, forward, ...
        assert abs(np.hypot(*(a - b)) - GIF_PX_PER_M) < 1.5
    for a, c in zip(centres, centres[2:]):
        assert np.hypot(*(a - c)) < 1.0  # and back where it was two steps before


def test_write_gif_title_is_the_huds_first_line_drawn_in_the_huds_font(tmp_path):
    import pygame

    from qavoid.figures import write_gif

    agent = Rocking.for_world(World(sensors=3))
    titled = write_gif(agent, tmp_path / "a.gif", steps=1, sensors=3, title="paper reward: it rocks")
    agent.reset()
    plain = write_gif(agent, tmp_path / "b.gif", steps=1, sensors=3)
    # the title, rendered here with pygame's default font at the HUD's size, at the box's padding
    pygame.font.init()
    text = pygame.font.Font(None, 18).render("paper reward: it rocks", False, (0, 0, 0))
    ink = pygame.surfarray.array3d(text).transpose(1, 0, 2).sum(axis=2) == 0
    h, w = ink.shape
    drawn = np.all(titled[0][4:4 + h, 4:4 + w] == 0, axis=2)
    assert ink.sum() > 100 and np.array_equal(drawn, ink)
    # below the HUD box the pictures are the same: the title only adds a line
    assert np.array_equal(titled[1][120:], plain[1][120:])
    with pytest.raises(ValueError, match="title"):
        write_gif(agent, tmp_path / "c.gif", steps=1, sensors=3, title="x", hud=False)


def test_write_gif_reads_a_saved_model_and_refuses_one_that_does_not_fit_the_world(tmp_path):
    from qavoid.figures import write_gif
    from qavoid.qtable import QTable

    agent = QTable.for_world(World(sensors=3))
    agent.q[:, Action.FORWARD] = 1.0
    agent.save(tmp_path / "car.npz")
    frames = write_gif(tmp_path / "car.npz", tmp_path / "car.gif", steps=3, reward="progress")
    assert len(read_gif(tmp_path / "car.gif")) == len(frames) == 4
    with pytest.raises(ValueError, match="sensors"):
        write_gif(tmp_path / "car.npz", tmp_path / "x.gif", steps=1, sensors=7)


PYGAME_PROBE = """
import hashlib, sys, threading
how = sys.argv[1]
if how == "pkg_resources first":
    import pkg_resources  # noqa: F401 (pygame then imports as it does on its own)
others = []
if how == "another thread imports it meanwhile":
    inside, imported = threading.Event(), threading.Event()

    def hold_pygame(frame, event, arg):  # holds pygame's import as pkgdata starts, until the other thread is done
        if event == "call" and frame.f_code.co_filename.endswith("pkgdata.py") and not inside.is_set():
            inside.set()
            imported.wait(60)
        return None

    def other_thread():
        inside.wait(60)
        try:
            import pkg_resources  # noqa: F401
            others.append("imported")
        except ImportError as exc:
            others.append(repr(exc))
        imported.set()

    sys.settrace(hold_pygame)  # module code runs outside the import lock that finders run under
    worker = threading.Thread(target=other_thread)
    worker.start()
from qavoid.display import import_pygame
pg = import_pygame()
sys.settrace(None)
if others:
    worker.join(60)
had = "pkg_resources" in sys.modules
left = [type(f).__name__ for f in sys.meta_path if type(f).__name__ == "_NoPkgResources"]
pg.font.init()
text = pg.font.Font(None, 18).render("sensors 1.2 30.0", False, (0, 0, 0), (255, 255, 255))
import pkg_resources  # noqa: F401,E402 (still importable for code that wants it)
print(had, hashlib.sha256(pg.image.tobytes(text, "RGB")).hexdigest(), others, left)
"""


def test_pygame_imports_without_pkg_resources_and_draws_the_same_default_font():
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy"}
    if subprocess.run([sys.executable, "-W", "ignore", "-c", "import pkg_resources"], env=env).returncode:
        pytest.skip("setuptools' pkg_resources is not installed here")
    ways = ("pkg_resources first", "qavoid alone", "another thread imports it meanwhile")
    runs = {how: subprocess.run([sys.executable, "-W", "ignore", "-c", PYGAME_PROBE, how], capture_output=True,
                                text=True, env=env, timeout=60) for how in ways}
    for how, done in runs.items():
        assert done.returncode == 0, f"{how}: {done.stderr}"
    seen = {how: runs[how].stdout.strip().split(maxsplit=2) for how in ways}
    # pygame's own lookup (through pkg_resources) and its fallback draw its default font alike
    assert seen["pkg_resources first"][:2] == ["True", seen["qavoid alone"][1]]
    assert seen["qavoid alone"][0] == "False" and seen["qavoid alone"][2] == "[] []"  # no finder left behind
    # only the thread importing pygame is refused pkg_resources: the other one imports it meanwhile
    assert seen["another thread imports it meanwhile"][2] == "['imported'] []"
    assert seen["another thread imports it meanwhile"][1] == seen["qavoid alone"][1]


def test_a_gif_of_few_colours_reads_back_exactly_even_when_later_frames_bring_new_ones(tmp_path):
    rng = np.random.default_rng(0)
    colours = rng.integers(0, 256, (256, 3), dtype=np.uint8)
    colours[1] = colours[0] + np.array([0, 0, 1], dtype=np.uint8)  # two colours one blue level apart
    # frame k uses the first 8 * 4**k colours: each frame brings new ones, 256 in all by the last
    frames = [colours[rng.integers(0, min(8 * 4 ** k, 256), (40, 30))] for k in range(5)]
    assert len(np.unique(np.concatenate(frames).reshape(-1, 3), axis=0)) == 256
    save_gif(frames, tmp_path / "few.gif")
    back = read_gif(tmp_path / "few.gif")
    assert len(back) == len(frames) and all(np.array_equal(a, b) for a, b in zip(back, frames))
    indices, palette = palette_indices(frames)
    assert all(np.array_equal(palette[i], f) for i, f in zip(indices, frames))  # an index names its colour
    from PIL import Image

    with Image.open(tmp_path / "few.gif") as image:  # one palette of the frames' colours, not the first frame's cut
        assert np.array_equal(np.reshape(image.getpalette()[:3 * len(palette)], (-1, 3)), palette)


def test_a_gif_of_more_than_256_colours_is_reduced_by_median_cut_and_keeps_every_frame(tmp_path):
    rng = np.random.default_rng(1)
    frames = [rng.integers(0, 256, (24, 32, 3), dtype=np.uint8) for _ in range(3)]
    assert palette_indices(frames) is None and palette_indices([np.zeros((4, 4), np.uint8)]) is None
    assert palette_indices([np.full((2, 2, 3), 300)]) is None  # not uint8: no colour of 24 bits
    with pytest.raises(ValueError, match=r"limit must be in 1\.\.256 \(a GIF's palette\), got 257"):
        palette_indices(frames, limit=257)
    save_gif(frames, tmp_path / "many.gif")
    back = read_gif(tmp_path / "many.gif")
    assert len(back) == 3 and all(b.shape == (24, 32, 3) for b in back)
    # what Pillow's median cut makes of each frame, as save_gif wrote it before the exact path
    from PIL import Image

    cut = [np.asarray(Image.fromarray(f).quantize().convert("RGB")) for f in frames]
    assert all(np.array_equal(a, b) for a, b in zip(back, cut))


@pytest.mark.parametrize("depth, flags", [(24, 0), (32, 0), (32, "SRCALPHA"), (8, 0), (16, 0), (15, 0), (12, 0)])
def test_a_surface_becomes_rows_of_rgb_pixels_as_surfarray_reads_them(depth, flags):
    pg = import_pygame()
    flags = getattr(pg, flags) if flags else 0
    surf = pg.Surface((37, 23), flags, depth)
    rng = np.random.default_rng(depth)
    for _ in range(40):  # rectangles of random colours (an 8-bit surface maps them to its palette)
        colour = tuple(int(c) for c in rng.integers(0, 256, 3))
        x, y = (int(v) for v in rng.integers(0, 30, 2))
        surf.fill(colour, pg.Rect(x, y, 9, 7))
    frame = surface_to_array(pg, surf)
    reference = pg.surfarray.array3d(surf).transpose(1, 0, 2)  # (W, H, 3) from surfarray, turned
    assert frame.shape == (23, 37, 3) and frame.dtype == np.uint8 and np.array_equal(frame, reference)
    frame[0, 0] = 7                                             # a frame of its own, writable
    assert np.array_equal(pg.surfarray.array3d(surf).transpose(1, 0, 2), reference)
