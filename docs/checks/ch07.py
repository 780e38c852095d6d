"""Checks for chapter 7 (reward hacking and reward design): score a reward by what it pays each way of driving."""
import math

from checks import check, missing
from qavoid import Action, World
from qavoid.policies import LaneKeeper, Rocking

TIE = 1e-9  # a mean pay within this of 0 is 0: sums of floats such as 0.1 * k leave ~1e-15


def _moves(policy, steps=1_000):
    """(forward_m, turned_rad) of each crash-free step of ``policy`` driving the test town, 7 sensors, seed 1."""
    world = World(layout="test", sensors=7, seed=1)
    forward = {Action.FORWARD: world.speed, Action.REVERSE: -world.speed,
               Action.LEFT: world.speed, Action.RIGHT: world.speed}
    turned = {Action.FORWARD: 0.0, Action.REVERSE: 0.0, Action.LEFT: world.turn_rate, Action.RIGHT: world.turn_rate}
    obs, _ = world.reset(seed=1)
    moves = []
    for _ in range(steps):
        a = Action(policy.act(obs))
        obs, _, terminated, truncated, _ = world.step(a)
        if terminated or truncated:  # a crash costs -500 whatever the reward pays: not the student's part
            obs, _ = world.reset()
            continue
        moves.append((forward[a] * world.dt, turned[a] * world.dt))
    return moves, world


def _whole_cycles(rock_moves):
    """The rocking moves cut to whole forward-back pairs: as many steps forward as back.

    A rock is a two-step cycle; a drive cut at an odd number of steps (or at a restart) holds one
    forward step more than back, which would pay a reward that makes the cycle exactly 0 a
    little more than 0 a step.
    """
    ahead = [m for m in rock_moves if m[0] > 0]
    back = [m for m in rock_moves if m[0] < 0]
    n = min(len(ahead), len(back))
    return ahead[:n] + back[:n]


def _mean_pay(my_reward, moves):
    pays = [float(my_reward(f, t)) for f, t in moves]
    bad = [p for p in pays if not math.isfinite(p)]
    if bad:
        raise ValueError(f"your reward returned {bad[0]} for a step: a reward must be a finite number")
    return sum(pays) / len(pays)


@check("reward_design")
def check_reward_design(my_reward, margin=1.0):
    """Does ``my_reward(forward_m, turned_rad)`` pay the lane keeper's driving and not rocking, circling or standing?

    The behaviours are driven for real on the test town (the lane keeper tours it, rocking
    shuttles on the spot); circling at full lock and standing still are scored per step. A
    reward passes if driving earns more than ``margin`` a step on average, and rocking,
    circling and standing earn at most 0.
    """
    probe = my_reward(1.0, 0.0)
    if missing(probe, "the reward your function returns"):
        return False, missing(probe, "the reward your function returns")
    world = World(layout="test", sensors=7, seed=1)
    drive_moves, _ = _moves(LaneKeeper.for_world(world))
    rock_moves, _ = _moves(Rocking.for_world(world))
    pay = {
        "driving (the lane keeper)": _mean_pay(my_reward, drive_moves),
        "rocking on the spot": _mean_pay(my_reward, _whole_cycles(rock_moves)),
        "circling at full lock": float(my_reward(world.speed * world.dt, world.turn_rate * world.dt)),
        "standing still": float(my_reward(0.0, 0.0)),
    }
    table = ", ".join(f"{name} {round(value, 9) + 0.0:+.2f}" for name, value in pay.items())  # no -0.00
    drive = pay.pop("driving (the lane keeper)")
    gamed = [name for name, value in pay.items() if value > TIE]
    if gamed:
        worst = max(pay, key=pay.get)
        return False, (f"per crash-free step: {table}; {' and '.join(gamed)} {'earns' if len(gamed) == 1 else 'earn'} more than nothing, so an agent can "
                       f"collect reward without getting anywhere ({worst} pays {pay[worst]:+.2f} a step, and never crashes)")
    if drive <= margin:
        return False, (f"per crash-free step: {table}; driving earns only {drive:+.2f} a step (need more than "
                       f"{margin:g}): nothing much is worth the risk of the -500 crash")
    note = ("; rocking earns exactly 0, a tie with standing still: the chapter measured such a tie letting the "
            "MLP keep rocking (a margin below 0 is safer)" if abs(pay["rocking on the spot"]) <= TIE else "")
    return True, (f"per crash-free step: {table}: only driving pays, so the best an agent can do with this reward "
                  f"is drive (measured on 1,000 steps of each behaviour on the test town){note}")


@check("rocking_value")
def check_rocking_value(value, gamma=0.9, steps=2_000):
    """The discounted return of rocking (forward first) under the progress reward; checked by summing a real drive."""
    if missing(value, "my_value"):
        return False, missing(value, "my_value")
    world = World(layout="test", sensors=7, seed=1, reward="progress")
    world.reset(seed=1)
    total, k = 0.0, 0
    for k in range(steps):  # FORWARD, REVERSE, ... as World.step pays them; gamma**2000 is far below 1e-9
        _, r, terminated, truncated, _ = world.step(Action.FORWARD if k % 2 == 0 else Action.REVERSE)
        if terminated:
            raise RuntimeError("the rocking car crashed: pick another seed for this check")
        total += gamma**k * r
        if truncated:  # the episode's time limit: start again (what a step pays does not depend on where)
            world.reset()
    if abs(float(value) - total) <= 1e-6 * max(1.0, abs(total)):
        return True, (f"{total:.4f}: the sum of gamma**k * r_k over {steps:,} real steps of rocking agrees "
                      "with (5 + gamma * -20) / (1 - gamma**2)")
    return False, (f"{float(value):.4f} is not it: summing gamma**k * r_k over {steps:,} steps of rocking "
                   f"(+5, -20, +5, ...) gives {total:.4f}")
