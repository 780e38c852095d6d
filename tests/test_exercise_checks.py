"""Every exercise's check, tried three ways: with the solution in docs/solutions/ (right), with the
wrong-but-plausible answers its chapter itself names (not yet, and the reason names that mistake),
and with a few typical wrong answers (not yet, with the mistake named).

The wrong answers are written here by hand, each as a student would write it; the reasons are
matched on the words that name the mistake, so that a check whose message points at the wrong
thing fails here.
"""
import functools
import math
import pathlib
import runpy
import sys

import numpy as np
import pytest

DOCS = pathlib.Path(__file__).resolve().parent.parent / "docs"
sys.path.insert(0, str(DOCS))  # the checks are imported as `checks`, as the chapters do

from checks import ch00, ch01, ch02, ch03, ch04, ch05, ch07, ch08, ch09  # noqa: E402
from qavoid import Action  # noqa: E402
from qavoid.report import PAPER_TABLE2  # noqa: E402


@functools.cache
def solution(stem):
    """The namespace of docs/solutions/<stem>.py after running it (its checks run too)."""
    return runpy.run_path(str(DOCS / "solutions" / f"{stem}.py"), run_name="solution")


def right(verdict):
    assert verdict.right, verdict.why
    return verdict


def not_yet(verdict, *words):
    """The verdict is "not yet" and its reason contains every one of ``words``."""
    assert not verdict.right, f"a wrong answer passed: {verdict.why}"
    for word in words:
        assert word in verdict.why, f"{word!r} not in the reason: {verdict.why}"
    return verdict


# chapter 0: the arc equations and the agent-environment loop

def test_ch00_predict_pose_solution_is_right_and_a_straight_line_for_reverse_is_caught():
    right(ch00.check_predict_pose(solution("00-install")["predict_pose"]))

    def reverse_goes_forward(pose, action, dt, speed, turn_rate):
        return solution("00-install")["predict_pose"](pose, 0 if action == Action.REVERSE else action, dt, speed, turn_rate)

    not_yet(ch00.check_predict_pose(reverse_goes_forward), "v for REVERSE")


def test_ch00_run_episode_solution_is_right():
    right(ch00.check_run_episode(solution("00-install")["run_episode"]))


def test_ch00_run_episode_that_ignores_truncated_is_told_the_time_limit_ends_an_episode():
    def until_crash(world, policy, seed):
        obs, info = world.reset(seed=seed)
        total, steps = 0.0, 0
        while True:
            obs, reward, terminated, truncated, info = world.step(policy(obs))
            total, steps = total + reward, steps + 1
            if terminated:  # truncated forgotten
                return total, steps, info["collision"]

    not_yet(ch00.check_run_episode(until_crash), "truncat", "max_steps")


def test_ch00_run_episode_that_drops_the_last_reward_or_miscounts_is_caught():
    def without_last_reward(world, policy, seed):
        obs, info = world.reset(seed=seed)
        total, steps, reward = 0.0, 0, 0.0
        while True:
            total += reward
            obs, reward, terminated, truncated, info = world.step(policy(obs))
            steps += 1
            if terminated or truncated:
                return total, steps, info["collision"]

    def one_step_short(world, policy, seed):
        ret, steps, collision = solution("00-install")["run_episode"](world, policy, seed)
        return ret, steps - 1, collision

    not_yet(ch00.check_run_episode(without_last_reward), "last one included")
    not_yet(ch00.check_run_episode(one_step_short))


# chapter 1: a ray against a circle, the turning circle

def test_ch01_solutions_are_right():
    right(ch01.check_ray_circle(solution("01-world")["ray_circle"]))
    right(ch01.check_turning_circle(solution("01-world")["predict"]))


def test_ch01_far_root_and_turning_the_wrong_way_are_caught():
    def far_root(px, py, angle, cx, cy, r):
        dx, dy, fx, fy = math.cos(angle), math.sin(angle), cx - px, cy - py
        b, g = fx * dx + fy * dy, fx * fx + fy * fy - r * r
        disc = b * b - g
        return None if disc < 0 or b < 0 else b + math.sqrt(disc)

    def centre_on_the_right(steps, v=10.0, w=1.5, dt=0.1):
        r, h = v / w, w * dt * steps
        return r * (1 - math.cos(h)), 70.0 + r * math.sin(h)

    not_yet(ch01.check_ray_circle(far_root), "you return", "expected")
    not_yet(ch01.check_turning_circle(centre_on_the_right), "to the car's left")


# chapter 2: the TD update, the number of states

def test_ch02_solutions_are_right():
    right(ch02.check_q_update(solution("02-q-learning")["my_update"]))
    right(ch02.check_n_states(3 ** 5))


def test_ch02_bootstrapping_past_a_crash_and_not_updating_in_place_are_caught():
    def bootstraps_after_crash(q, s, a, r, s_next, terminated, alpha, gamma):
        error = r + gamma * q[s_next].max() - q[s, a]
        q[s, a] += alpha * error
        return error

    def returns_error_only(q, s, a, r, s_next, terminated, alpha, gamma):
        return r + gamma * q[s_next].max() * (1 - terminated) - q[s, a]

    not_yet(ch02.check_q_update(bootstraps_after_crash), "a terminal step has no next value")
    not_yet(ch02.check_q_update(returns_error_only), "update q in place")


