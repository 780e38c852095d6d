"""Speed of drawing a GIF: the frames of a drive, then the file, against Pillow's median cut.

Run ``python benchmarks/bench_render.py`` (``--quick`` for fewer repeats). It draws the frames
of ``Rocking`` on the test town with the HUD and the follow camera (what ``qavoid render
--gif`` and ``qavoid reproduce`` write), then writes them two ways, alternately, best of the
repeats in CPU time:

* ``save_gif``: one exact palette of the frames' own colours (:func:`qavoid.render.palette_indices`);
* Pillow's median cut of every frame, which is what ``save_gif`` did before, and still does for
  frames of more than 256 colours.

Both GIFs are decoded and compared with the frames, pixel for pixel. It also times
``surface_to_array`` (``pygame.image.tobytes``) against ``surfarray.array3d`` turned and copied.
"""
import argparse
import os
import platform
import tempfile
import time

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import numpy as np  # noqa: E402

from qavoid import World  # noqa: E402
from qavoid.figures import agent_frames  # noqa: E402
from qavoid.policies import Rocking  # noqa: E402
from qavoid.render import import_pygame, save_gif, surface_to_array  # noqa: E402


def cpu_best(fn, repeats):
    best = float("inf")
    for _ in range(repeats):
        t = time.process_time()
        fn()
        best = min(best, time.process_time() - t)
    return best


def decoded(path):
    from PIL import Image, ImageSequence

    with Image.open(path) as image:
        return [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(image)]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="3 repeats instead of 7")
    parser.add_argument("--steps", type=int, default=100, help="steps of the drive (frames - 1)")
    args = parser.parse_args()
    repeats = 3 if args.quick else 7
    from PIL import Image

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"Python {platform.python_version()}, numpy {np.__version__}")
    agent = Rocking.for_world(World(sensors=7))
    frames = []

    def draw():
        frames[:] = agent_frames(agent, sensors=7, steps=args.steps)

    t_draw = cpu_best(draw, repeats)
    colours = len(np.unique(np.concatenate([f.reshape(-1, 3) for f in frames]), axis=0))
    print(f"{len(frames)} frames of {frames[0].shape[1]} x {frames[0].shape[0]} px, {colours} colours: "
          f"drawn in {t_draw * 1e3:.0f} ms")
    with tempfile.TemporaryDirectory() as tmp:
        exact, cut = os.path.join(tmp, "exact.gif"), os.path.join(tmp, "cut.gif")

        def median_cut():
            images = [Image.fromarray(f) for f in frames]
            images[0].save(cut, save_all=True, append_images=images[1:], duration=100, loop=0, optimize=False)

        times = {"save_gif": [], "median cut": []}
        for _ in range(repeats):   # alternately
            times["save_gif"].append(cpu_best(lambda: save_gif(frames, exact), 1))
            times["median cut"].append(cpu_best(median_cut, 1))
        for path in (exact, cut):
            same = all(np.array_equal(a, b) for a, b in zip(decoded(path), frames))
            print(f"  {os.path.basename(path)}: decodes to the frames exactly: {same}")
        a, b = min(times["save_gif"]), min(times["median cut"])
        print(f"writing the GIF: save_gif {a * 1e3:.0f} ms, Pillow's median cut {b * 1e3:.0f} ms: {b / a:.1f}x")

    pg = import_pygame()
    surf = pg.Surface(frames[0].shape[1::-1])
    pg.surfarray.blit_array(surf, frames[-1].transpose(1, 0, 2))
    n = 200
    t_new = cpu_best(lambda: [surface_to_array(pg, surf) for _ in range(n)], repeats) / n
    t_old = cpu_best(lambda: [np.ascontiguousarray(pg.surfarray.array3d(surf).transpose(1, 0, 2))
                              for _ in range(n)], repeats) / n
    print(f"a frame from its surface: tobytes {t_new * 1e6:.0f} us, array3d turned {t_old * 1e6:.0f} us: "
          f"{t_old / t_new:.1f}x")


if __name__ == "__main__":
    main()
