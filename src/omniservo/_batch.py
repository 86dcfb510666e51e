"""Compiled loops over a batch, serial for small batches and multi-threaded for large ones.

A kernel is written once, as a ``numba.prange`` loop over ``nchunks`` chunks of the batch
(its last argument; each chunk allocates its own scratch space). :func:`batch_kernel`
compiles it twice and picks the threaded build, with four chunks per thread, from
:data:`PARALLEL_MIN` trials on, where the thread start-up cost is amortised; the serial
build gets one chunk.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numba

PARALLEL_MIN = 4096


def batch_kernel(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Serial and threaded builds of ``fn``; the batch size is the first argument's length."""
    # error_model="numpy": a division by zero gives inf/NaN (which the callers check), not an
    # exception, and the compiled loops carry no per-division checks.
    serial = numba.njit(cache=True, nogil=True, error_model="numpy")(fn)
    threaded = numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy")(fn)

    def call(*args: Any) -> Any:
        if args[0].shape[0] >= PARALLEL_MIN:
            return threaded(*args, 4 * numba.get_num_threads())
        return serial(*args, 1)

    call.__doc__ = fn.__doc__
    call.__name__ = fn.__name__
    return call


@numba.njit(cache=True, inline="always")
def chunk_range(chunk: int, nchunks: int, n: int) -> range:  # pragma: no cover - compiled
    """The items ``[start, stop)`` of chunk ``chunk`` when ``n`` items are cut into ``nchunks``."""
    size = (n + nchunks - 1) // nchunks
    return range(chunk * size, min(n, (chunk + 1) * size))
