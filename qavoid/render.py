"""Drawing the town with pygame, off-screen by default, and writing PNG frames and GIFs.

The colours are the paper's (Figs. 3 and 5): a blue car, red static obstacles, a green
roundabout and black road borders; the sensor rays are drawn in orange, ending where they
hit. Drawing happens on a plain ``pygame.Surface``, which needs no display; only
``window=True`` (the World's ``render_mode="human"``) opens one, once :mod:`qavoid.display`
has checked that it can be seen.

Two things make a frame readable at a glance. A :class:`Hud` (heads-up display) writes the
step, the action, the reward, the return so far, the crashes so far and the sensor readings
in metres onto the frame (the readings also at the end of each ray). A follow camera
(``view_m``) shows a square of the town around the car, at a scale where car and rays are
big enough to see, instead of the whole town.
"""

import math
import os
from dataclasses import dataclass

import numpy as np

# the display checks, importable from here as well (the windows of Renderer use them)
from qavoid.display import (HEADLESS_DRIVERS, check_display, import_pygame, init_display,  # noqa: F401
                            require_display)

BACKGROUND = (255, 255, 255)   # road surface
BLOCK_FILL = (205, 205, 205)   # city blocks
BORDER = (0, 0, 0)             # kerbs and walls
OBSTACLE = (220, 30, 30)       # parked cars, bins
ROUNDABOUT = (40, 170, 60)     # the island
CAR = (30, 80, 230)            # the learning car
RAY = (255, 150, 0)
TRAFFIC = (150, 70, 200)       # other cars (purple), World option traffic
PEDESTRIAN = (0, 160, 170)     # pedestrians (teal), World option pedestrians
HUD_TEXT = (0, 0, 0)
HUD_BOX = (255, 255, 255, 200)  # white, slightly see-through, so the town shows under it
RAY_LABEL = (150, 75, 0)       # a darker orange than the rays, readable on white


def check_view_m(view_m):
    """``view_m`` as a float (or None): the follow camera's view width in metres, > 0."""
    if view_m is None:
        return None
    if isinstance(view_m, bool) or not isinstance(view_m, (int, float, np.integer, np.floating)) \
            or not math.isfinite(view_m) or view_m <= 0:
        raise ValueError(f"option view_m must be None (the whole town) or a positive number of metres, "
                         f"got {view_m!r}")
    return float(view_m)


@dataclass
class Hud:
    """What the heads-up display shows; the drive loop keeps it up to date.

    ``step``: steps driven since the start (all episodes); ``episode``: 1 for the first;
    ``action``: the last action (int, None before the first step); ``reward``: its reward;
    ``episode_return``: sum of this episode's rewards; ``crashes``: crashes since the start;
    ``title``: an optional first line (a model's name, "paused", ...).
    """

    step: int = 0
    episode: int = 1
    action: int = None
    reward: float = None
    episode_return: float = 0.0
    crashes: int = 0
    title: str = ""

    def record(self, action, reward, terminated):
        """Count one step: its action (int), reward and whether it crashed (``terminated``)."""
        self.step += 1
        self.action = int(action)
        self.reward = float(reward)
        self.episode_return += float(reward)
        self.crashes += bool(terminated)

    def new_episode(self):
        """The car restarted (after a crash or a truncation): the return starts again from 0."""
        self.episode += 1
        self.episode_return = 0.0

    def lines(self, distances_m):
        """The HUD's text lines for sensor readings ``distances_m`` (S,) in metres."""
        from qavoid.actions import Action

        action = "-" if self.action is None else Action(self.action).name
        reward = "-" if self.reward is None else f"{self.reward:+.3g}"  # +5, -500, or a progress reward's +0.87
        readings = " ".join(f"{d:.1f}" for d in distances_m)
        out = [self.title] if self.title else []
        return out + [f"step {self.step}   episode {self.episode}",
                      f"action {action}   reward {reward}",
                      f"return {self.episode_return:.1f}   crashes {self.crashes}",
                      f"sensors (m, right to left): {readings}"]


