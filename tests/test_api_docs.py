"""docs/api.md is generated from the docstrings and is up to date with them."""
import importlib.util
import pathlib
import re
import subprocess
import sys

import pytest

import qavoid

DOCS = pathlib.Path(__file__).resolve().parent.parent / "docs"
MAKE_API = DOCS / "make_api.py"


def _make_api():
    spec = importlib.util.spec_from_file_location("make_api", MAKE_API)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _headings(text):
    return set(re.findall(r"^###+ `([^`(]+)", text, re.M))


def test_api_page_is_up_to_date_with_the_docstrings():
    result = subprocess.run([sys.executable, str(MAKE_API), "--check"], capture_output=True, text=True)
    assert result.returncode == 0, (
        f"docs/api.md is stale; run `python docs/make_api.py` and commit it\n{result.stderr}")


def test_check_fails_on_a_page_that_differs_from_the_docstrings(tmp_path):
    stale = tmp_path / "api.md"
    stale.write_text((DOCS / "api.md").read_text() + "\nA hand edit.\n")
    result = subprocess.run([sys.executable, str(MAKE_API), "--check", "--output", str(stale)],
                            capture_output=True, text=True)
    assert result.returncode == 1
    assert "out of date" in result.stderr


def test_every_top_level_export_has_its_own_entry():
    documented = {name.rsplit(".", 1)[-1] for name in _headings((DOCS / "api.md").read_text())}
    missing = sorted(set(qavoid.__all__) - documented)
    assert not missing, f"qavoid.__all__ names without an entry in docs/api.md: {missing}"


def test_every_public_name_of_qavoid_pi_and_its_simulation_has_an_entry():
    import qavoid.pi
    import qavoid.pi.sim

    headings = _headings((DOCS / "api.md").read_text())
    for module in (qavoid.pi, qavoid.pi.sim):
        missing = [n for n in module.__all__ if f"{module.__name__}.{n}" not in headings]
        assert not missing, f"{module.__name__} names missing from docs/api.md: {missing}"


def test_every_section_module_is_covered_with_its_own_functions_and_classes():
    make_api = _make_api()
    required = {"qavoid.world", "qavoid.qtable", "qavoid.mlp", "qavoid.optim", "qavoid.replay",
                "qavoid.mlpq", "qavoid.training", "qavoid.evaluation", "qavoid.pi", "qavoid.pi.sim"}
    assert required <= {m for m, _ in make_api.SECTIONS}
    headings = _headings((DOCS / "api.md").read_text())
    for name in ("qavoid.mlp.mse", "qavoid.mlp.l1", "qavoid.mlp.huber", "qavoid.optim.SGD",
                 "qavoid.optim.Momentum", "qavoid.optim.Adam", "qavoid.discretiser.Discretiser"):
        assert name in headings, f"{name} missing from docs/api.md"


def test_signatures_on_the_page_are_the_real_ones():
    import inspect

    text = (DOCS / "api.md").read_text()
    for obj in (qavoid.World, qavoid.MLPQ, qavoid.ReplayBuffer, qavoid.QTable, qavoid.MLP):
        assert f"`{obj.__name__}{inspect.signature(obj)}`" in text, obj.__name__
    # the functions from their modules: the page documents qavoid.training.train and
    # qavoid.evaluation.evaluate (qavoid.training can be the submodule once it is imported)
    from qavoid.evaluation import evaluate
    from qavoid.training import train

    assert f"`train{inspect.signature(train)}`" in text
    assert f"`evaluate{inspect.signature(evaluate)}`" in text


@pytest.mark.parametrize("config", ["qtable.QTableConfig", "mlpq.MLPQConfig"])
def test_every_config_field_is_listed_with_its_description(config):
    import dataclasses
    import importlib

    module, name = config.split(".")
    cls = getattr(importlib.import_module(f"qavoid.{module}"), name)
    text = (DOCS / "api.md").read_text()
    text = text[text.index(f"### `qavoid.{config}`"):]  # the class's own section
    for f in dataclasses.fields(cls):
        row = re.search(rf"^\| `{f.name}` \| .* \| (.*) \|$", text, re.M)
        assert row is not None, f"{name}.{f.name} has no row in docs/api.md"
        assert row.group(1) == f.metadata["help"].replace("|", "/")


def test_every_public_name_of_every_module_of_the_package_is_on_the_page():
    import importlib

    make_api = _make_api()
    headings = _headings((DOCS / "api.md").read_text())
    # the objects the page documents, found by importing each heading's module.name
    documented = set()
    for qualname in headings:
        modname, _, name = qualname.rpartition(".")
        try:
            documented.add(id(getattr(importlib.import_module(modname), name)))
        except (ImportError, AttributeError):  # a method heading such as World.step
            continue
    missing = []
    for modname in make_api.package_modules():
        module = importlib.import_module(modname)
        missing += [f"{modname}.{n}" for n in make_api.public_names(module) if id(getattr(module, n)) not in documented]
    assert not missing, f"public names with no entry in docs/api.md: {missing}"
    for modname in ("qavoid.figures", "qavoid.gym"):
        assert any(h.startswith(modname + ".") for h in headings), modname


def test_package_modules_finds_subpackages_and_leaves_out_main():
    names = _make_api().package_modules()
    assert {"qavoid.world", "qavoid.pi.control", "qavoid.pi.sim.devices", "qavoid.gym"} <= set(names)
    assert not any(n.endswith("__main__") for n in names)


def _public_names_rows(text):
    top = text[:text.index("\n## Modules")]
    return re.findall(r"^\| \[`(\w+)`\]\(#([\w-]+)\) \| `([\w.]+)` \|", top, re.M)


def test_the_page_opens_with_every_public_name_linked_to_its_entry():
    from qavoid.evaluation import SuiteReport, evaluate_suite

    text = (DOCS / "api.md").read_text()
    rows = _public_names_rows(text)
    names = [name for name, _, _ in rows]
    assert names == list(qavoid.__all__) + ["evaluate_suite", "SuiteReport"]
    for name, anchor, module in rows:
        assert f"\n### `{module}.{name}`" in text, f"{name}: no entry ### `{module}.{name}`"
        # GitHub's anchor of "### `qavoid.world.World`": the text lower-cased, dots dropped
        assert anchor == f"{module}.{name}".lower().replace(".", ""), (name, anchor)
    where = {name: module for name, _, module in rows}
    assert (where["World"], where["evaluate_suite"]) == ("qavoid.world", "qavoid.suite")
    assert evaluate_suite.__module__ == "qavoid.suite" and SuiteReport.__module__ == "qavoid.suite"


def test_the_engine_behind_world_is_not_documented_as_public():
    text = (DOCS / "api.md").read_text()
    assert "qavoid.engine" not in _make_api().package_modules()
    assert not re.search(r"^#+ .*qavoid\.engine", text, re.M)
    for cls in ("World", "BatchWorld"):
        methods = set(re.findall(rf"^#### `{cls}\.(\w+)", text, re.M))
        assert {"reset", "step", "render", "state_dict"} <= methods
        leaked = methods & {"advance", "step_batch", "reset_batch", "reset_cars", "mover_drawing"}
        assert not leaked, f"engine methods documented as {cls}'s: {sorted(leaked)}"
        assert "Bases: `qavoid.engine" not in text
    private = re.findall(r"^#### `\w+\.(_\w+)", text, re.M)
    assert set(private) <= {"__call__"}, f"private methods on the page: {sorted(set(private))}"
