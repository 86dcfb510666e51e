"""What a robot plant remembers of a run: each trial's joint positions and velocities per
iteration (``joints.csv``), its initial task error (the large projector's switch) and the
joint limit that stopped it.

The simulator calls the plant once per iteration with the rows of the running trials; the
rows carry their trial index, so the record is kept per trial whatever the loop compacts.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(eq=False)
class JointRecord:
    """Per-iteration joints of a run (mutable: one per run, owned by its plant).

    ``history`` False keeps only the limit stops and initial errors (large batches)."""

    history: bool = True
    k: int = 0
    steps: list[tuple[NDArray[np.int64], Array, Array]] = field(default_factory=list)
    stops: dict[int, tuple[int, str]] = field(default_factory=dict)
    failures: dict[int, tuple[int, str]] = field(default_factory=dict)
    e0: Array = field(default_factory=lambda: np.zeros(0))
    b0: Array | None = None

    def reset(self, B: int) -> None:
        """Start a run of ``B`` trials."""
        self.k, self.steps, self.stops, self.failures = 0, [], {}, {}
        self.e0 = np.full(B, np.nan)
        self.b0 = None

    def write(self, ids: NDArray[np.int64], q: Array, dq: Array) -> None:
        """Iteration ``k``'s joints ``q: (R, n)`` and velocities ``dq: (R, m)`` of trials ``ids: (R,)``."""
        if self.history:
            self.steps.append((ids.copy(), q.copy(), dq.copy()))

    def tick(self) -> None:
        """The end of an iteration."""
        self.k += 1

    def limit_hit(self, trial: int, message: str) -> None:
        """Trial ``trial`` would leave a joint's range at this iteration."""
        self.stops.setdefault(trial, (self.k, message))

    def no_solution(self, trial: int, message: str) -> None:
        """Trial ``trial`` got no finite joint velocities at this iteration (the QP failed)."""
        self.failures.setdefault(trial, (self.k, message))

    def initial_error(self, ids: NDArray[np.int64], e_norm: Array) -> Array:
        """Each trial's first ‖e‖ ``(R,)``, set from ``e_norm: (R,)`` on its first call."""
        unset = np.isnan(self.e0[ids])
        self.e0[ids[unset]] = e_norm[unset]
        return self.e0[ids]

    def initial_target(self, ids: NDArray[np.int64], b: Array) -> Array:
        """Each trial's first rate target ``(R, M)`` (smooth start), set from ``b: (R, M)`` on
        its first call."""
        if self.b0 is None or self.b0.shape[1] != b.shape[1]:
            self.b0 = np.full((self.e0.shape[0], b.shape[1]), np.nan)
        unset = np.isnan(self.b0[ids, 0])
        self.b0[ids[unset]] = np.where(np.isfinite(b[unset]), b[unset], 0.0)
        return self.b0[ids]

    def trial(self, b: int, n: int, m: int) -> tuple[Array, Array]:
        """Trial ``b``'s joints ``(K, n)`` and velocities ``(K, m)``, one row per iteration it ran."""
        qs, dqs = [], []
        for ids, q, dq in self.steps:
            rows = np.flatnonzero(ids == b)
            if rows.size:
                qs.append(q[rows[0]])
                dqs.append(dq[rows[0]])
        if not qs:
            return np.zeros((0, n)), np.zeros((0, m))
        return np.asarray(qs), np.asarray(dqs)
