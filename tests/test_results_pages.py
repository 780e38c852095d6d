"""The committed results pages are what their recorded numbers make (regenerated and compared)."""
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"


def test_the_generalization_reports_are_what_their_json_makes(tmp_path):
    pytest.importorskip("matplotlib")
    from qavoid.generalization_report import rewrite_from_json

    paths = rewrite_from_json(RESULTS / "generalization_results.json", tmp_path)
    for name in ("report", "recipe"):
        made = pathlib.Path(paths[name])
        assert made.read_text() == (RESULTS / made.name).read_text(), f"docs/results/{made.name} is stale"


def test_the_readme_shows_the_held_out_table_the_json_makes():
    import json

    from qavoid.generalization_report import headline_table

    data = json.loads((RESULTS / "generalization_results.json").read_text())
    table = "\n".join(headline_table(data["runs"], data["baselines"]))
    assert table in (ROOT / "README.md").read_text(), "README's held-out table is not what the study measured"
