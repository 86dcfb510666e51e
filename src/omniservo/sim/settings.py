"""The settings of the batch loop (:func:`omniservo.sim.simulator.run`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from omniservo.noise import Noise


@dataclass(frozen=True)
class SimSettings:
    """Loop settings: period ``dt`` (s), at most ``iterations``, stop when ‖e‖ < ``stop_error``
    (0: never), divergence when ‖e‖ exceeds ``diverge_ratio`` times its initial value, the
    measurement ``noise`` (:class:`~omniservo.noise.Noise`: σ per kind of measurement and its
    seed), ``swapped_matches``: pairs of features whose current measurements are exchanged
    (matching errors, i.e. outliers), and ``window``: the number of final iterations over which
    the outcomes summarise ‖e‖ (:class:`~omniservo.sim.outcomes.Outcomes`). ``fused``: run the
    whole loop in compiled code where the sensor, scheme and plant have a fused loop
    (:mod:`omniservo.sim.fused`; the same results to round-off); False forces the
    per-operation loop, the reference the fused loops are tested against."""

    dt: float = 0.04
    iterations: int = 500
    stop_error: float = 1e-6
    diverge_ratio: float = 1e3
    swapped_matches: tuple[tuple[int, int], ...] = ()
    noise: Noise = field(default_factory=Noise)
    window: int = 50
    fused: bool = True

    def match_order(self, n: int) -> NDArray[np.int64] | None:
        """The wrong association of measurements to points that ``swapped_matches`` injects:
        the measurement of point ``j`` is reported as point ``i``'s and vice versa."""
        if not self.swapped_matches:
            return None
        order = np.arange(n)
        for i, j in self.swapped_matches:
            order[i], order[j] = order[j], order[i]
        return order
