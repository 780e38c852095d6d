"""Checks for chapter 8 (moving obstacles): time to contact from two readings, crashes by kind."""
import math

import numpy as np

from checks import check, missing
from qavoid import Action, BatchWorld, World
from qavoid.world import COLLISION_NAMES


def _behind_the_first_car(gap_m, seed=0):
    """A World with 5 other cars and our car placed ``gap_m`` metres (bumper to bumper) behind
    the first of them, in its lane, heading its way (the chapter's measured example)."""
    world = World(layout="train", seed=seed, traffic=5)
    x, y, h = world.reset(seed=seed)[1]["movers"][0]
    back = gap_m + (world.car_length + 4.2) / 2            # centre to centre: our 4.5 m, their 4.2 m
    world.reset(seed=seed, options={"pose": (x - back * math.cos(h), y - back * math.sin(h), h)})
    return world


@check("steps_to_contact")
def check_steps_to_contact(my_steps_to_contact, gaps_m=(6.0, 8.0, 11.25)):
    """Does ``my_steps_to_contact(now, before)`` predict when the car behind a slower one hits it?

    Hand cases first (falling, standing, opening), then the simulation: for each gap the car
    drives FORWARD behind the first other car of ``World(layout="train", seed=0, traffic=5)``;
    the prediction from the front readings of its first two steps must be within 2 steps of
    the crash the World reports ("vehicle").
    """
    probe = my_steps_to_contact(10.0, 11.0)
    if missing(probe, "the number of steps your function returns"):
        return False, missing(probe, "the number of steps your function returns")
    for now, before, expected in ((10.0, 11.0, 10.0), (6.0, 8.0, 3.0), (5.0, 5.0, math.inf), (5.0, 4.0, math.inf)):
        got = float(my_steps_to_contact(now, before))
        if not (got == expected or math.isclose(got, expected, rel_tol=1e-9)):
            hint = ("nothing closes in when the reading does not fall: the answer is inf"
                    if math.isinf(expected) else "the reading falls by (before - now) a step")
            return False, f"steps_to_contact(now={now}, before={before}) gave {got}, expected {expected}: {hint}"
    results = []
    for gap in gaps_m:
        world = _behind_the_first_car(gap)
        before = world.front_distance_m()
        world.step(Action.FORWARD)
        now = world.front_distance_m()
        predicted = 1 + float(my_steps_to_contact(now, before))   # the step already driven, then the rest
        steps, collision = 1, None
        while steps < 200:
            _, _, terminated, truncated, info = world.step(Action.FORWARD)
            steps += 1
            if terminated or truncated:
                collision = info["collision"]
                break
        if collision != "vehicle":
            return False, (f"from {gap:g} m behind, the car ended with {collision!r} after {steps} steps, not "
                           f"'vehicle': the example set-up changed (this is the check's fault, not yours)")
        if not abs(predicted - steps) <= 2:
            return False, (f"from {gap:g} m behind, readings {before:.2f} m then {now:.2f} m: you predicted contact "
                           f"after {predicted:.1f} steps, the World crashed after {steps}")
        results.append(f"{gap:g} m: {predicted:.1f} predicted, {steps} driven")
    return True, ("right on the hand cases, and within 2 steps of the World's crash into the car ahead from "
                  + "; ".join(results))


def crash_kinds(n_cars=64, steps=200, seed=0):
    """Crashes per kind (a dict name -> count) of random drivers in a BatchWorld with traffic."""
    world = BatchWorld(layout="train", sensors=7, n_cars=n_cars, seed=seed, traffic=10, pedestrians=10)
    rng = np.random.default_rng(seed)
    world.reset(seed=seed)
    counts = np.zeros(len(COLLISION_NAMES), dtype=np.int64)
    for _ in range(steps):
        _, _, _, _, info = world.step(rng.integers(0, 4, size=n_cars))
        counts += np.bincount(info["collision"].astype(np.int64), minlength=len(COLLISION_NAMES))
    return {COLLISION_NAMES[code]: int(c) for code, c in enumerate(counts) if code}


@check("crash_kinds")
def check_crash_kinds(my_counts):
    """Are ``my_counts`` (a dict such as ``{"obstacle": ..., "border": ..., "vehicle": ..., "pedestrian": ...}``)
    the crashes of the exercise's random drivers? Checked against a re-run of the same seeded drive."""
    if missing(my_counts, "my_counts"):
        return False, missing(my_counts, "my_counts")
    if not hasattr(my_counts, "keys"):
        return False, f"my_counts must be a dict from crash kind to count, got {type(my_counts).__name__}"
    expected = crash_kinds()
    wrong = {k: (my_counts.get(k), v) for k, v in expected.items() if my_counts.get(k) != v}
    if wrong:
        k, (got, want) = next(iter(wrong.items()))
        return False, (f"{len(wrong)} kind(s) differ, e.g. {k!r}: you counted {got}, the same seeded drive "
                       f"gives {want} (count info['collision'] codes 1-4 over every step)")
    return True, f"the same crashes by kind as a re-run of the drive: {expected}"
