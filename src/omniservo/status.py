"""Status codes: why a trial stops (:class:`StopReason`) and why a feature or an estimate is
degenerate (:class:`Status`, with its one message table, :func:`status_message` and
:func:`is_valid`).

Compiled kernels cannot take enum members; they use the plain integers of these enums
(``int(StopReason.CONVERGED)``), which Numba freezes as constants.
"""

from __future__ import annotations

from enum import IntEnum, IntFlag

import numpy as np
from numpy.typing import ArrayLike, NDArray


class StopReason(IntEnum):
    """Per-trial state of the servo loop, in the precedence of :func:`omniservo.sim.stop.classify`.

    ``NON_FINITE`` (a non-finite error or twist) is reported as ``"diverged"``, as is ``DIVERGED``
    (‖e‖ past ``diverge_ratio`` × its initial value). ``MAX_ITERATIONS`` is the state of a trial
    still running when the iterations run out. ``JOINT_LIMIT``: a robot's joint would leave its
    range (reported by the robot plant, :mod:`omniservo.robots.run`).
    """

    RUNNING = 0
    FEATURES_LOST = 1
    DEGENERATE = 2
    NON_FINITE = 3
    DIVERGED = 4
    CONVERGED = 5
    MAX_ITERATIONS = 6
    JOINT_LIMIT = 7

    @property
    def label(self) -> str:
        """The name a result reports: ``"converged"``, ``"max_iterations"``, ``"features_lost"``,
        ``"degenerate"``, ``"diverged"`` (or ``"running"``)."""
        return "diverged" if self is StopReason.NON_FINITE else self.name.lower()


STOP_REASONS = ("converged", "max_iterations", "features_lost", "degenerate", "diverged", "joint_limit")
"""The stop reasons a finished trial can report."""


class Status(IntFlag):
    """Why an estimate or a feature is degenerate: one bit per reason, ``OK`` (0) when none.

    The homography estimators (:mod:`omniservo.estimation`) report exactly one of their reasons
    per trial, or ``OK``, in an ``int8`` word (their bits are the five lowest). Tahri's rotation
    vector (:mod:`omniservo.features.rotation_vector`) combines its bits in an ``int16`` word.
    Every bit but the two warnings (:data:`WARNINGS`) is in :data:`INVALID`: the result is not
    to be used.
    """

    OK = 0
    # homography estimation
    TOO_FEW_PAIRS = 1 << 0
    """Fewer than 4 usable point pairs."""
    COLLINEAR = 1 << 1
    """All usable points but at most one lie on one great circle."""
    ILL_CONDITIONED = 1 << 2
    """The DLT null space is not one-dimensional (or barely so)."""
    NEGATIVE_DET = 1 << 3
    """``det H ≤ 0``: the camera crossed the target plane."""
    NO_CONSENSUS = 1 << 4
    """RANSAC: fewer than 4 inliers."""
    # rotation vector
    TOO_FEW_POINTS = 1 << 5
    """Fewer than 3 points (2 for the two-point rotation vector)."""
    NON_FINITE = 1 << 6
    """A NaN or infinite ray."""
    NO_CENTROID = 1 << 7
    """The desired rays sum to (nearly) zero."""
    COINCIDENT = 1 << 8
    """The desired rays do not spread about their centroid direction (two-point: they are parallel)."""
    CURRENT_DEGENERATE = 1 << 9
    """The current virtual points collapse."""
    ISOTROPIC = 1 << 10
    """Warning: no major axis; the fallback axis was used."""
    AXIS_ALONG_CENTROID = 1 << 11
    """Warning: the major covariance axis is along the centroid; the fallback axis was used."""


WARNINGS = Status.ISOTROPIC | Status.AXIS_ALONG_CENTROID
"""Bits that leave the result valid (exact under pure rotations), only reported."""
INVALID = Status(sum(int(bit) for bit in Status) & ~int(WARNINGS))
"""Bits that invalidate a result: every bit but the warnings."""

_MESSAGES: dict[Status, str] = {
    Status.TOO_FEW_PAIRS: "Fewer than 4 usable point pairs: a homography needs at least 4",
    Status.COLLINEAR: (
        "The points are degenerate: all but at most one of them lie on one great circle of the "
        "sphere (coplanar rays through its centre), so the homography is not determined"
    ),
    Status.ILL_CONDITIONED: (
        "The homography is ill-conditioned: the two smallest singular values of the DLT system "
        "are too close, so the rays do not single out one homography (repeated or nearly "
        "degenerate points, noise as large as the geometry, or wrong matches: try RANSAC)"
    ),
    Status.NEGATIVE_DET: (
        "det(H) ≤ 0: the camera has crossed the target plane (the two views see opposite sides)"
    ),
    Status.NO_CONSENSUS: "RANSAC found no consensus: fewer than 4 points agree with any homography",
    Status.TOO_FEW_POINTS: "Too few points (the rotation vector needs 3, the two-point one 2)",
    Status.NON_FINITE: "A ray is NaN or infinite",
    Status.NO_CENTROID: "The desired rays sum to (nearly) zero: the centroid direction is undefined",
    Status.COINCIDENT: "The desired rays (nearly) coincide: no second axis can be attached to them",
    Status.CURRENT_DEGENERATE: "The current virtual points collapse: the current basis is undefined",
    Status.ISOTROPIC: "Warning: the two principal moments are equal; the fallback axis was used",
    Status.AXIS_ALONG_CENTROID: (
        "Warning: the major covariance axis is along the centroid; the fallback was used"
    ),
}
"""One clause per bit, as it opens a message."""

OK_MESSAGE = "No degeneracy."
"""The default sentence for a zero status word."""


def _inside(clause: str) -> str:
    """``clause`` as it reads after ``"; "``: a capitalised first word (not an acronym) in lower case."""
    return clause[0].lower() + clause[1:] if clause[1:2].islower() else clause


def status_message(code: int | np.integer | NDArray[np.integer], ok: str = OK_MESSAGE) -> str:
    """One sentence for a status word (an int, a :class:`Status` or a 0-d array).

    The clauses of the bits set, in bit order, joined by ``"; "``, then ``"."``; unknown bits are
    named in hexadecimal. ``ok`` is the sentence for a zero word: what succeeded (e.g. ``"The
    homography was estimated."``).
    """
    code = int(code)
    if code == 0:
        return ok
    parts = [msg for bit, msg in _MESSAGES.items() if code & bit]
    unknown = code & ~sum(_MESSAGES)
    if unknown:
        parts.append(f"Unknown bits {unknown:#x}")
    return "; ".join([parts[0], *map(_inside, parts[1:])]) + "."


def is_valid(code: ArrayLike) -> NDArray[np.bool_]:
    """Mask ``(...)`` of the status words ``code: (...)`` (ints or arrays) without an :data:`INVALID` bit."""
    return np.asarray((np.asarray(code, dtype=np.int64) & int(INVALID)) == 0)
