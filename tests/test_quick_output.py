"""Chapter 5's copy of what `qavoid reproduce --quick` prints is what the code prints now.

docs/make_quick_output.py runs the quick grid, records its runs in docs/results/quick_runs.json
and writes the chapter's marked sections from them. Here, without running the grid: the
chapter is what the library's summary and progress-line functions make of the recorded runs
(a change of how the summary is printed, or a hand edit, fails); every recorded run's key is the
one the code gives the run now (a changed setting or default fails); and two of the runs,
trained again as `reproduce --quick` trains them, give the recorded counts (a change of what the
code learns or scores fails).
"""
import importlib.util
import json
import pathlib

import pytest

DOCS = pathlib.Path(__file__).resolve().parent.parent / "docs"


@pytest.fixture(scope="module")
def make():
    spec = importlib.util.spec_from_file_location("make_quick_output", DOCS / "make_quick_output.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def data(make):
    return json.loads(make.JSON.read_text())


def test_the_chapter_shows_what_the_summary_code_makes_of_the_recorded_runs(make, data):
    text = make.CHAPTER.read_text()
    assert make.rewrite(text, make.sections(data)) == text, (
        f"{make.CHAPTER.name}'s output of `qavoid reproduce --quick` is not what the code prints from the "
        f"recorded runs; run `{make.COMMAND}` (or, when only the printing changed, `{make.COMMAND} --from-json`) "
        "and commit what it writes")


def test_a_hand_edited_line_or_a_changed_summary_is_told_apart(make, data):
    text = make.CHAPTER.read_text()
    edited = text.replace("Checks against the paper's Table 2", "Checks against Table 2", 1)
    assert edited != text and make.rewrite(edited, make.sections(data)) == text
    other = json.loads(json.dumps(data))
    run = other["runs"][make.examples(make.quick_config())[1].label()]["counts"]
    run["cells_visited"] += 1  # the drive study's MLP one cell further
    assert make.rewrite(text, make.sections(other)) != text


def test_every_recorded_run_has_the_key_the_code_gives_it_now(make, data):
    try:
        make.results(data)
    except make.Stale as exc:
        pytest.fail(str(exc))


def test_two_recorded_runs_trained_again_give_the_recorded_counts(make, data, tmp_path):
    import multiprocessing

    from qavoid.reproduce import run_reporting_errors, single_threaded_workers

    specs = make.rechecked(make.quick_config())
    with single_threaded_workers():  # in two worker processes, as run_grid trains them
        with multiprocessing.get_context("spawn").Pool(len(specs)) as pool:
            done = pool.map(run_reporting_errors, [(spec, str(tmp_path)) for spec in specs])
    for spec, (result, error) in zip(specs, done):
        assert error is None, error
        got, recorded = make.report_counts(result["report"]), data["runs"][spec.label()]["counts"]
        assert got == recorded, (
            f"run {spec.label()!r} of the quick grid, trained again, gives {got}, not the recorded {recorded}: "
            f"the code learns or scores differently now; run `{make.COMMAND}` and commit "
            f"{make.JSON.relative_to(DOCS.parent)}, {make.CHAPTER.name} and its notebook")
