"""Compiled loops over a batch, serial for small batches and multi-threaded for large ones.

A kernel is written once, as a ``numba.prange`` loop over ``nchunks`` chunks of the batch
(its last argument; each chunk allocates its own scratch space). :func:`batch_kernel`
compiles it twice and picks the threaded build, with four chunks per thread, from
:data:`PARALLEL_MIN` trials on, where the thread start-up cost is amortised; the serial
build gets one chunk.

Both builds are cached on disk (``cache=True``), each in a folder that :mod:`omniservo._cache`
names by a hash of the sources the kernel is built from (its own module and every module of a
compiled helper or constant it inlines, such as ``project_one``, ``lift_one``, ``plucker_one``,
``to_frame_one``, :func:`chunk_range`, …): Numba itself checks a cached kernel against its own
file only; with the hash, an edit recompiles the kernels that use the edited file, and only
those. Nothing needs clearing by hand.
"""

from __future__ import annotations

import os
import types
from collections.abc import Callable
from typing import Any

import numba

PARALLEL_MIN = 4096
RUN_PARALLEL_MIN = 64

# Numba's TBB threading layer, picked whenever a system libtbb is present, can hang the
# interpreter at exit (its pool is torn down while a wait is pending); the work-queue layer is
# always available and enough for one batch loop at a time. A user's NUMBA_THREADING_LAYER wins.
if "NUMBA_THREADING_LAYER" not in os.environ:
    _config: Any = numba.config  # set at run time by Numba: no typed attribute
    _config.THREADING_LAYER = "workqueue"


def batch_kernel(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Serial and threaded builds of ``fn``; the batch size is the first argument's length."""
    # error_model="numpy": a division by zero gives inf/NaN (which the callers check), not an
    # exception, and the compiled loops carry no per-division checks.
    serial = numba.njit(cache=True, nogil=True, error_model="numpy")(fn)
    threaded = numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy")(_twin(fn))

    def call(*args: Any) -> Any:
        if args[0].shape[0] >= PARALLEL_MIN:
            return threaded(*args, 4 * numba.get_num_threads())
        return serial(*args, 1)

    call.__doc__ = fn.__doc__
    call.__name__ = fn.__name__
    return call


def run_kernel(fn: Callable[..., Any]) -> Callable[..., Any]:
    """The threaded build of a kernel that runs whole servo runs per trial (a fused loop), for
    every batch: one call covers many iterations, so the thread start-up is amortised from a few
    trials on (:data:`RUN_PARALLEL_MIN`), and a batch below that runs as one chunk. The
    threaded build is also the faster one on a single thread, measured ~3× on the point-IBVS
    loop: the loop body outlined by the parallel compiler optimises better than the same body
    inside one function."""
    threaded = numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy")(_twin(fn))

    def call(*args: Any) -> Any:
        n = args[0].shape[0]
        return threaded(*args, 4 * numba.get_num_threads() if n >= RUN_PARALLEL_MIN else 1)

    call.__doc__ = fn.__doc__
    call.__name__ = fn.__name__
    return call


def _twin(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` under another qualified name. Numba's disk cache names a kernel's entries by the
    function's qualified name and line and keys them by signature alone, not by the compile
    options: two builds of one function share entries, and whichever is cached first is loaded
    for both — the threaded build then runs the serial code. The twin gets its own entries."""
    twin = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__)
    twin.__qualname__ = f"{fn.__qualname__}__threaded"
    twin.__doc__ = fn.__doc__
    return twin


@numba.njit(cache=True, inline="always")
def chunk_range(chunk: int, nchunks: int, n: int) -> range:  # pragma: no cover - compiled
    """The items ``[start, stop)`` of chunk ``chunk`` when ``n`` items are cut into ``nchunks``."""
    size = (n + nchunks - 1) // nchunks
    return range(chunk * size, min(n, (chunk + 1) * size))
