"""The grid's cache: a run's record and model in ``runs/``, written atomically, checked before reuse.

:func:`qavoid.reproduce.run_one` writes ``runs/<key>.json`` (:func:`write_json`) beside the
model ``runs/<key>.npz``; :func:`load_cached` gives that result back only when the record
(:func:`check_record`) and the model are what the run writes, so that a file cut short, edited
by hand or left by another run costs one retrained run, never a wrong number in the report.
"""
import json
import math
import os


def write_json(path, data):
    """Write ``data`` as JSON atomically (:func:`qavoid.atomic.atomic_write`): a half-written result never looks cached."""
    from qavoid.atomic import atomic_write

    text = json.dumps(data, indent=1, sort_keys=True)
    atomic_write(path, lambda f: f.write(text.encode()))


#: what every cached result holds (a record without them was cut short or written by hand)
_RESULT_KEYS = ("key", "label", "spec", "settings", "report", "loss_bin", "loss_curve", "model", "train_s", "eval_s")
#: the evaluation counts a Report is built from; every other number of a record's report follows from them
_REPORT_COUNTS = ("steps", "tp", "fp", "fn", "distance_km", "reverse_steps", "truncations", "cells_visited",
                  "vehicle_crashes", "pedestrian_crashes")


def check_record(result, spec):
    """Refuse (``ValueError`` naming the field) a cached result that is not what :func:`qavoid.reproduce.run_one` wrote for ``spec``.

    Valid JSON is not enough: the record must be a dict with every field, of run ``spec``
    (its key and settings), with a report whose counts make a valid
    :class:`~qavoid.evaluation.Report` of ``spec.eval_steps`` steps and whose scores are the
    ones those counts give (a hand-edited ``crashes: -5`` or ``f1: NaN`` is refused), a loss
    curve of finite numbers or nulls, and times that are finite and >= 0.
    """
    from qavoid.evaluation import Report

    if not isinstance(result, dict):
        raise ValueError(f"the record is a JSON {type(result).__name__}, not an object")
    missing = [k for k in _RESULT_KEYS if k not in result]
    if missing:
        raise ValueError(f"the record has no {missing}")
    key = spec.key()
    if result["key"] != key:
        raise ValueError(f"the record is of run {result['key']!r}, not {key!r}")
    if _plain_json(result["settings"]) != _plain_json(spec.settings()) or \
            _plain_json(result["spec"]) != _plain_json(spec.settings()["run"]):
        raise ValueError("its 'settings' or 'spec' are not this run's (another run's record under this key)")
    expected_model = None if spec.is_baseline else f"{key}.npz"
    if result["model"] != expected_model:
        raise ValueError(f"its 'model' is {result['model']!r}, expected {expected_model!r}")
    report = result["report"]
    if not isinstance(report, dict):
        raise ValueError(f"its 'report' is a JSON {type(report).__name__}, not an object")
    absent = [k for k in _REPORT_COUNTS if k not in report]
    if absent:
        raise ValueError(f"its 'report' has no {absent}")
    try:
        rebuilt = Report(**{k: report[k] for k in _REPORT_COUNTS}).to_dict()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"its 'report' is not a valid evaluation: {exc}") from None
    if rebuilt["steps"] != spec.eval_steps:
        raise ValueError(f"its 'report' counts {rebuilt['steps']} steps, the run evaluates {spec.eval_steps}")
    for name, value in rebuilt.items():
        given = report.get(name, value)
        if not _same_number(given, value):
            raise ValueError(f"its report[{name!r}] is {given!r}, but its counts give {value!r}")
    bin_size = result["loss_bin"]
    if type(bin_size) is not int or bin_size < 1:
        raise ValueError(f"its 'loss_bin' must be an integer >= 1, got {bin_size!r}")
    curve = result["loss_curve"]
    if not isinstance(curve, list) or not all(v is None or (type(v) in (int, float) and math.isfinite(v))
                                              for v in curve):
        raise ValueError("its 'loss_curve' must be a list of finite numbers and nulls")
    for name in ("train_s", "eval_s"):
        value = result[name]
        if type(value) not in (int, float) or not math.isfinite(value) or value < 0:
            raise ValueError(f"its {name!r} must be a finite number >= 0, got {value!r}")


def _check_model(path, spec):
    """Refuse a cached model file that does not load or is not the model ``spec`` trains."""
    from qavoid.models import load_agent, model_sensors

    agent = load_agent(path, kind=spec.agent)
    settings = agent.config.to_dict()
    if spec.agent == "qtable":
        settings["n_actions"] = agent.n_actions
    if _plain_json(settings) != _plain_json(spec.agent_settings()):
        differ = sorted(k for k in set(settings) | set(spec.agent_settings())
                        if _plain_json(settings.get(k)) != _plain_json(spec.agent_settings().get(k)))
        raise ValueError(f"its model {os.path.basename(path)!r} has other settings ({differ}): another run's model")
    history = int(dict(spec.world_options).get("obs_history", 1))
    if model_sensors(agent, history) != spec.sensors:
        raise ValueError(f"its model {os.path.basename(path)!r} reads {model_sensors(agent, history)} sensors, "
                         f"the run has {spec.sensors}: another run's model")


def _plain_json(value):
    """``value`` as JSON gives it back (tuples become lists), for comparing settings."""
    return json.loads(json.dumps(value, sort_keys=True, default=str))


def _same_number(a, b):
    """Equal numbers (None as None), floats up to rounding; NaN equals nothing."""
    if a is None or b is None:
        return a is b
    if type(a) not in (int, float) or type(b) not in (int, float):
        return False
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def load_cached(runs_dir, spec, log=print):
    """The cached result of run ``spec``, or None (train it) if its record or model is missing or unusable.

    An unusable entry (a corrupt model, a record cut short, a record that is valid JSON but
    has missing or impossible fields, or another run's model: :func:`check_record`) is
    treated as missing, with a warning naming the file and the field, so one broken file costs
    one retrained run, not the grid, and never goes into the report.
    """
    key = spec.key()
    record, model = os.path.join(runs_dir, f"{key}.json"), os.path.join(runs_dir, f"{key}.npz")
    if not os.path.exists(record):
        return None
    try:
        with open(record) as f:
            result = json.load(f)
        check_record(result, spec)
        if result["model"] is not None:  # None: a baseline policy, evaluated and not trained
            _check_model(model, spec)
    except (OSError, ValueError) as exc:  # json's JSONDecodeError is a ValueError
        log(f"[reproduce] warning: cached run {key} is unreadable ({record}: {str(exc).splitlines()[0]}); "
            f"training it again")
        return None
    return result
