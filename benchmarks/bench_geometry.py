"""Speed of ray casting and box collisions on a ~700-segment town (prints numbers, asserts none).

Run ``python benchmarks/bench_geometry.py`` (``--quick`` for fewer repeats). Compares the
all-pairs formula with the grid-indexed :class:`qavoid.geometry.Scene`, checks that they
agree, and times the World's per-step calls: one car with 21 rays (7 sensors x a 3-ray
cone) and one car's collision test, then 256 cars at once (21 rays, and the 17 distinct
ones, given as angles to ``Scene.cast`` and as one fan to ``Scene.cast_fan``).
"""

import argparse
import os
import platform
import time

import numpy as np

from qavoid.geometry import cast_rays_allpairs
from qavoid.scene import Scene

SENSORS_DEG = np.array([0, 45, -45, 60, -60, 75, -75])
CONE_DEG = np.array([-7.5, 0.0, 7.5])
CAR_LENGTH, CAR_WIDTH = 4.5, 1.9


def build_town(blocks=6, block=60.0, road=14.0, cars_per_side=4, seed=0):
    """A town of ``blocks`` x ``blocks`` chamfered blocks, parked cars and circles.

    Returns (segments (S, 4), circles (C, 3), kinds (S,), circle kinds (C,), road points
    sampler). With the defaults: 288 block + 4 border + 416 car segments = 708, 20 circles.
    """
    rng = np.random.default_rng(seed)
    pitch = block + road
    segs, kinds = [], []

    def polygon(points, kind):
        for (x1, y1), (x2, y2) in zip(points, np.roll(points, -1, axis=0)):
            segs.append((x1, y1, x2, y2))
            kinds.append(kind)

    chamfer = 4.0
    for i in range(blocks):
        for j in range(blocks):
            x0, y0 = road + i * pitch, road + j * pitch
            x1, y1 = x0 + block, y0 + block
            polygon(np.array([(x0 + chamfer, y0), (x1 - chamfer, y0), (x1, y0 + chamfer),
                              (x1, y1 - chamfer), (x1 - chamfer, y1), (x0 + chamfer, y1),
                              (x0, y1 - chamfer), (x0, y0 + chamfer)]), 0)
    size = road + blocks * pitch
    polygon(np.array([(0, 0), (size, 0), (size, size), (0, size)]), 0)
    # parked cars along the south and west kerbs of the blocks (random blocks)
    n_cars = 0
    while n_cars < 104:
        i, j = rng.integers(blocks, size=2)
        x0, y0 = road + i * pitch, road + j * pitch
        for k in range(cars_per_side):
            along = 8 + k * 12 + rng.uniform(-1, 1)
            if rng.random() < 0.5:       # south kerb, car along x
                cx, cy, heading = x0 + along, y0 - 1.2, 0.0
            else:                        # west kerb, car along y
                cx, cy, heading = x0 - 1.2, y0 + along, np.pi / 2
            c, s = np.cos(heading), np.sin(heading)
            corners = np.array([(-2.25, -0.95), (2.25, -0.95), (2.25, 0.95), (-2.25, 0.95)])
            polygon(corners @ np.array([[c, s], [-s, c]]) + (cx, cy), 1)
            n_cars += 1
    # roundabouts at 10 junctions, 10 small bollards at random kerbs
    jx = road / 2 + rng.choice(blocks + 1, 10) * pitch
    jy = road / 2 + rng.choice(blocks + 1, 10) * pitch
    circles = [(x, y, 3.0) for x, y in zip(jx, jy)]
    circles += [(road + i * pitch + rng.uniform(0, block), road + j * pitch - 0.6, 0.4)
                for i, j in rng.integers(blocks, size=(10, 2))]
    circles = np.array(circles)
    return (np.array(segs), circles, np.array(kinds), np.array([1] * 10 + [1] * 10), size,
            pitch, road)


