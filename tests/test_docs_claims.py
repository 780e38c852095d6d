"""Numbers the chapters state in prose, computed again from the library and looked for in the text.

A code block's printed output cannot drift from the code (tests/test_docs.py runs it), but a
sentence that repeats one of its numbers, or a count the reader is told without a block, can.
Each test here computes one such claim in its own way (a formula solved by search, a drive
counted by hand, the paper's table summed) and checks that the chapter says exactly that.
Chapter 2's claims about its command-line run are in tests/test_docs.py, which reads them from
the chapter's own run rather than training the same Q-table twice.
"""
import math
import re
import sys

import numpy as np

from qavoid import Action, BatchWorld, World
from test_docs import DOCS, code_blocks, prose


def test_ch07_driving_then_a_crash_turns_positive_at_the_step_the_chapter_names():
    gamma = 0.95  # MLPQ's, as the chapter says
    value = lambda n: sum(5 * gamma**k for k in range(n)) + gamma**n * -500  # noqa: E731 - summed, not the closed form
    first = next(n for n in range(1, 1000) if value(n) > 0)
    text = prose("07-reward-design.md")
    assert f"sure of at least {first} crash-free steps" in text
    assert all(value(n) < 100 for n in range(1, 2000)), "the chapter says no drive that crashes reaches rocking's 100"
    assert f"{value(10):.1f}, {value(20):.1f}, {value(50):.1f} for driving 10, 20 and 50 steps" in text
    assert f"leaves only {value(50):.1f} of the 100" in text


def test_ch05_the_papers_mlp_rows_add_up_to_the_range_the_chapter_names():
    from qavoid.report import PAPER_TABLE2

    rows = [v for (agent, _), v in PAPER_TABLE2.items() if agent == "mlpq"]
    total = sorted(v["tp"] + v["fp"] + v["fn"] for v in rows)
    tp_fp = sorted(v["tp"] + v["fp"] for v in rows)
    text = prose("05-reproducing-the-paper.md")
    assert f"the MLP rows add up to between {total[0]:,} and {total[-1]:,}" in text
    assert f"their TP + FP to between {tp_fp[0]:,} and {tp_fp[-1]:,}" in text


def test_ch05_the_quick_threshold_is_the_papers_mlp_count_scaled_as_the_chapter_works_it_out():
    from qavoid.reproduce import ReproduceConfig
    from qavoid.results import PAPER_EVAL_STEPS, PAPER_TABLE2, whole_crashes

    quick = ReproduceConfig.quick()
    paper = PAPER_TABLE2[("mlpq", 7)]["fp"] + PAPER_TABLE2[("mlpq", 7)]["fn"]
    scaled = paper * quick.eval_steps / PAPER_EVAL_STEPS
    assert (f"{paper} x {quick.eval_steps:,} / {PAPER_EVAL_STEPS:,} = {scaled:.1f} is \"at most "
            f"{whole_crashes(paper, quick)}\" for `--quick`") in prose("05-reproducing-the-paper.md")


def test_ch01_cars_driving_straight_on_crash_as_many_times_as_the_chapter_says():
    cars = BatchWorld(layout="train", sensors=7, n_cars=32, seed=0)
    cars.reset()
    per_car = np.zeros(32, dtype=int)
    for _ in range(30):
        per_car += cars.step(np.full(32, int(Action.FORWARD)))[2]
    twice = int((per_car >= 2).sum())
    text = prose("01-world.md")
    assert f"{int((per_car > 0).sum())} of the 32 cars crash within 30 steps (30 m)" in text
    assert f"one of them twice ({per_car.sum()} crashes)" in text and twice == 1 and per_car.max() == 2


def test_ch01_and_ch00_cite_only_functions_that_exist():
    import qavoid.world as world_module

    text = prose("01-world.md")
    for name in re.findall(r"\(`?(_\w+)`? in qavoid/world\.py\)", text):
        assert hasattr(world_module, name), f"01-world.md cites {name} in qavoid/world.py, which has no such name"
    for cls, attr in re.findall(r"\b(World|BatchWorld)\.(_?[a-z]\w*)\b", text):
        owner = World if cls == "World" else BatchWorld
        assert hasattr(owner, attr), f"01-world.md cites {cls}.{attr}, which does not exist"


def test_ch08_the_walk_through_and_the_check_put_the_car_at_the_same_gap():
    # the walk-through's placement, by hand: 6 m bumper to bumper behind the first other car
    world = World(layout="train", sensors=7, seed=0, traffic=5)
    x, y, h = world.reset(seed=0)[1]["movers"][0]
    back = 6 + (world.car_length + 4.2) / 2
    world.reset(seed=0, options={"pose": (x - back * math.cos(h), y - back * math.sin(h), h)})
    steps = next(k for k in range(1, 100) if world.step(Action.FORWARD)[2])
    sys.path.insert(0, str(DOCS))
    from checks.ch08 import _behind_the_first_car

    same = _behind_the_first_car(6.0)
    assert np.allclose(same.pose, world.reset(seed=0, options={"pose": tuple(same.pose)})[1]["pose"])
    assert steps == 13  # what the check's verdict reports as driven from 6 m
    assert "6 m behind another car in its lane (bumper to bumper" in prose("08-moving-obstacles.md")


def _local_cluster_calls_outside_a_main_guard(source):
    """Line numbers of calls given scheduler="local:N" that do not sit under ``if __name__ == "__main__":``."""
    import ast

    tree = ast.parse(source)
    guarded = set()
    for node in ast.walk(tree):
        if (isinstance(node, ast.If) and isinstance(node.test, ast.Compare)
                and getattr(node.test.left, "id", None) == "__name__"):
            guarded |= {id(n) for n in ast.walk(node)}
    return [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Call) and id(n) not in guarded
            and any(k.arg == "scheduler" and isinstance(k.value, ast.Constant)
                    and str(k.value.value).startswith("local:") for k in n.keywords)]


def test_a_chapter_saved_as_one_script_starts_its_local_dask_workers_only_under_a_main_guard():
    # Dask's local workers import the script that started them: unguarded, they run the chapter again
    assert _local_cluster_calls_outside_a_main_guard('run_grid(c, "out", scheduler="local:2")') == [1]
    assert _local_cluster_calls_outside_a_main_guard(
        'if __name__ == "__main__":\n    run_grid(c, "out", scheduler="local:2")') == []
    for chapter in sorted(DOCS.glob("0*-*.md")):
        script = "\n".join(code_blocks(chapter))
        assert not _local_cluster_calls_outside_a_main_guard(script), f"{chapter.name}: scheduler='local:N' unguarded"
