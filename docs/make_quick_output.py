"""Write what chapter 5 shows of `qavoid reproduce --quick`'s output, from a real run of it.

    python docs/make_quick_output.py              # run the quick grid (under a minute on two cores),
                                                  # rewrite docs/results/quick_runs.json and the chapter
    python docs/make_quick_output.py --check      # exit 1 if the chapter is not what the JSON makes
    python docs/make_quick_output.py --from-json  # rewrite the chapter from the JSON, no run (enough
                                                  # when only how the summary is printed changed)

The run is ``python -m qavoid reproduce --quick`` in an empty temporary folder, so that every
run trains and the paths it prints are the default ``--out``'s. Of its records (``runs/``) the
script keeps in docs/results/quick_runs.json what the end-of-run summary and the progress lines
are made of: each run's key, its evaluation counts and its training time, and for the example
progress lines the run's place in the order the runs finished and the grid's times then. Between
the chapter's marker comments (``<!-- quick-summary: begin ... -->`` ... ``<!-- quick-summary:
end -->``, likewise ``quick-progress``) it writes what the library's own functions make of those
records (:func:`qavoid.report.summary_lines`, :func:`qavoid.reproduce.progress_line`), after
checking that this is, line for line, what the command printed; and it writes the chapter's
notebook again (docs/make_notebooks.py).

tests/test_quick_output.py checks the chapter against the JSON (as ``--check`` does), and the JSON
against the code: every run's key (any change of a setting or a default changes it) and two of
the runs trained again for real.
"""
import argparse
import dataclasses
import json
import os
import pathlib
import re
import subprocess
import sys
import tempfile
import textwrap

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))  # this clone's qavoid, also where another one is installed

CHAPTER = HERE / "05-reproducing-the-paper.md"
JSON = HERE / "results" / "quick_runs.json"
COMMAND = "python docs/make_quick_output.py"
SECTION = re.compile(r"(<!-- (quick-[a-z]+): begin[^\n]*-->\n)(.*?)(<!-- \2: end -->)", re.S)


class Stale(ValueError):
    """The recorded runs are not what the code runs now, or the chapter not what they make."""

    def __init__(self, what):
        super().__init__(f"{what}; run `{COMMAND}` and commit {JSON.relative_to(ROOT)}, {CHAPTER.name} "
                         f"and its notebook")


def quick_config():
    """The settings of ``qavoid reproduce --quick``."""
    from qavoid.reproduce import ReproduceConfig

    return ReproduceConfig.quick()


def default_out():
    """The folder ``qavoid reproduce`` writes into when given no ``--out``."""
    from qavoid.cli import build_parser

    return build_parser().parse_args(["reproduce", "--quick"]).out


def report_counts(report):
    """The evaluation counts of a run's report dict: what its every other number is computed from."""
    from qavoid.evaluation import Report

    return {f.name: report[f.name] for f in dataclasses.fields(Report)}


def _table2_mlpq(config, sensors, reward):
    return next(s for s in config.runs() if s.agent == "mlpq" and s.sensors == sensors and s.seed == 0
                and s.reward == reward and s.batch_size == config.table2_batch_size
                and s.buffer_size == config.table2_buffer_size)


def examples(config):
    """The runs of the example progress lines: the MLP at 7 sensors under the paper's reward, then
    under the progress reward."""
    return [_table2_mlpq(config, 7, "paper"), _table2_mlpq(config, 7, "progress")]


def rechecked(config):
    """The runs the tests train again to see that the JSON is still what the code makes: one
    Q-table under the paper's reward (3 sensors, the first number of the sensor-ordering check)
    and the drive study's MLP (whose numbers four of the drive checks and a progress line show)."""
    qtable = next(s for s in config.runs() if s.agent == "qtable" and s.sensors == 3 and s.seed == 0
                  and s.reward == "paper")
    return [qtable, _table2_mlpq(config, 7, "progress")]


def results(data, config=None):
    """The runs of the recorded grid as :func:`qavoid.reproduce.run_one` returns them, with the
    fields the summary and the progress lines read (key, label, spec, report, train_s), in the
    grid's order; :class:`Stale` if the grid or a run's key is no longer the code's."""
    from qavoid.evaluation import Report

    config = quick_config() if config is None else config
    if data["config"] != config.to_dict():
        raise Stale("the quick grid's settings changed since docs/results/quick_runs.json was recorded")
    specs = config.runs()
    if sorted(data["runs"]) != sorted(s.label() for s in specs):
        raise Stale("the quick grid's runs are not the recorded ones")
    out = []
    for spec in specs:
        run = data["runs"][spec.label()]
        if run["key"] != spec.key():
            raise Stale(f"run {spec.label()!r} has another key now (a setting or a default changed)")
        out.append({"key": run["key"], "label": spec.label(), "spec": spec.settings()["run"],
                    "report": Report(**run["counts"]).to_dict(), "train_s": run["train_s"]})
    return out


def _progress_words(paper, progress):
    """What the chapter says of the two example runs, refused when the numbers no longer fit the words."""
    rocks = paper["reverse_share"] >= 0.4 and abs(paper["net_forward_km"]) <= 0.1
    drives = progress["net_forward_km"] >= 0.5 and progress["reverse_share"] <= 0.3
    if not (rocks and drives):
        raise ValueError("the chapter says the first example run rocks and the second has begun to drive, "
                         f"which the recorded numbers do not show ({paper['net_forward_km']:.2f} km net, "
                         f"{paper['reverse_share']:.0%} reversing; {progress['net_forward_km']:.2f} km, "
                         f"{progress['reverse_share']:.0%}): rewrite the words in docs/make_quick_output.py")

    def crashes(r):
        return f"{r['crashes']} crash{'' if r['crashes'] == 1 else 'es'}"

    words = (f"Under the paper's reward (the first line) the MLP at 7 sensors has {crashes(paper)} and F1 "
             f"{paper['f1']:.4f}, and yet {paper['net_forward_km']:.2f} km net, "
             f"{100 * paper['reverse_share']:.0f}% reversing and {paper['cells_visited']} cells: rocking, as "
             f"above. Under the progress reward (the second) the same agent has {crashes(progress)}, "
             f"{progress['net_forward_km']:.2f} km net, {100 * progress['reverse_share']:.0f}% reversing and "
             f"{progress['cells_visited']} cells: it has begun to drive.")
    return textwrap.fill(words, width=95, break_on_hyphens=False)