def road_poses(n, size, pitch, road, rng):
    """n random car poses (centres (n, 2), headings (n,)) on the town's roads."""
    along = rng.uniform(road, size - road, n)
    lane = rng.integers(0, round((size - road) / pitch) + 1, n) * pitch + rng.uniform(3, road - 3, n)
    vertical = rng.random(n) < 0.5
    centres = np.where(vertical[:, None], np.c_[lane, along], np.c_[along, lane])
    headings = np.where(vertical, np.pi / 2, 0.0) + rng.normal(0, 0.3, n) + np.pi * (rng.random(n) < 0.5)
    return centres, headings


def _time(fn, repeats, number):
    """Best over ``repeats`` of the mean time of ``number`` calls, in seconds, as
    (wall time by perf_counter, CPU time by process_time). On a shared machine the best
    run is the least disturbed one, and CPU time leaves out waiting for a core."""
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        for _ in range(number):
            fn()
        wall.append((time.perf_counter() - w0) / number)
        cpu.append((time.process_time() - c0) / number)
    return min(wall), min(cpu)


def _index_stats(scene):
    """The Scene's grid shape and ray candidates per cell (widest, mean; segments, circles).

    benchmarks/side_by_side.py runs this file against other checkouts too; a Scene without
    the public ``grid`` and ``ray_lists`` keeps them as ``_shape`` and ``_ray_seg``... arrays.
    """
    if hasattr(scene, "ray_lists"):
        shape, (seg, seg_n, circ, circ_n) = scene.grid.shape, scene.ray_lists
    else:
        shape = scene._shape
        seg, seg_n, circ, circ_n = scene._ray_seg, scene._ray_seg_n, scene._ray_circ, scene._ray_circ_n
    return {"grid": shape, "ray_candidates_max": (seg.shape[1], circ.shape[1]),
            "ray_candidates_mean": (float(seg_n.mean()), float(circ_n.mean()))}


