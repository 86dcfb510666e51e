"""Fused loops: a whole servo run per trial in compiled code, for the sensor, scheme and plant
combinations that have one.

The per-operation loop (:func:`omniservo.sim.simulator.run`) pays Python's overhead on every
operation of every iteration (about 25 batch calls); a fused loop pays it once per run, or once
per chunk of :data:`FUSED_CHUNK` iterations when a full record grows or a progress callback
waits. Where its compiled solve cannot certify a least-squares system, a trial pauses and
Python solves that system with the per-operation function (:func:`~omniservo.linalg.lstsq`,
whose SVD the kernels do not reimplement), then the trial resumes. A fused loop is built from
the same compiled helpers as the per-operation functions (``project_one``, ``lift_one``,
``normal_solve_one``, ``classify_one``, …), one kernel source per scheme, and gives the same
results to round-off. :func:`bind_fused` returns None wherever no fused loop applies, and the
per-operation loop runs.

Fused today, on one central camera carried by the free-flying plant, with pixel noise and
swapped matches: point-feature IBVS (normalised image points or points on the sphere, the
pseudo-inverse law with any gain, interaction choice, depth policy, DOF selection and
saturation; :mod:`omniservo.sim.fused.points`) and Benhimane–Malis homography servoing (the
planar homography without RANSAC; :mod:`omniservo.sim.fused.homography`); and on a camera
rig, Plücker-ray servoing referred to the known centres (:mod:`omniservo.sim.fused.plucker`).
The parts every scheme shares are in :mod:`omniservo.sim.fused.central`.
"""

from omniservo.sim.fused.binding import bind_fused, fused_loop_applies
from omniservo.sim.fused.contract import FUSED_CHUNK, PENDING, Fused

__all__ = ["FUSED_CHUNK", "PENDING", "Fused", "bind_fused", "fused_loop_applies"]
