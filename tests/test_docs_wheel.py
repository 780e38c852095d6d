"""The wheel stands alone: its description has no link that only resolves in a clone, its examples
run from the installed package, `qavoid docs` finds the installed chapters, whose exercises run
there, and the Gymnasium adapter names the extra that installs gymnasium.

The wheel is built with pip (``pip wheel --no-deps .``, setuptools in pip's isolated build) and
installed with ``--no-deps`` into a fresh virtual environment; numpy, pygame and matplotlib come
from this interpreter's site-packages through PYTHONPATH, so that the test needs no download.
"""
import os
import pathlib
import re
import shutil
import subprocess
import sys
import tomllib

import numpy
import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
LINK = re.compile(r"\]\(([^)\s]+)\)")


def test_the_package_description_has_no_relative_link():
    readme = ROOT / PYPROJECT["project"]["readme"]
    assert readme.exists() and readme != ROOT / "README.md", readme
    links = LINK.findall(readme.read_text())
    relative = [link for link in links if not re.match(r"[a-z]+:", link)]
    assert not relative, f"{readme.name} is the wheel's description, where these cannot resolve: {relative}"


def test_a_gym_extra_installs_gymnasium_and_the_adapter_names_it():
    assert any(req.startswith("gymnasium") for req in PYPROJECT["project"]["optional-dependencies"]["gym"])
    source = (ROOT / "qavoid" / "gym.py").read_text()
    assert 'pip install \\"qavoid[gym]\\"' in source


def test_the_wheel_ships_every_chapter_with_its_checks_solutions_and_figures():
    shipped = {p for patterns in PYPROJECT["tool"]["setuptools"]["data-files"].values() for pattern in patterns
               for p in ROOT.glob(pattern)}
    docs = ROOT / "docs"
    wanted = [*docs.glob("0*-*.md"), *docs.glob("0*-*.ipynb"), *docs.glob("checks/*.py"),
              *docs.glob("solutions/*.py"), *docs.glob("figures/*")]
    assert wanted and not [p for p in wanted if p not in shipped]


def test_chapter_0_gives_a_marked_placeholder_for_the_clone_address_not_a_made_up_one():
    text = (ROOT / "docs" / "00-install.md").read_text()
    clone = next(line for line in text.splitlines() if line.startswith("git clone"))
    assert "<REPOSITORY-URL>" in clone and "placeholder" in text
    assert not re.search(r"git clone (https?|git@)", text)


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(python of a fresh venv with the wheel installed, environment to run it in)."""
    where = tmp_path_factory.mktemp("wheel")
    source = where / "source"  # a copy: setuptools writes build/ and *.egg-info next to what it builds
    source.mkdir()
    for name in ("pyproject.toml", "LICENSE", "README.md"):
        shutil.copy(ROOT / name, source / name)
    for name in ("qavoid", "docs"):
        shutil.copytree(ROOT / name, source / name, ignore=shutil.ignore_patterns("__pycache__", ".ipynb_checkpoints"))
    clean = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # pip must not see this clone's qavoid
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", str(source), "-w", str(where)],
                           capture_output=True, text=True, timeout=600, env=clean)
    if build.returncode and "No matching distribution found for setuptools" in build.stderr:
        pytest.skip("pip cannot fetch setuptools for an isolated build here (no package index)")
    assert build.returncode == 0, build.stderr[-3000:]
    (wheel,) = where.glob("qavoid-*.whl")
    venv = where / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    # install with this interpreter's pip into the venv's prefix: no pip needed inside it
    # --ignore-installed: else pip uninstalls this environment's own qavoid (an editable install) first
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "--ignore-installed", "-q",
                    "--prefix", str(venv),
                    str(wheel)], check=True, timeout=300, capture_output=True, env=clean)
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                          capture_output=True, text=True, check=True).stdout.strip()
    deps = os.path.dirname(os.path.dirname(numpy.__file__))  # numpy, pygame, matplotlib
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(PYTHONPATH=os.pathsep.join([site, deps]), SDL_VIDEODRIVER="dummy", MPLBACKEND="Agg",
               PYGAME_HIDE_SUPPORT_PROMPT="1")
    return python, env, venv


def test_the_installed_package_is_the_wheel_not_this_clone(installed, tmp_path):
    python, env, venv = installed
    where = subprocess.run([str(python), "-c", "import qavoid; print(qavoid.__file__)"], cwd=tmp_path, env=env,
                           capture_output=True, text=True, check=True).stdout
    assert str(venv) in where and str(ROOT) not in where


def test_an_example_runs_from_the_installed_package(installed, tmp_path):
    python, env, _ = installed
    run = subprocess.run([str(python), "-m", "qavoid.examples.drive", "--fast"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "out" / "drive" / "drive.gif").stat().st_size > 0


def test_qavoid_docs_finds_the_installed_chapters_and_their_exercises_run_there(installed, tmp_path):
    python, env, venv = installed
    run = subprocess.run([str(python), "-m", "qavoid", "docs"], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    folder = pathlib.Path(re.search(r"chapters are in (.+):", run.stdout).group(1))
    assert folder.is_relative_to(venv) and (folder / "02-q-learning.md").exists(), run.stdout
    assert "02-q-learning.md" in run.stdout and "Tabular Q-learning" in run.stdout
    solution = subprocess.run([str(python), str(folder / "solutions" / "02-q-learning.py")], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=300)
    assert solution.returncode == 0, solution.stderr
    assert solution.stdout.count(": right:") == 2, solution.stdout
