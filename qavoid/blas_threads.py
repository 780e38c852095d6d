"""One BLAS thread around the library's small matrix products, the caller's setting restored after.

numpy hands ``@`` to a BLAS (OpenBLAS in numpy's wheels), which splits a product over all
cores once it passes a few hundred thousand multiply-adds. A learning step's products are
about that size (batch 400: ``(800, 8) @ (8, 256)``), and there starting and joining the
threads costs far more than the arithmetic: on a 2-core machine a batch-400 learning step
took 3-9x longer with two threads than with one (docs/benchmarks.md). So
:func:`one_blas_thread` runs a function with the BLAS limited to one thread and puts back
whatever the caller had (their ``OPENBLAS_NUM_THREADS`` or their own limit) when it returns,
also on an error. Nested calls cost one query: the limit is already 1.

The limit is set through ``threadpoolctl`` (a dependency of qavoid, imported at the first
call), not through ctypes calls of our own: it finds whichever BLAS numpy was built with
(OpenBLAS under the several symbol names numpy and scipy ship it with, MKL, BLIS, FlexiBLAS)
among the loaded libraries, and keeps Python threads from fighting over OpenBLAS's one
process-wide pool. Without ``threadpoolctl`` everything still runs, with the BLAS's own
thread count (``OPENBLAS_NUM_THREADS=1`` then does the same by hand).
"""

import functools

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


def one_blas_thread(function):
    """Decorator: run ``function`` with every BLAS limited to one thread, then restore the caller's counts."""
    @functools.wraps(function)
    def limited(*args, **kwargs):
        saved = []
        for lib in blas_libraries():
            n = lib.get_num_threads()
            if n is not None and n != 1:
                lib.set_num_threads(1)
                saved.append((lib, n))
        try:
            return function(*args, **kwargs)
        finally:
            for lib, n in saved:
                lib.set_num_threads(n)
    return limited
