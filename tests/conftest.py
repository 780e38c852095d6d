"""Test-wide settings: headless rendering and plotting, no display needed."""
import os
import tempfile

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
# the simulated Pi's between-runs pin state: never the user's file (see _pi_sim_state_file)
os.environ.setdefault("QAVOID_PI_STATE", os.path.join(tempfile.mkdtemp(prefix="qavoid-pi-"), "state.json"))

# A shell that starts pytest in the background (`python -m pytest &`) starts it with SIGINT
# ignored, and an ignored signal stays ignored in every child (as `nohup` means it to): the
# Ctrl-C tests of qavoid.pi would then test nothing. Give SIGINT back its Python default, as an
# interactive run has it, so those tests check the same thing wherever they run.
import signal  # noqa: E402

if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# CI runs the same hypothesis examples every time (derandomize), so that a landing never
# depends on the luck of a draw; local runs keep exploring new examples.
try:
    from hypothesis import settings
except ImportError:  # pragma: no cover - hypothesis is in the dev extra
    settings = None
if settings is not None:
    settings.register_profile("ci", derandomize=True, print_blob=True)
    if os.environ.get("CI"):
        settings.load_profile("ci")


import pytest  # noqa: E402


@pytest.fixture(autouse=True)
def _pi_sim_state_file(tmp_path, monkeypatch):
    """Every test's simulated Pi keeps its between-runs pin state in its own file (inherited by
    the ``python -m qavoid.pi.sim`` subprocesses), so tests never see each other's pins."""
    monkeypatch.setenv("QAVOID_PI_STATE", str(tmp_path / "pi-sim-state.json"))
