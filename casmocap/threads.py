"""Single-threaded linear algebra for the per-frame solves.

The matrices of one frame are small (about 200 x 40): a multi-threaded BLAS gains nothing on them
and thrashes as soon as another process holds a core (measured: a single-level trial took 7x
longer with OpenBLAS's default threads beside a CPU-bound process). Every solve therefore runs
inside :func:`single_threaded`, whatever ``OPENBLAS_NUM_THREADS`` or ``OMP_NUM_THREADS`` say;
parallelism comes from frames and trials in separate processes instead.

Uses threadpoolctl (the scikit-learn project's library) to limit every BLAS/OpenMP pool loaded in
the process (NumPy's and SciPy's OpenBLAS are separate libraries); its controller is built once per process (it inspects the loaded libraries, which
costs about 0.3 ms), after which entering the limit costs about 10 us.
"""

from __future__ import annotations

import functools
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from threadpoolctl import ThreadpoolController


@functools.lru_cache(maxsize=2)
def _controller_for(scipy_loaded: bool) -> ThreadpoolController:
    return ThreadpoolController()


def _controller() -> ThreadpoolController:
    # SciPy's linear algebra brings its own OpenBLAS: a controller made before it was imported
    # would not know it, so there is one controller before and one after (importing SciPy here
    # only to limit it would cost 0.4 s of start-up)
    return _controller_for("scipy.linalg" in sys.modules)


#: per thread, the controller whose limit is in force (None outside :func:`single_threaded`)
_inside = threading.local()


@contextmanager
def single_threaded() -> Iterator[None]:
    """Context manager: BLAS and OpenMP pools limited to one thread inside, restored after.

    Nested uses cost nothing (a trial's loop holds the limit and each frame's solve asks for it
    again): the inner one only checks that the limit in force covers the pools loaded now.
    """
    controller = _controller()
    if getattr(_inside, "controller", None) is controller:
        yield
        return
    outer = getattr(_inside, "controller", None)
    with controller.limit(limits=1):
        _inside.controller = controller
        try:
            yield
        finally:
            _inside.controller = outer


def blas_threads() -> int:
    """The largest thread count of the BLAS pools loaded now (1 inside :func:`single_threaded`)."""
    info = _controller().info()
    return max((int(i["num_threads"]) for i in info if i.get("user_api") == "blas"), default=1)
