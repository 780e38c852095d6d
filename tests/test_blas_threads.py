"""The library runs its learning steps and batched acting on one BLAS thread, and gives the caller's count back."""
import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Run in a fresh interpreter without the variables that fix the thread count at start-up,
# as a student's own script runs. It sets its own count first (3, then 1), then records the
# count that the optimiser sees inside a learning step (after every product of the step but
# the optimiser's own) and the count after the call returns.
SCRIPT = r"""
import json, numpy as np
from threadpoolctl import ThreadpoolController
from qavoid.mlpq import MLPQ

blas = ThreadpoolController().select(user_api="blas").lib_controllers
agent = MLPQ(7, 4, batch_size=400, learning_starts=0, seed=0)
rng = np.random.default_rng(0)
agent.replay.add_batch(rng.random((500, 7)), rng.integers(0, 4, 500), rng.random(500), rng.random((500, 7)),
                       np.zeros(500, bool))
seen = []
step = agent.optimiser._step
def recording_step(grads):
    seen.append([lib.get_num_threads() for lib in blas])
    return step(grads)
agent.optimiser._step = recording_step
out = {"libraries": len(blas)}
for users in (3, 1):
    for lib in blas:
        lib.set_num_threads(users)
    seen.clear()
    agent.learn()
    agent.observe_batch(rng.random((2, 7)), [0, 1], [0.0, 1.0], rng.random((2, 7)), [False, True])
    out[users] = {"inside": seen[:], "after": [lib.get_num_threads() for lib in blas]}
def failing_step(grads):
    raise RuntimeError("optimiser failed")
agent.optimiser._step = failing_step
for lib in blas:
    lib.set_num_threads(3)
try:
    agent.learn()
except RuntimeError:
    out["after_error"] = [lib.get_num_threads() for lib in blas]
print(json.dumps(out))
"""


def run_without_thread_variables(code):
    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS")}
    env["PYTHONPATH"] = ROOT
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_a_learning_step_runs_on_one_blas_thread_and_the_callers_count_comes_back():
    pytest.importorskip("threadpoolctl")
    got = json.loads(run_without_thread_variables(SCRIPT).strip().splitlines()[-1])
    assert got["libraries"] >= 1, "numpy's BLAS was not found"
    for users in ("3", "1"):
        # one learn() and the two learning steps of observe_batch: three steps, each on one thread
        assert got[users]["inside"] == [[1] * got["libraries"]] * 3, got
        assert got[users]["after"] == [int(users)] * got["libraries"], got
    assert got["after_error"] == [3] * got["libraries"], "a failing step must give the count back too"


def test_without_threadpoolctl_the_agent_still_learns():
    code = ("import sys; sys.modules['threadpoolctl'] = None\n"   # import threadpoolctl now fails
            "import numpy as np\nfrom qavoid.mlpq import MLPQ\n"
            "agent = MLPQ(3, 2, hidden=(8,), batch_size=4, learning_starts=1, seed=0)\n"
            "losses = [agent.observe(np.ones(3), 0, 1.0, np.ones(3), False) for _ in range(5)]\n"
            "import qavoid.blas_threads as b\nprint(b.blas_libraries(), agent.updates)\n")
    assert run_without_thread_variables(code).split() == ["[]", "5"]