@pytest.mark.parametrize("answer", [4 ** 5, 3 * 5, 5 ** 3, 2 ** 5])
def test_ch02_state_counts_from_the_wrong_bins_or_a_sum_are_caught(answer):
    not_yet(ch02.check_n_states(answer), "3 bins")


# chapter 3: ReLU backward, the MSE gradient, momentum

def test_ch03_solutions_are_right():
    sol = solution("03-mlp")
    right(ch03.check_relu_backward(sol["relu_backward"]))
    right(ch03.check_mse_grad(sol["mse_grad"]))
    right(ch03.check_momentum(sol["momentum_steps"]))


@pytest.mark.parametrize("grad, words", [
    (lambda p, t: (p - t) / p.size, ("factor 2",)),
    (lambda p, t: 2 * (p - t), ("1 / pred.size",)),
    (lambda p, t: p - t, ("factor 2", "1 / pred.size")),
    (lambda p, t: 2 * (p - t) / len(p), ("rows",)),
    (lambda p, t: 2 * (t - p) / p.size, ("sign",)),
])
def test_ch03_mse_gradient_names_the_mistake_made(grad, words):
    verdict = not_yet(ch03.check_mse_grad(grad), *words)
    if words == ("factor 2",):
        assert "pred.size" not in verdict.why.split(":")[-1], verdict.why  # not blamed on the mean


def test_ch03_relu_and_momentum_mistakes_are_caught():
    not_yet(ch03.check_relu_backward(lambda dA, Z: dA * (Z >= -1)), "dA where Z > 0")

    def forgets_velocity(p, grads, lr, beta):
        for g in grads:
            p = p - lr * g
        return p

    def restarts_velocity(p, grads, lr, beta):
        for g in grads:
            v = beta * np.zeros_like(p) + g
            p = p - lr * v
        return p

    not_yet(ch03.check_momentum(forgets_velocity), "keep v")
    not_yet(ch03.check_momentum(restarts_velocity), "keep v")


# chapter 4: the (double) DQN target, and the target without a target network

def _target(pick, value, r, d, gamma, scale, bootstrap=True):
    next_value = value[np.arange(len(r)), np.argmax(pick, axis=1)]
    return scale * r + gamma * ((1 - d) if bootstrap else 1) * next_value


def test_ch04_solutions_are_right():
    right(ch04.check_td_target(solution("04-mlp-q-learning")["my_td_target"]))
    right(ch04.check_no_target_td(solution("04-mlp-q-learning")["no_target_td"]))


@pytest.mark.parametrize("target, words", [
    (lambda qo, qt, r, d, g, s, dbl: _target(qo if dbl else qt, qt, r, d, g, 1.0), ("not scaled",)),
    (lambda qo, qt, r, d, g, s, dbl: _target(qo if dbl else qt, qt, r, d, g, s, bootstrap=False), ("(1 - terminated)",)),
    (lambda qo, qt, r, d, g, s, dbl: _target(qo if dbl else qt, qt, r, d, 1.0, s), ("gamma",)),
    (lambda qo, qt, r, d, g, s, dbl: _target(qt, qt, r, d, g, s), ("double=True", "online network pick")),
    (lambda qo, qt, r, d, g, s, dbl: _target(qt, qo if dbl else qt, r, d, g, s), ("swapped",)),
    (lambda qo, qt, r, d, g, s, dbl: _target(qo, qo, r, d, g, s), ("online network values",)),
])
def test_ch04_td_target_names_the_mistake_made(target, words):
    verdict = not_yet(ch04.check_td_target(target), *words)
    if words == ("not scaled",):
        assert "double DQN" not in verdict.why, verdict.why


def test_ch04_no_target_td_names_the_mistake_made():
    not_yet(ch04.check_no_target_td(lambda q, r, d, g, s: _target(q, q, r, d, g, 1.0)), "not scaled")
    not_yet(ch04.check_no_target_td(lambda q, r, d, g, s: _target(q, q, r, d, g, s, bootstrap=False)),
            "(1 - terminated)")
    not_yet(ch04.check_no_target_td(lambda q, r, d, g, s: s * r + g * (1 - d) * q.mean(axis=1)), "max over a'")


# chapter 5: F1 and crashes, steps per crash, the rocking loophole

def test_ch05_solutions_are_right():
    solution("05-reproducing-the-paper")  # runs its three checks
    right(ch05.check_smallest_k(51))
    right(ch05.check_rocking_policy(solution("05-reproducing-the-paper")["Shuffle"]))


def test_ch05_smallest_k_one_off_either_way_is_caught():
    not_yet(ch05.check_smallest_k(50), "under 0.99")
    not_yet(ch05.check_smallest_k(52), "a smaller k does too")


