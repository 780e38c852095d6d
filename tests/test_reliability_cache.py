"""Cache records that are valid JSON but wrong are named, warned about and retrained, never reported.

A tiny grid (a Q-table and an MLP, two seeds) is trained once; each test copies its cache,
damages one record the way a hand edit, a bad copy or another run's files would, and runs the
grid again: that run is retrained with a one-line warning naming the file and the field, the
others stay cached, and the next run finds everything cached (the damage is repaired, not met
on every re-run).
"""
import json
import shutil

import pytest

from qavoid import reproduce as rp

CONFIG = rp.ReproduceConfig(iterations=200, seeds=2, sensors=(3,), batch_sizes=(40,), buffer_sizes=(10_000,),
                            table2_batch_size=40, table2_buffer_size=10_000, eval_steps=50, gif_steps=5,
                            drive_study=False, curve_points=0)
SPECS = CONFIG.runs()  # qtable seed 0, mlpq seed 0, qtable seed 1, mlpq seed 1
MLP0, MLP1, Q0 = SPECS[1], SPECS[3], SPECS[0]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("grid")
    results, stats = rp.run_grid(CONFIG, str(out), jobs=1, log=lambda line: None)
    assert stats["trained"] == len(SPECS) and not stats["failed"]
    return out


@pytest.fixture
def cache(trained, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(trained, out)
    return out


def edit_record(out, spec, change):
    path = out / "runs" / f"{spec.key()}.json"
    record = json.loads(path.read_text())
    change(record, out / "runs")
    path.write_text(json.dumps(record))  # json writes NaN as NaN: still valid to json.load
    return path


def setter(*path, value):
    def change(record, runs):
        target = record
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
    return change


def deleter(*path):
    def change(record, runs):
        target = record
        for key in path[:-1]:
            target = target[key]
        del target[path[-1]]
    return change


def other_runs_record(record, runs):
    """Seed 1's record, its key and model renamed to seed 0's: a copy made by hand."""
    other = json.loads((runs / f"{MLP1.key()}.json").read_text())
    record.clear()
    record.update({**other, "key": MLP0.key(), "model": f"{MLP0.key()}.npz"})

DAMAGE = {
    "crashes -5": (setter("report", "crashes", value=-5), "report['crashes'] is -5"),
    "f1 NaN": (setter("report", "f1", value=float("nan")), "report['f1'] is nan"),
    "tp negative": (setter("report", "tp", value=-3), "Report.tp must be an integer >= 0"),
    "steps of another evaluation": (setter("report", "steps", value=7), "Report counts must add up"),
    "report without tp": (deleter("report", "tp"), "its 'report' has no ['tp']"),
    "record without report": (deleter("report"), "the record has no ['report']"),
    "record without train_s": (deleter("train_s"), "the record has no ['train_s']"),
    "train_s infinite": (setter("train_s", value=float("inf")), "its 'train_s' must be a finite number >= 0"),
    "loss curve with a string": (setter("loss_curve", value=[0.5, "x"]), "its 'loss_curve' must be a list of"),
    "loss_bin zero": (setter("loss_bin", value=0), "its 'loss_bin' must be an integer >= 1"),
    "report a list": (setter("report", value=[1, 2]), "its 'report' is a JSON list, not an object"),
    "another run's key": (setter("key", value="0123456789abcdef"), "the record is of run '0123456789abcdef'"),
    "another run's settings": (other_runs_record, "are not this run's"),
    "another model name": (setter("model", value="other.npz"), "its 'model' is 'other.npz'"),
    "an empty object": (lambda record, runs: record.clear(), "the record has no"),
}


@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_a_record_with_bad_fields_is_named_warned_about_and_retrained_once(cache, damage):
    change, says = DAMAGE[damage]
    path = edit_record(cache, MLP0, change)
    lines = []
    results, stats = rp.run_grid(CONFIG, str(cache), jobs=1, log=lines.append)
    assert (stats["cached"], stats["trained"], stats["failed"]) == (len(SPECS) - 1, 1, [])
    warnings = [line for line in lines if "warning" in line]
    assert len(warnings) == 1 and MLP0.key() in warnings[0] and str(path) in warnings[0], lines
    assert says in warnings[0], warnings[0]
    repaired = json.loads(path.read_text())
    rp.check_record(repaired, MLP0)  # what was written back is a good record
    assert all(r["report"]["crashes"] >= 0 for r in results)
    again = []
    results, stats = rp.run_grid(CONFIG, str(cache), jobs=1, log=again.append)
    assert stats["cached"] == len(SPECS) and not [line for line in again if "warning" in line]


def test_another_runs_model_under_this_key_is_retrained(cache):
    runs = cache / "runs"
    shutil.copy(runs / f"{MLP1.key()}.npz", runs / f"{MLP0.key()}.npz")  # seed 1's network as seed 0's
    lines = []
    results, stats = rp.run_grid(CONFIG, str(cache), jobs=1, log=lines.append)
    assert (stats["cached"], stats["trained"]) == (len(SPECS) - 1, 1)
    assert any("another run's model" in line and "'seed'" in line for line in lines), lines


def test_a_qtable_model_under_an_mlp_runs_key_is_retrained(cache):
    runs = cache / "runs"
    shutil.copy(runs / f"{Q0.key()}.npz", runs / f"{MLP0.key()}.npz")
    lines = []
    results, stats = rp.run_grid(CONFIG, str(cache), jobs=1, log=lines.append)
    assert (stats["cached"], stats["trained"]) == (len(SPECS) - 1, 1)
    assert any("holds a 'qtable'; expected 'mlpq'" in line for line in lines), lines


def test_every_record_the_grid_writes_passes_the_check(trained):
    for spec in SPECS:
        rp.check_record(json.loads((trained / "runs" / f"{spec.key()}.json").read_text()), spec)
