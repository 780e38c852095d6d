"""Every example script runs with ``--fast``, headless, from a scratch directory, and exits 0.

The scripts are found by globbing examples/ and examples/pi/, so a new example is tested
without editing this file. A ``.py`` file with no ``if __name__ == "__main__":`` block is a
helper module, not a script, and is not run on its own.
"""
import os
import pathlib
import re
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
EXAMPLE_DIRS = [ROOT / "examples", ROOT / "examples" / "pi"]
TIMEOUT_S = 180
MAIN_GUARD = re.compile(r"^if __name__ == ['\"]__main__['\"]\s*:", re.M)


def is_script(path):
    return path.name != "__init__.py" and bool(MAIN_GUARD.search(path.read_text()))


SCRIPTS = sorted(p for d in EXAMPLE_DIRS for p in d.glob("*.py") if is_script(p))


def test_examples_are_found():
    names = {p.relative_to(ROOT).as_posix() for p in SCRIPTS}
    assert "examples/drive.py" in names, f"examples found: {sorted(names)}"
    assert any(n.startswith("examples/pi/") for n in names), f"no Pi example among {sorted(names)}"


@pytest.mark.parametrize("script", SCRIPTS, ids=[p.relative_to(ROOT).as_posix() for p in SCRIPTS])
def test_example_runs_fast_and_headless(script, tmp_path):
    env = dict(os.environ, SDL_VIDEODRIVER="dummy", SDL_AUDIODRIVER="dummy", MPLBACKEND="Agg",
               PYGAME_HIDE_SUPPORT_PROMPT="1")
    before = sorted(script.parent.iterdir())
    try:
        result = subprocess.run([sys.executable, str(script), "--fast"], cwd=tmp_path, env=env,
                                capture_output=True, text=True, timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"{script.name} --fast did not finish within {TIMEOUT_S} s\n{exc.stderr or ''}")
    assert result.returncode == 0, (
        f"{script.name} --fast exited {result.returncode}\nstdout:\n{result.stdout[-2000:]}\n"
        f"stderr:\n{result.stderr[-4000:]}")
    # it wrote its outputs to the working directory, not next to itself in the repository
    assert sorted(script.parent.iterdir()) == before, f"{script.name} wrote files into {script.parent}"