def test_ch05_steps_per_crash_accepts_both_readings_the_background_gives():
    tp, fp, fn = (PAPER_TABLE2[("qtable", 3)][k] for k in ("tp", "fp", "fn"))
    assert (tp + fp, fp + fn) == (17_492, 760)  # the Background's own sum, by hand
    partition = right(ch05.check_steps_per_crash(17_891 / 760))   # 23.54: every step TP, FP or FN
    papers = right(ch05.check_steps_per_crash(23.0))              # 17,492 / 760, the paper's way
    assert "partition" in partition.why and "paper's way" in papers.why


@pytest.mark.parametrize("answer, words", [
    (17_131 / 760, ("leaves the crash steps out",)),
    (17_891 / 361, ("FP alone",)),
    (17_891 / 399, ("FN alone",)),
    (760 / 17_891, ("crashes per step",)),
    (17.0, ("divide the steps by the crashes",)),
])
def test_ch05_steps_per_crash_names_the_mistake_made(answer, words):
    not_yet(ch05.check_steps_per_crash(answer), *words)


def test_ch05_rocking_policy_that_only_drives_forward_is_caught():
    class Forward:
        def act(self, obs, explore=True):
            return int(Action.FORWARD)

    not_yet(ch05.check_rocking_policy(Forward), "reverses on 0%")


# chapter 7: reward design, the value of rocking

def test_ch07_solutions_are_right():
    solution("07-reward-design")
    right(ch07.check_rocking_value((5.0 + 0.9 * -20.0) / (1 - 0.9**2)))


def test_ch07_the_papers_reward_is_caught_for_paying_rocking():
    not_yet(ch07.check_reward_design(lambda forward_m, turned_rad: 5.0), "rocking on the spot", "more than nothing")


def test_ch07_a_reverse_cost_of_one_makes_rocking_exactly_zero_and_passes_with_the_tie_named():
    # 5 per metre forwards, a metre back costs the same 5, the turn's metre cancelled: rocking pairs pay 5 - 5 = 0
    verdict = right(ch07.check_reward_design(
        lambda f, t: 5.0 * ((f if f >= 0 else 1.0 * f) - (10.0 / 1.5) * t)))
    assert "rocking on the spot +0.00" in verdict.why and "tie" in verdict.why, verdict.why


def test_ch07_forward_pay_without_a_turn_cost_is_caught_for_paying_circling():
    not_yet(ch07.check_reward_design(lambda f, t: 5.0 * (f if f >= 0 else 4.0 * f)), "circling at full lock",
            "more than nothing")


def test_ch07_rocking_value_of_the_papers_reward_or_one_step_is_caught():
    not_yet(ch07.check_rocking_value(5.0 / (1 - 0.9)), "is not it")
    not_yet(ch07.check_rocking_value(5.0 + 0.9 * -20.0), "is not it")


# chapter 8: time to contact, crashes by kind

def test_ch08_solutions_are_right():
    sol = solution("08-moving-obstacles")
    right(ch08.check_steps_to_contact(sol["steps_to_contact"]))
    right(ch08.check_crash_kinds(sol["my_counts"]))


def test_ch08_time_to_contact_that_never_says_inf_or_inverts_the_rate_is_caught():
    not_yet(ch08.check_steps_to_contact(lambda now, before: now / (before - now) if before != now else 1e9),
            "expected inf")
    not_yet(ch08.check_steps_to_contact(lambda now, before: (before - now) / now), "falls by (before - now)")


def test_ch08_crash_counts_with_a_kind_missing_are_caught():
    counts = dict(solution("08-moving-obstacles")["my_counts"])
    counts["pedestrian"] = 0 if counts["pedestrian"] else 1
    not_yet(ch08.check_crash_kinds(counts), "'pedestrian'")


# -- chapter 9: towns to choose settings on, the generalization gap ---------------------------

def test_ch09_validation_seeds_solution_is_right_and_held_out_or_pool_towns_are_caught():
    assert ch09.check_validation_seeds(lambda n: list(range(500, 500 + n)))
    held = ch09.check_validation_seeds(lambda n: list(range(1000, 1000 + n)))
    assert not held and "held-out suite" in held.why
    pool = ch09.check_validation_seeds(lambda n: list(range(n)))
    assert not pool and "training pool" in pool.why
    repeated = ch09.check_validation_seeds(lambda n: [500] * n)
    assert not repeated and "distinct" in repeated.why
    outside = ch09.check_validation_seeds(lambda n: list(range(5000, 5000 + n)))
    assert not outside and "0-999" in outside.why


def test_ch09_gap_solution_is_right_and_the_typical_mistakes_are_named():
    def right(train, held, km):
        return sum(held) / (km * len(held)) - sum(train) / (km * len(train))

    assert ch09.check_generalization_gap(right)
    flipped = ch09.check_generalization_gap(lambda t, h, km: -right(t, h, km))
    assert not flipped and "sign" in flipped.why
    per_town = ch09.check_generalization_gap(lambda t, h, km: np.mean(h) - np.mean(t))
    assert not per_town and "crashes per town, not per km" in per_town.why
    one_town_km = ch09.check_generalization_gap(lambda t, h, km: sum(h) / km - sum(t) / km)
    assert not one_town_km and "km of all its towns" in one_town_km.why
