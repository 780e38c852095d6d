"""Test-wide settings: headless rendering and plotting, no display needed; no thread outlives its test."""
import os
import tempfile
import threading
import time

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
# The suite runs one worker per core, and each worker and the programs it starts do small
# products: one BLAS thread each, or every `import numpy` starts a pool of threads that fight
# the other worker for the cores. Set before numpy is imported, inherited by every subprocess;
# tests/test_blas_threads.py runs its scripts without it, as a student's script runs.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
# the simulated Pi's between-runs pin state: never the user's file (see _pi_sim_state_file)
os.environ.setdefault("QAVOID_PI_STATE", os.path.join(tempfile.mkdtemp(prefix="qavoid-pi-"), "state.json"))

# A shell that starts pytest in the background (`python -m pytest &`) starts it with SIGINT
# ignored, and an ignored signal stays ignored in every child (as `nohup` means it to): the
# Ctrl-C tests of qavoid.pi would then test nothing. Give SIGINT back its Python default, as an
# interactive run has it, so those tests check the same thing wherever they run.
import signal  # noqa: E402

if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
# The same shell ignores SIGQUIT in its background jobs too, and the stop-signal tests send it
# to the Pi examples they start (which leave an inherited SIG_IGN alone, as nohup means it).
if hasattr(signal, "SIGQUIT") and signal.getsignal(signal.SIGQUIT) is signal.SIG_IGN:
    signal.signal(signal.SIGQUIT, signal.SIG_DFL)

# SIGHUP stays as the shell left it: under `nohup` pytest itself must outlive a hangup. The tests
# that send SIGHUP take the fixture `hangup_as_in_a_terminal` below.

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


@pytest.fixture
def hangup_as_in_a_terminal():
    """SIGHUP at its default action for the test, as in a program started from a terminal, and
    so in the programs the test starts. Under `nohup` pytest ignores SIGHUP and every child
    inherits that (the Pi examples leave an inherited SIG_IGN alone, as nohup means it): a test
    that sends SIGHUP would check nothing, or wait for a child that never ends."""
    old = signal.signal(signal.SIGHUP, signal.SIG_DFL)
    yield
    signal.signal(signal.SIGHUP, old)


@pytest.fixture(autouse=True)
def _pi_sim_state_file(tmp_path, monkeypatch):
    """Every test's simulated Pi keeps its between-runs pin state in its own file (inherited by
    the ``python -m qavoid.pi.sim`` subprocesses), so tests never see each other's pins."""
    monkeypatch.setenv("QAVOID_PI_STATE", str(tmp_path / "pi-sim-state.json"))


# Threads that live as long as the process by design, started on first use by a library and
# reused by every later user: not a test's to end. Dask's offload executor ("Dask-Offload_0",
# distributed.utils._offload_executor, through which Dask (de)serialises large messages) is one
# module-level ThreadPoolExecutor of one thread: a closing worker leaves it running on purpose,
# and it ends at interpreter exit (Dask's own test helpers start it at import so that their
# thread checks do not count it).
PROCESS_WIDE_THREADS = ("Dask-Offload_",)
THREADS_END_WITHIN_S = 2.0  # a thread a test told to stop (joined, closed) ends well within this


def threads_left_behind(before, within_s=THREADS_END_WITHIN_S):
    """The threads running now that were not in ``before``, after waiting up to ``within_s`` for them to end."""
    deadline = time.monotonic() + within_s
    while True:
        left = [t for t in threading.enumerate()
                if t not in before and t.is_alive() and not t.name.startswith(PROCESS_WIDE_THREADS)]
        if not left or time.monotonic() >= deadline:
            return left
        time.sleep(0.02)


_blamed = set()  # threads a failure has named already: named once, by the test that left them


def fail_if_threads_left(before, what):
    left = threads_left_behind(before | _blamed)
    if left:
        _blamed.update(left)
        pytest.fail(f"{what} left {len(left)} thread(s) running: "
                    + ", ".join(f"{t.name!r} ({'daemon' if t.daemon else 'not daemon'})" for t in left),
                    pytrace=False)


@pytest.fixture(autouse=True)
def _no_thread_outlives_its_test():
    """Every thread a test starts has ended when it is over (a module's fixtures' threads are the module's)."""
    before = set(threading.enumerate())
    yield
    fail_if_threads_left(before, "the test")


@pytest.fixture(autouse=True, scope="module")
def _no_thread_outlives_its_module():
    """Every thread a module's fixtures start has ended once they are torn down."""
    before = set(threading.enumerate())
    yield
    fail_if_threads_left(before, "the module's fixtures")
