"""One BLAS thread for the pipeline's stages, whoever calls them.

The pipeline's linear algebra is many small products and solves (8 x 8 to ~400 x 400), where a multi-threaded BLAS
spends more on waking its threads than it saves, and where its reductions round differently from the single-threaded
library. The CLI and every worker process set the thread variables before numpy loads; a researcher calling
`workbench.plan` from a notebook would otherwise get the library's default (one thread per core): on the 2-core
development machine B->M implicit took ~13 % longer to post-process, and the same request's lengths differed in the
4th digit from the CLI's. `one_blas_thread` limits every loaded BLAS to one thread for the duration of a call
(threadpoolctl, which changes the libraries' own settings at run time) and restores the caller's setting after.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import ParamSpec, TypeVar

from threadpoolctl import ThreadpoolController

P = ParamSpec("P")
R = TypeVar("R")
_controller: ThreadpoolController | None = None


def _blas() -> ThreadpoolController:
    """The controller of the BLAS libraries loaded now (numpy's and scipy's), made at the first call (a scan of the
    loaded libraries, ~1 ms) and then reused (~0.02 ms a limit)."""
    global _controller
    if _controller is None:
        import scipy.linalg  # noqa: F401 - load scipy's own BLAS before the scan, so that it is limited too

        _controller = ThreadpoolController()
    return _controller


def one_blas_thread(fn: Callable[P, R]) -> Callable[P, R]:
    """`fn` run with every BLAS library limited to one thread, the previous limits restored on return."""

    @functools.wraps(fn)
    def limited(*args: P.args, **kwargs: P.kwargs) -> R:
        with _blas().limit(limits=1, user_api="blas"):
            return fn(*args, **kwargs)

    return limited
