"""The feature contract: a feature gives its value ``s``, its interaction matrix ``L`` and
whether ``L`` is defined, from one observation, in one pass.

Every feature of the library (:mod:`~omniservo.features.points`,
:mod:`~omniservo.features.rays`, :mod:`~omniservo.features.invariants`) returns an
:class:`Evaluated`; the schemes bind it to a law of :mod:`omniservo.control`.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

from omniservo.observation import Observation

Array = NDArray[np.float64]


class Evaluated(NamedTuple):
    """A feature at ``B`` observations: ``s (B, M)``; ``L (B, M, 6)`` on the sensor twist (m/s,
    rad/s), or None when it was not asked for; ``valid (B,)``, False where ``L`` is not defined
    (e.g. a zero range), or None where ``L`` is defined wherever the features are visible (the
    loop stops a trial whose features are not)."""

    s: Array
    L: Array | None
    valid: NDArray[np.bool_] | None = None


class Feature(Protocol):
    """A visual feature computed from an :class:`~omniservo.observation.Observation`."""

    @property
    def name(self) -> str: ...

    def evaluate(self, obs: Observation, rho: Array | None) -> Evaluated:
        """``s`` and, with the ranges ``rho: (B, F)`` (metres) the interaction matrix uses,
        ``L``; ``rho=None`` gives ``s`` alone."""
        ...