def run(quick=False):
    """Run the benchmark; return a dict of the measured numbers (seconds, rays/s, ...)."""
    reps = 3 if quick else 7
    segs, circs, kinds, ckinds, size, pitch, road = build_town()
    rng = np.random.default_rng(1)
    max_range = 30.0
    t0 = time.perf_counter()
    scene = Scene(segs, circs, max_range, segment_kind=kinds, circle_kind=ckinds)
    build_s = time.perf_counter() - t0
    centres, headings = road_poses(256, size, pitch, road, rng)
    angles7 = headings[:, None] + np.radians(SENSORS_DEG)
    angles21 = (angles7[:, :, None] + np.radians(CONE_DEG)).reshape(256, -1)
    # the same fan without repeated directions (the +-45/60/75 cones overlap): 17 rays
    angles17 = headings[:, None] + np.radians(np.unique(SENSORS_DEG[:, None] + CONE_DEG))

    ref = cast_rays_allpairs(centres, angles7, segs, circs, max_range)
    got = scene.cast(centres, angles7)
    got21 = scene.cast(centres, angles21)
    ref21 = cast_rays_allpairs(centres, angles21, segs, circs, max_range)
    one = np.concatenate([scene.cast(centres[i:i + 1], angles21[i:i + 1]) for i in range(256)])
    ref17 = cast_rays_allpairs(centres, angles17, segs, circs, max_range)
    offsets17 = np.radians(np.unique(SENSORS_DEG[:, None] + CONE_DEG))
    fan17 = scene.cast_fan(centres, headings, offsets17)
    max_diff = float(max(np.abs(ref - got).max(), np.abs(ref21 - got21).max(),
                         np.abs(ref21 - one).max(),
                         np.abs(ref17 - scene.cast(centres, angles17)).max(),
                         np.abs(ref17 - fan17).max()))

    t_all, _ = _time(lambda: cast_rays_allpairs(centres, angles7, segs, circs, max_range), reps, 2)
    t_scene, _ = _time(lambda: scene.cast(centres, angles7), reps, 10)
    offsets7 = np.radians(SENSORS_DEG).astype(float)
    max_diff = max(max_diff, float(np.abs(ref - scene.cast_fan(centres, headings, offsets7)).max()))
    t_fan, _ = _time(lambda: scene.cast_fan(centres, headings, offsets7), reps, 10)
    rays = angles7.size
    # one car per call, as World.step does: cycle through the 256 road poses
    cars = [(centres[i:i + 1], angles21[i:i + 1], headings[i:i + 1]) for i in range(256)]

    def cast_each():
        for o1, a1, _ in cars:
            scene.cast(o1, a1)

    def collide_each():
        for o1, _, h1 in cars:
            scene.collide_boxes(o1, h1, CAR_LENGTH, CAR_WIDTH)

    n_small = 2 if quick else 8
    t_cast1 = np.array(_time(cast_each, reps, n_small)) / len(cars)
    t_box1 = np.array(_time(collide_each, reps, n_small)) / len(cars)
    t_cast256 = np.array(_time(lambda: scene.cast(centres, angles21), reps, 20))
    t_cast256_17 = np.array(_time(lambda: scene.cast(centres, angles17), reps, 20))
    t_fan256_17 = np.array(_time(lambda: scene.cast_fan(centres, headings, offsets17), reps, 20))
    t_box256 = np.array(_time(lambda: scene.collide_boxes(centres, headings, CAR_LENGTH, CAR_WIDTH),
                              reps, 50))
    crashed = scene.collide_boxes(centres, headings, CAR_LENGTH, CAR_WIDTH)
    return {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
                   f"load average {os.getloadavg()[0]:.1f}",
        "numpy": np.__version__,
        "segments": len(segs), "circles": len(circs), **_index_stats(scene),
        "build_s": build_s,
        "allpairs_rays_per_s": rays / t_all, "scene_rays_per_s": rays / t_scene,
        "speedup": t_all / t_scene, "max_abs_diff": max_diff,
        "fan_rays_per_s": rays / t_fan, "fan_speedup": t_all / t_fan,
        # (wall, cpu) microseconds per call
        "cast_1x21_us": tuple(t_cast1 * 1e6), "collide_1_us": tuple(t_box1 * 1e6),
        "cast_256x21_us": tuple(t_cast256 * 1e6), "collide_256_us": tuple(t_box256 * 1e6),
        "cast_256x17_us": tuple(t_cast256_17 * 1e6), "fan_256x17_us": tuple(t_fan256_17 * 1e6),
        "boxes_touching": int((crashed >= 0).sum()),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    print_report(run(quick=parser.parse_args().quick))


def print_report(r):
    """Print the numbers of :func:`run` as a few lines of text."""
    print(f"machine: {r['machine']}, numpy {r['numpy']}")
    print(f"town: {r['segments']} segments, {r['circles']} circles; grid {r['grid']}, "
          f"ray candidates per cell: max {r['ray_candidates_max']}, "
          f"mean ({r['ray_candidates_mean'][0]:.1f}, {r['ray_candidates_mean'][1]:.1f}) (segments, circles); "
          f"Scene built in {r['build_s'] * 1e3:.0f} ms")
    print(f"256 cars x 7 rays: all-pairs {r['allpairs_rays_per_s']:,.0f} rays/s, "
          f"Scene.cast {r['scene_rays_per_s']:,.0f} rays/s, speed-up {r['speedup']:.1f}x, "
          f"max |difference| {r['max_abs_diff']:.2e} m")
    print(f"the same 7-ray fans through Scene.cast_fan: {r['fan_rays_per_s']:,.0f} rays/s, "
          f"speed-up {r['fan_speedup']:.1f}x")
    for label, cast, box in (("1 car (mean over 256 road poses)", "cast_1x21_us", "collide_1_us"),
                             ("256 cars at once", "cast_256x21_us", "collide_256_us")):
        (cw, cc), (bw, bc) = r[cast], r[box]
        print(f"{label}: cast 21 rays {cw:.1f} us (cpu {cc:.1f}), collide_boxes {bw:.1f} us "
              f"(cpu {bc:.1f}), sum {cw + bw:.1f} us (cpu {cc + bc:.1f})")
    print(f"256 cars at once, 17 distinct rays (the overlapping cone rays once): cast "
          f"{r['cast_256x17_us'][0]:.1f} us (cpu {r['cast_256x17_us'][1]:.1f}), cast_fan "
          f"{r['fan_256x17_us'][0]:.1f} us (cpu {r['fan_256x17_us'][1]:.1f})")
    print(f"({r['boxes_touching']} of the 256 random road poses touch something)")


if __name__ == "__main__":
    main()