def sections(data):
    """The text between each pair of the chapter's markers, as the library makes it from ``data``."""
    from qavoid.report import summary_lines
    from qavoid.reproduce import progress_line
    from qavoid.results import grid_checks

    config = quick_config()
    runs = results(data, config)
    by_label = {r["label"]: r for r in runs}
    lines = []
    for spec in examples(config):
        p = data["progress"][spec.label()]
        lines.append(progress_line(p["finished"], p["of"], by_label[spec.label()], p["elapsed_s"], p["eta_s"]))
    paper, progress = (by_label[s.label()]["report"] for s in examples(config))
    _, targets, drive = grid_checks(runs, config)
    summary = summary_lines(config, data["stats"], default_out(), targets, drive)
    return {"quick-progress": "```text\n" + "\n".join(lines) + "\n```\n\n" + _progress_words(paper, progress) + "\n",
            "quick-summary": "```text\n" + "\n".join(summary) + "\n```\n"}


def rewrite(markdown, made):
    """``markdown`` with the text between each pair of markers replaced by ``made[name]``."""
    found = {m.group(2) for m in SECTION.finditer(markdown)}
    if found != set(made):
        raise ValueError(f"{CHAPTER.name} has the marked sections {sorted(found)}, expected {sorted(made)}")
    return SECTION.sub(lambda m: m.group(1) + made[m.group(2)] + m.group(4), markdown)


def record(folder):
    """Run ``qavoid reproduce --quick`` in ``folder``; return the data to keep and what it printed."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    done = subprocess.run([sys.executable, "-m", "qavoid", "reproduce", "--quick"], cwd=folder, env=env,
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"qavoid reproduce --quick failed:\n{done.stderr[-3000:]}")
    config = quick_config()
    runs = {}
    for spec in config.runs():
        with open(os.path.join(folder, default_out(), "runs", f"{spec.key()}.json")) as f:
            result = json.load(f)
        runs[spec.label()] = {"key": spec.key(), "counts": report_counts(result["report"]),
                              "train_s": round(result["train_s"], 1)}  # as the progress line prints it
    from qavoid.reproduce import PROGRESS_LINE

    finished = {}
    for line in done.stderr.splitlines():
        match = PROGRESS_LINE.match(line)
        if match:
            i, n, label, elapsed, eta = match.groups()
            finished[label.rstrip()] = ({"finished": int(i), "of": int(n), "elapsed_s": int(elapsed),
                                         "eta_s": int(eta)}, line)
    progress = {s.label(): finished[s.label()][0] for s in examples(config)}
    stats = {"total": len(runs), "cached": 0, "trained": len(runs), "failed": []}
    data = {"command": "qavoid reproduce --quick", "config": config.to_dict(), "stats": stats,
            "runs": runs, "progress": progress}
    printed = {"summary": done.stdout, "progress": [finished[s.label()][1] for s in examples(config)]}
    return data, printed


def write_chapter(made):
    """Write the chapter with the sections ``made``, and its notebook (docs/make_notebooks.py) with it."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_notebooks", HERE / "make_notebooks.py")
    notebooks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(notebooks)
    text = rewrite(CHAPTER.read_text(), made)
    CHAPTER.write_text(text)
    CHAPTER.with_suffix(".ipynb").write_text(notebooks.render(text))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="do not run; exit 1 if the chapter's marked sections are not what the JSON makes")
    parser.add_argument("--from-json", action="store_true",
                        help="do not run; rewrite the chapter's marked sections from the JSON (enough when only "
                             "how the summary is printed changed, not what the runs give)")
    args = parser.parse_args(argv)
    if args.from_json:
        write_chapter(sections(json.loads(JSON.read_text())))
        print(f"wrote the marked sections of {CHAPTER.relative_to(ROOT)} and its notebook from {JSON.relative_to(ROOT)}")
        return 0
    if args.check:
        try:
            made = rewrite(CHAPTER.read_text(), sections(json.loads(JSON.read_text())))
        except Stale as exc:
            print(exc, file=sys.stderr)
            return 1
        if made != CHAPTER.read_text():
            print(str(Stale(f"{CHAPTER.name}'s output of the quick grid is out of date")), file=sys.stderr)
            return 1
        return 0
    from qavoid.run_cache import write_json

    with tempfile.TemporaryDirectory() as folder:
        data, printed = record(folder)
    made = sections(data)
    shown = made["quick-summary"].removeprefix("```text\n").removesuffix("```\n")
    if shown != printed["summary"]:
        raise RuntimeError(f"the summary made from the records is not what the command printed:\n{shown}\n"
                           f"---\n{printed['summary']}")
    if made["quick-progress"].split("```")[1].removeprefix("text\n").splitlines() != printed["progress"]:
        raise RuntimeError(f"the progress lines made from the records are not the printed ones: {printed['progress']}")
    write_json(str(JSON), data)
    write_chapter(made)
    print(f"wrote {JSON.relative_to(ROOT)}, the marked sections of {CHAPTER.relative_to(ROOT)} and its notebook")
    return 0


if __name__ == "__main__":
    sys.exit(main())