class Renderer:
    """Draws a :class:`~qavoid.layouts.Layout` with cars and their sensor rays.

    ``draw(poses (N, 3), sensor_angles (S,), distances (N, S), car_length, car_width)``
    returns an (H, W, 3) uint8 array, or None with ``window=True`` (it shows the frame).

    ``view_m``: None draws the whole town; a number of metres makes a follow camera, a
    ``view_m`` x ``view_m`` square of the town around the first car (``size`` is then the
    view's; past the town's edge it shows block grey). The camera aims a quarter of the view
    ahead of the car and moves only when that point leaves the middle third of the view, so a
    car that rocks on the spot visibly rocks, and a car that drives sees the road ahead.
    """

    def __init__(self, layout, px_per_m=4.0, window=False, fps=10, margin_m=3.0, view_m=None):
        self.pygame = pg = import_pygame()
        self.layout = layout
        self.scale = float(px_per_m)
        x0, y0, x1, y1 = layout.bounds
        self.origin = (x0 - margin_m, y1 + margin_m)  # world point at the top-left pixel
        self.town_size = (int(round((x1 - x0 + 2 * margin_m) * self.scale)),
                          int(round((y1 - y0 + 2 * margin_m) * self.scale)))
        view_m = check_view_m(view_m)
        side = self.town_size if view_m is None else (max(1, int(round(view_m * self.scale))),) * 2
        self.size = tuple(side)
        self.camera = None  # top-left pixel of the view in the town surface; set by the first draw
        self.window = window
        self.fps = fps
        # pygame's own default font ships with pygame: no system font needed. Text is drawn
        # without antialiasing: as crisp at these sizes, and it halves a GIF (fewer colours)
        pg.font.init()
        self.font = pg.font.Font(None, 18)
        self.small_font = pg.font.Font(None, 15)
        if window:
            init_display(pg)
            self.screen = pg.display.set_mode(self.size)
            pg.display.set_caption(f"qavoid - {layout.name}")
            self.clock = pg.time.Clock()
        self.surface = pg.Surface(self.town_size)
        self.view = None if view_m is None else pg.Surface(self.size)
        self.background = self._static()

    def px(self, points):
        """World metres (..., 2) to integer pixel coordinates (..., 2), y pointing down."""
        p = np.asarray(points, dtype=np.float64)
        out = np.empty(p.shape)
        out[..., 0] = (p[..., 0] - self.origin[0]) * self.scale
        out[..., 1] = (self.origin[1] - p[..., 1]) * self.scale
        return np.rint(out).astype(int)

    def _static(self):
        """The town without cars, drawn once."""
        pg = self.pygame
        surf = pg.Surface(self.town_size)
        surf.fill(BACKGROUND)
        width = max(1, int(round(0.25 * self.scale)))
        for block in self.layout.blocks:
            pts = [tuple(p) for p in self.px(block)]
            pg.draw.polygon(surf, BLOCK_FILL, pts)
            pg.draw.polygon(surf, BORDER, pts, width)
        x0, y0, x1, y1 = self.layout.bounds
        wall = self.px([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        pg.draw.polygon(surf, BORDER, [tuple(p) for p in wall], width)
        for cx, cy, island, outer in self.layout.roundabouts:
            c = tuple(self.px([cx, cy]))
            pg.draw.circle(surf, ROUNDABOUT, c, int(round(island * self.scale)))
            pg.draw.circle(surf, BORDER, c, int(round(island * self.scale)), width)
            # one-way arrows: traffic goes counter-clockwise round the island
            for k in range(4):
                a = k * np.pi / 2 + np.pi / 4
                r = (island + outer) / 2
                tip = np.array([cx + r * np.cos(a + 0.25), cy + r * np.sin(a + 0.25)])
                tail = np.array([cx + r * np.cos(a - 0.25), cy + r * np.sin(a - 0.25)])
                pg.draw.line(surf, ROUNDABOUT, tuple(self.px(tail)), tuple(self.px(tip)), width)
                pg.draw.circle(surf, ROUNDABOUT, tuple(self.px(tip)), width + 1)
        for corners in self.layout.obstacles:
            pg.draw.polygon(surf, OBSTACLE, [tuple(p) for p in self.px(corners)])
        for (cx, cy, r), kind in zip(self.layout.circles, self.layout.circle_kind):
            if kind == 1:
                pg.draw.circle(surf, OBSTACLE, tuple(self.px([cx, cy])),
                               max(2, int(round(r * self.scale))))
        return surf

    def draw(self, poses, sensor_angles, distances, car_length, car_width, hud=None, movers=None,
             n_traffic=0, mover_size=(4.2, 1.7, 0.3)):
        """Draw the town with N cars and their sensor rays; return the frame, or show it.

        ``poses`` (N, 3) float: ``x_m, y_m, heading_rad`` of each car's centre.
        ``sensor_angles`` (S,) float array: ray angles in radians relative to the heading.
        ``distances`` (N, S) float: length in metres of each ray, measured from the middle of the
        car's front bumper (where the rays are drawn from). ``car_length`` and ``car_width`` are
        in metres. ``hud``: a :class:`Hud` to write on the frame (about the first car), or None.
        ``movers`` (M, 3): poses of moving obstacles (World options ``traffic``, ``pedestrians``),
        the first ``n_traffic`` of them cars (``mover_size[:2]`` long and wide, in purple), the
        rest pedestrians (circles of radius ``mover_size[2]``, in teal); None: none.

        Returns an (H, W, 3) uint8 RGB array (``(W, H) == self.size``), or None when the renderer
        has a window: then the frame is shown and the call waits to keep to ``fps`` frames/s.
        """
        pg = self.pygame
        view = self.draw_surface(poses, sensor_angles, distances, car_length, car_width, hud, movers,
                                 n_traffic, mover_size)
        if self.window:
            self.screen.blit(view, (0, 0))
            pg.event.pump()
            pg.display.flip()
            self.clock.tick(self.fps)
            return None
        return surface_to_array(pg, view)

    def draw_surface(self, poses, sensor_angles, distances, car_length, car_width, hud=None, movers=None,
                     n_traffic=0, mover_size=(4.2, 1.7, 0.3)):
        """As :meth:`draw`, but return the frame as a ``pygame.Surface`` of ``self.size`` (valid
        until the next call), for a caller that puts it in a window of its own."""
        pg = self.pygame
        surf = self.surface
        surf.blit(self.background, (0, 0))
        poses = np.asarray(poses, dtype=np.float64)
        distances = np.asarray(distances, dtype=np.float64)
        hl, hw = car_length / 2, car_width / 2
        local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
        if movers is not None:
            ml, mw, mr = mover_size
            box = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * [ml / 2, mw / 2]
            for k, (x, y, h) in enumerate(np.asarray(movers, dtype=np.float64)):
                if k < n_traffic:
                    c, s = np.cos(h), np.sin(h)
                    pg.draw.polygon(surf, TRAFFIC, [tuple(p) for p in
                                                    self.px(box @ np.array([[c, s], [-s, c]]) + [x, y])])
                else:
                    pg.draw.circle(surf, PEDESTRIAN, tuple(self.px([x, y])), max(3, int(round(mr * self.scale))))
        for i, ((x, y, h), dist) in enumerate(zip(poses, distances)):
            c, s = np.cos(h), np.sin(h)
            corners = local @ np.array([[c, s], [-s, c]]) + np.array([x, y])
            front = np.array([x + hl * c, y + hl * s])
            ends = front + dist[:, None] * np.stack([np.cos(h + sensor_angles),
                                                     np.sin(h + sensor_angles)], axis=1)
            f = tuple(self.px(front))
            width = 2 if self.scale >= 6 else 1
            for e in self.px(ends):
                pg.draw.line(surf, RAY, f, tuple(e), width)
                pg.draw.circle(surf, RAY, tuple(e), width + 1)
            if hud is not None and i == 0:
                placed = []  # short rays end close together: a label that would overlap one is left out
                for d, e in zip(dist, self.px(ends)):
                    label = self.small_font.render(f"{d:.1f}", False, RAY_LABEL, BACKGROUND)
                    rect = label.get_rect(midleft=(int(e[0]) + 3, int(e[1])))
                    if rect.inflate(4, 2).collidelist(placed) < 0:
                        surf.blit(label, rect)
                        placed.append(rect)
            pg.draw.polygon(surf, CAR, [tuple(p) for p in self.px(corners)])
            # a white windscreen mark shows which way the car faces
            pg.draw.line(surf, BACKGROUND, tuple(self.px(front - 1.2 * np.array([c, s]) + hw * 0.7 * np.array([-s, c]))),
                         tuple(self.px(front - 1.2 * np.array([c, s]) - hw * 0.7 * np.array([-s, c]))), 2)
        if self.view is None:
            view = surf
        else:
            # the view may reach past the town's edge: what lies outside is drawn as a block
            view = self.view
            view.fill(BLOCK_FILL)
            cx, cy = self._follow(poses[0])
            view.blit(surf, (-cx, -cy))
        if hud is not None:
            self._draw_hud(view, hud.lines(distances[0]))
        return view

    def _follow(self, pose):
        """Top-left pixel of the follow camera's view for a car at ``pose`` (x_m, y_m, heading_rad).

        The camera aims at a point a quarter of the view ahead of the car, so that a car that
        drives sees the road in front of it, and it moves only when that point leaves the
        middle third of the view: a car that rocks on the spot moves in the picture.
        """
        x, y, h = pose
        lead = self.size[0] / self.scale / 4
        target = self.px([x + lead * math.cos(h), y + lead * math.sin(h)])
        size = np.array(self.size)
        if self.camera is None:
            cam = target - size // 2
        else:
            lo, hi = self.camera + size // 3, self.camera + size - size // 3
            cam = self.camera + np.minimum(target - lo, 0) + np.maximum(target - hi, 0)
        self.camera = cam
        return int(cam[0]), int(cam[1])

    def _draw_hud(self, surf, lines):
        """Write ``lines`` in a box at the top-left corner of ``surf``."""
        pg = self.pygame
        texts = [self.font.render(t, False, HUD_TEXT) for t in lines]
        pad, gap = 4, 2
        w = max(t.get_width() for t in texts) + 2 * pad
        h = sum(t.get_height() + gap for t in texts) + 2 * pad - gap
        box = pg.Surface((w, h), pg.SRCALPHA)
        box.fill(HUD_BOX)
        surf.blit(box, (0, 0))
        y = pad
        for t in texts:
            surf.blit(t, (pad, y))
            y += t.get_height() + gap

    def close(self):
        """Close the window if one is open (later ``draw`` calls return arrays); safe to call twice."""
        if self.window:
            self.pygame.display.quit()
            self.window = False


def surface_to_array(pg, surf):
    """A pygame Surface as a new (H, W, 3) uint8 RGB array, row by row as it is seen.

    For 8-, 24- and 32-bit surfaces (what qavoid draws on, and every common screen)
    ``pygame.image.tobytes`` gives the pixels in that order already: the same numbers as
    ``surfarray.array3d`` (which is (W, H, 3)) transposed, in a quarter of the time. For 12-,
    15- and 16-bit surfaces it leaves the low bits of each channel empty (white reads
    (248, 252, 248)), so those are read with ``array3d``, which scales them to 0..255.
    """
    if surf.get_bitsize() not in (8, 24, 32):
        return np.ascontiguousarray(pg.surfarray.array3d(surf).transpose(1, 0, 2))
    width, height = surf.get_size()
    rgb = bytearray(pg.image.tobytes(surf, "RGB"))  # a bytearray: the frame is writable, as a copy is
    return np.frombuffer(rgb, dtype=np.uint8).reshape(height, width, 3)


def save_png(frame, path):
    """Write an (H, W, 3) uint8 frame to a PNG file (pygame's image writer)."""
    pg = import_pygame()
    frame = np.asarray(frame)
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ValueError(f"frame must be an (H, W, 3) uint8 array, got shape {frame.shape} dtype {frame.dtype}")
    surf = pg.surfarray.make_surface(np.ascontiguousarray(frame.transpose(1, 0, 2)))
    pg.image.save(surf, os.fspath(path))


def save_gif(frames, path, fps=10):
    """Write a list of (H, W, 3) uint8 frames to an animated GIF (Pillow, which matplotlib brings).

    Every frame given is shown for ``1 / fps`` s (Pillow stores a run of identical frames as one
    frame shown for as long as the run). To show motion truthfully, pass
    every step's frame (at the World's 10 steps/s, ``fps=10`` is real time): keeping only every
    k-th step hides any motion that repeats every k steps, so a car that rocks FORWARD-REVERSE
    (period 2) looks frozen in a GIF of every other step.

    A GIF holds at most 256 colours. Frames with no more than that in all (the town's flat
    colours and the HUD's text: 8 of them) are written exactly, with one palette of their own
    colours; others are reduced by Pillow's median cut, frame by frame.
    """
    try:
        from PIL import Image
    except ImportError as exc:  # pragma: no cover
        raise ImportError("writing GIFs needs Pillow (installed with matplotlib): pip install pillow") from exc
    if len(frames) == 0:
        raise ValueError("frames must hold at least one frame, got none")
    arrays = [np.asarray(f, dtype=np.uint8) for f in frames]
    indexed = palette_indices(arrays)
    if indexed is None:
        images = [Image.fromarray(a) for a in arrays]
    else:
        indices, palette = indexed
        images = [Image.fromarray(i) for i in indices]
        for image in images:
            image.putpalette(palette.tobytes())  # an "L" image with a palette becomes "P"
    images[0].save(os.fspath(path), save_all=True, append_images=images[1:],
                   duration=int(round(1000 / fps)), loop=0, optimize=False)


def palette_indices(frames, limit=256):
    """Frames (H, W, 3) uint8 as indices into one palette of their colours, or None.

    Returns ``(indices, palette)``: a (H, W) uint8 array per frame, and the (k, 3) uint8
    colours (k <= ``limit`` <= 256), frame by frame: the colours a frame brings, sorted, after
    those of the frames before it (so an index never changes); None when the frames hold
    more than ``limit`` colours in all, or a frame is not (H, W, 3) uint8. Each pixel's colour is
    looked up in a table of all 2**24 colours (32 MB of address space, of which only the pages
    of the colours met are ever touched), about ten times faster than Pillow's median cut
    of the same frame.
    """
    if not 1 <= limit <= 256:
        raise ValueError(f"limit must be in 1..256 (a GIF's palette), got {limit}")
    slot_of = np.zeros(1 << 24, dtype=np.uint16)  # colour 0xRRGGBB -> its index + 1 (0: not met yet)
    colours = np.empty(0, dtype=np.uint32)        # in order of first appearance
    indices = []
    for f in frames:
        if f.ndim != 3 or f.shape[2] != 3 or f.dtype != np.uint8:
            return None
        packed = (f[..., 0].astype(np.uint32) << 16) | (f[..., 1].astype(np.uint32) << 8) | f[..., 2]
        slot = slot_of[packed]
        if not slot.all():                        # new colours join the palette at its end
            new = np.unique(packed[slot == 0])
            if len(colours) + len(new) > limit:
                return None
            slot_of[new] = np.arange(len(colours) + 1, len(colours) + len(new) + 1)
            colours = np.concatenate([colours, new])
            slot = slot_of[packed]
        index = slot.astype(np.uint8)             # index + 1, modulo 256 ...
        index -= 1                                # ... so index 255 (slot 256 -> 0) wraps back
        indices.append(index)
    palette = np.stack([colours >> 16, (colours >> 8) & 255, colours & 255], axis=1).astype(np.uint8)
    return indices, palette
