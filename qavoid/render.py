"""Drawing the town with pygame, off-screen by default, and writing PNG frames and GIFs.

The colours are the paper's (Figs. 3 and 5): a blue car, red static obstacles, a green
roundabout and black road borders; the sensor rays are drawn in orange, ending where they
hit. Drawing happens on a plain ``pygame.Surface``, which needs no display; only
``window=True`` (the World's ``render_mode="human"``) opens one.
"""

import os

import numpy as np

BACKGROUND = (255, 255, 255)   # road surface
BLOCK_FILL = (205, 205, 205)   # city blocks
BORDER = (0, 0, 0)             # kerbs and walls
OBSTACLE = (220, 30, 30)       # parked cars, bins
ROUNDABOUT = (40, 170, 60)     # the island
CAR = (30, 80, 230)            # the learning car
RAY = (255, 150, 0)
TRAFFIC = (150, 70, 200)       # other cars (purple), World option traffic
PEDESTRIAN = (0, 160, 170)     # pedestrians (teal), World option pedestrians


def _pygame():
    try:
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import pygame
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("rendering needs pygame: pip install pygame") from exc
    return pygame


class Renderer:
    """Draws a :class:`~qavoid.layouts.Layout` with cars and their sensor rays.

    ``draw(poses (N, 3), sensor_angles (S,), distances (N, S), car_length, car_width)``
    returns an (H, W, 3) uint8 array, or None with ``window=True`` (it shows the frame).
    """

    def __init__(self, layout, px_per_m=4.0, window=False, fps=10, margin_m=3.0):
        self.pygame = pg = _pygame()
        self.layout = layout
        self.scale = float(px_per_m)
        x0, y0, x1, y1 = layout.bounds
        self.origin = (x0 - margin_m, y1 + margin_m)  # world point at the top-left pixel
        self.size = (int(round((x1 - x0 + 2 * margin_m) * self.scale)),
                     int(round((y1 - y0 + 2 * margin_m) * self.scale)))
        self.window = window
        self.fps = fps
        if window:
            pg.display.init()
            self.screen = pg.display.set_mode(self.size)
            pg.display.set_caption(f"qavoid - {layout.name}")
            self.clock = pg.time.Clock()
        self.surface = pg.Surface(self.size)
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
        surf = pg.Surface(self.size)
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

    def draw(self, poses, sensor_angles, distances, car_length, car_width, movers=None, n_traffic=0,
             mover_size=(4.2, 1.7, 0.3)):
        """Draw the town with N cars and their sensor rays; return the frame, or show it.

        ``poses`` (N, 3) float: ``x_m, y_m, heading_rad`` of each car's centre.
        ``sensor_angles`` (S,) float array: ray angles in radians relative to the heading.
        ``distances`` (N, S) float: length in metres of each ray, measured from the middle of the
        car's front bumper (where the rays are drawn from). ``car_length`` and ``car_width`` are
        in metres. ``movers`` (M, 3): poses of moving obstacles, the first ``n_traffic`` of
        them cars (``mover_size[:2]`` long and wide, in purple), the rest pedestrians
        (circles of radius ``mover_size[2]``, in teal).

        Returns an (H, W, 3) uint8 RGB array (``(W, H) == self.size``), or None when the renderer
        has a window: then the frame is shown and the call waits to keep to ``fps`` frames/s.
        """
        pg = self.pygame
        surf = self.surface
        surf.blit(self.background, (0, 0))
        hl, hw = car_length / 2, car_width / 2
        local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
        if movers is not None:
            ml, mw, mr = mover_size
            box = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * [ml / 2, mw / 2]
            for k, (x, y, h) in enumerate(movers):
                if k < n_traffic:
                    c, s = np.cos(h), np.sin(h)
                    pg.draw.polygon(surf, TRAFFIC, [tuple(p) for p in
                                                    self.px(box @ np.array([[c, s], [-s, c]]) + [x, y])])
                else:
                    pg.draw.circle(surf, PEDESTRIAN, tuple(self.px([x, y])), max(2, int(round(mr * self.scale))))
        for (x, y, h), dist in zip(poses, distances):
            c, s = np.cos(h), np.sin(h)
            corners = local @ np.array([[c, s], [-s, c]]) + np.array([x, y])
            front = np.array([x + hl * c, y + hl * s])
            ends = front + dist[:, None] * np.stack([np.cos(h + sensor_angles),
                                                     np.sin(h + sensor_angles)], axis=1)
            f = tuple(self.px(front))
            for e in self.px(ends):
                pg.draw.line(surf, RAY, f, tuple(e), 1)
                pg.draw.circle(surf, RAY, tuple(e), 2)
            pg.draw.polygon(surf, CAR, [tuple(p) for p in self.px(corners)])
            # a white windscreen mark shows which way the car faces
            pg.draw.line(surf, BACKGROUND, tuple(self.px(front - 1.2 * np.array([c, s]) + hw * 0.7 * np.array([-s, c]))),
                         tuple(self.px(front - 1.2 * np.array([c, s]) - hw * 0.7 * np.array([-s, c]))), 2)
        if self.window:
            self.screen.blit(surf, (0, 0))
            pg.event.pump()
            pg.display.flip()
            self.clock.tick(self.fps)
            return None
        # surfarray gives (W, H, 3); frames are (H, W, 3)
        return np.ascontiguousarray(pg.surfarray.array3d(surf).transpose(1, 0, 2))

    def close(self):
        """Close the window if one is open (later ``draw`` calls return arrays); safe to call twice."""
        if self.window:
            self.pygame.display.quit()
            self.window = False


def save_png(frame, path):
    """Write an (H, W, 3) uint8 frame to a PNG file (pygame's image writer)."""
    pg = _pygame()
    frame = np.asarray(frame)
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ValueError(f"frame must be an (H, W, 3) uint8 array, got shape {frame.shape} dtype {frame.dtype}")
    surf = pg.surfarray.make_surface(np.ascontiguousarray(frame.transpose(1, 0, 2)))
    pg.image.save(surf, os.fspath(path))


def save_gif(frames, path, fps=10):
    """Write a list of (H, W, 3) uint8 frames to an animated GIF (Pillow, which matplotlib brings)."""
    try:
        from PIL import Image
    except ImportError as exc:  # pragma: no cover
        raise ImportError("writing GIFs needs Pillow (installed with matplotlib): pip install pillow") from exc
    if len(frames) == 0:
        raise ValueError("frames must hold at least one frame, got none")
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    images[0].save(os.fspath(path), save_all=True, append_images=images[1:],
                   duration=int(round(1000 / fps)), loop=0, optimize=False)
