"""One BLAS thread around the library's small matrix products, the caller's setting restored after.

numpy hands ``@`` to a BLAS (OpenBLAS in numpy's wheels), which splits a product over all
cores once it passes a few hundred thousand multiply-adds. A learning step's products are
about that size (batch 400: ``(800, 8) @ (8, 256)``), and there starting and joining the
threads costs far more than the arithmetic: on a 2-core machine a batch-400 learning step
took twice the CPU with two threads as with one, and 2-9x as long when the other core was
busy (another process, other load; docs/benchmarks.md). So
:func:`one_blas_thread` runs a function with the BLAS limited to one thread and puts back
whatever the caller had (their ``OPENBLAS_NUM_THREADS`` or their own limit) when it returns,
also on an error. Nested calls cost nothing: only the outermost talks to the BLAS.

The limit is set through ``threadpoolctl`` (a dependency of qavoid, imported at the first
call), not through ctypes calls of our own: it finds whichever BLAS numpy was built with
(OpenBLAS under the several symbol names numpy and scipy ship it with, MKL, BLIS, FlexiBLAS)
among the loaded libraries, and keeps Python threads from fighting over OpenBLAS's one
process-wide pool. Without ``threadpoolctl`` everything still runs, with the BLAS's own
thread count (``OPENBLAS_NUM_THREADS=1`` then does the same by hand).
"""

import contextlib
import functools
import threading

_BLAS = None  # threadpoolctl's controllers of the loaded BLAS libraries, found at the first call


def blas_libraries():
    """The BLAS libraries in this process as threadpoolctl controllers (``[]`` without threadpoolctl)."""
    global _BLAS
    if _BLAS is None:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:
            _BLAS = []
        else:
            _BLAS = list(ThreadpoolController().select(user_api="blas").lib_controllers)
    return _BLAS


_inside = threading.local()   # how deep this thread is in limited calls: only the outermost sets the limit


@contextlib.contextmanager
def one_thread():
    """Context manager: every BLAS limited to one thread inside, the caller's counts restored after.

    Nested uses cost nothing: only the outermost one talks to the BLAS (``train`` holds the
    limit over its whole loop, so the agent's own limited calls inside it are free).
    """
    saved = _enter()
    try:
        yield
    finally:
        _leave(saved)


def _enter():
    """Go one level deeper; at the outermost level limit every BLAS to one thread. Returns
    ``(depth before, [(library, its count before), ...])`` for :func:`_leave`."""
    depth = getattr(_inside, "depth", 0)
    saved = []
    if depth == 0:
        for lib in blas_libraries():
            n = lib.get_num_threads()
            if n is not None and n != 1:
                lib.set_num_threads(1)
                saved.append((lib, n))
    _inside.depth = depth + 1
    return depth, saved


def _leave(entered):
    """Undo :func:`_enter`: the depth and the thread counts as they were."""
    depth, saved = entered
    _inside.depth = depth
    for lib, n in saved:
        lib.set_num_threads(n)


def one_blas_thread(function):
    """Decorator: run ``function`` with every BLAS limited to one thread (see :func:`one_thread`)."""
    @functools.wraps(function)
    def limited(*args, **kwargs):
        if getattr(_inside, "depth", 0):          # already limited (inside train's loop): a plain call
            return function(*args, **kwargs)
        entered = _enter()                        # one_thread's work, without a generator per call
        try:
            return function(*args, **kwargs)
        finally:
            _leave(entered)
    return limited
