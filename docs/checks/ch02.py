"""Checks for chapter 2 (tabular Q-learning): the TD update and the number of discrete states."""
import numpy as np

from checks import check, missing
from qavoid import QTable


@check("q_update")
def check_q_update(my_update, transitions=500, alpha=0.3, gamma=0.8):
    """Run ``my_update(q, s, a, r, s_next, terminated, alpha, gamma)`` beside QTable.update on random transitions."""
    rng = np.random.default_rng(7)
    mine, lib = np.zeros((6, 4)), QTable(6, 4, alpha=alpha, gamma=gamma)
    for i in range(transitions):
        s, a, s2 = int(rng.integers(6)), int(rng.integers(4)), int(rng.integers(6))
        r, done = float(rng.normal()), bool(rng.random() < 0.2)
        before = mine[s, a]
        error = my_update(mine, s, a, r, s2, done, alpha, gamma)
        if missing(error, "the TD error your function returns"):
            return False, missing(error, "the TD error your function returns")
        expected = lib.update(s, a, r, s2, done)
        if not np.isclose(error, expected):
            return False, (f"transition {i} (s={s}, a={a}, r={r:.3f}, s'={s2}, terminated={done}): your TD error "
                           f"is {float(error):.4f}, expected {float(expected):.4f}"
                           + ("; a terminal step has no next value" if done else ""))
        if not np.allclose(mine, lib.q):
            return False, (f"transition {i}: the TD error is right but q[{s}, {a}] went from {before:.4f} to "
                           f"{mine[s, a]:.4f}, expected {lib.q[s, a]:.4f}: update q in place, by alpha * error")
    return True, f"same TD errors and same table as QTable.update over {transitions} random transitions, crashes included"


@check("n_states")
def check_n_states(answer, sensors=5, edges=(3.0, 8.0)):
    """The number of states of ``sensors`` sensors, each binned by ``edges``; checked by enumerating them."""
    if missing(answer, "my_answer"):
        return False, missing(answer, "my_answer")
    bins = len(edges) + 1
    # count by brute force: every combination of one bin per sensor is one state
    count = len({tuple(c) for c in np.ndindex(*(bins,) * sensors)})
    if answer != count:
        return False, (f"{answer} is not it: {len(edges)} edges cut each sensor's range into {bins} bins, "
                       f"and every sensor's bin can combine with every other's")
    return True, f"{count} = {bins} ** {sensors}: {len(edges)} edges give {bins} bins per sensor"
