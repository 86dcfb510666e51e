"""What the fused loops share with their driver (:mod:`omniservo.sim.fused_driver`): the code
of a trial paused for the per-operation solve, the chunk of iterations per compiled call, and
the interface of a run bound for a fused loop."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

PENDING = 100
"""A fused loop's code for a trial paused on a system for the per-operation solve."""

FUSED_CHUNK = 64
"""Iterations per compiled call when a record grows or a progress callback is called."""


class Fused(Protocol):
    """A run bound for a fused loop."""

    @property
    def rows(self) -> int:
        """The error's length ``M``."""
        ...

    def degenerate_why(self, detail: int) -> str:
        """The sentence of a degenerate stop whose kernel reported ``detail``."""
        ...

    def step(
        self, pixels: Array, e0: Array, first: bool
    ) -> tuple[bool, float, int, int, NDArray[np.bool_], Array]:
        """One step of the step API from measured pixels, compiled (or not done)."""
        ...

    def buffers(self, B: int) -> tuple[Any, ...]:
        """The per-run work arrays of ``B`` trials (the pending systems and their solutions)."""
        ...

    def solve(self, work: tuple[Any, ...], rows: NDArray[np.int64]) -> None:
        """Solve the pending systems of trials ``rows`` with the per-operation function."""
        ...

    def run(
        self,
        T: Array,
        ids: NDArray[np.uint64],
        state: tuple[Any, ...],
        k1: int,
        rec: tuple[Array, Array, Array, Array] | None,
        record_errors: bool,
    ) -> None:
        """Each running trial from its next iteration up to ``k1``, in place."""
        ...
