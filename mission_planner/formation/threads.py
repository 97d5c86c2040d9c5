"""One BLAS thread for the formation engine's solves.

Every matrix the engine multiplies or factors is tiny (a few hundred entries at most), so a
second OpenBLAS thread has nothing to do in parallel; on a busy machine it spins against the
first one instead. Measured on the shared 2-core development machine at load average 10: the
paper's three-target formation took 3.7-11 s with OpenBLAS's default two threads, 0.3-0.4 s with
one; a horizon plan 4-8x slower (bench/horizon.py).
"""

from __future__ import annotations

from contextlib import AbstractContextManager
from functools import cache
from typing import Any

from threadpoolctl import ThreadpoolController

__all__ = ["single_blas_thread"]


@cache
def _controller() -> ThreadpoolController:
    # Looking the libraries up takes about a millisecond: once per process.
    return ThreadpoolController()


def single_blas_thread() -> AbstractContextManager[Any]:
    """A context in which BLAS (OpenBLAS, MKL, ...) runs on one thread; restored on exit."""
    return _controller().limit(limits=1, user_api="blas")
