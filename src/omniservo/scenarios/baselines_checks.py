"""Cross-table checks of the baselines' scenario keys: ``[homography] plane = "virtual"`` and
``virtual_points``, the 2½D point, and the ``[pbvs]`` table, against the scheme and the number
of target points (called by :class:`~omniservo.scenarios.schema.Scenario`'s validation)."""

from __future__ import annotations

from typing import Any

from omniservo.scenarios import limits


def check_baselines(scheme: str, homography: Any, pbvs: Any, n: int) -> None:
    """Raise ``ValueError`` (one line naming the key) where the ``[homography]`` table
    ``homography`` (a ``HomographyCfg`` or None) or the ``[pbvs]`` table ``pbvs`` (a ``PBVSCfg``
    or None) does not fit ``scheme`` and the ``n`` target points."""
    if pbvs is not None and scheme != "pbvs":
        raise ValueError(f"the [pbvs] table is for scheme = 'pbvs', not {scheme!r}")
    if scheme == "pbvs" and pbvs is not None and pbvs.pose == "pnp" and homography is not None:
        raise ValueError("the [homography] table is unused with pbvs.pose = 'pnp'")
    if homography is None:
        return
    vp = homography.virtual_points
    if vp is not None:
        if max(vp) >= n:
            raise ValueError(
                f"homography.virtual_points: {limits.quote(vp)} are not target point indices < {n}"
            )
        if n < 8:
            raise ValueError(f"homography.plane: a virtual plane needs at least 8 target points, got {n}")
    if scheme in ("2.5d", "pbvs") and (homography.lambda_v is not None or homography.lambda_w is not None):
        raise ValueError(f"homography.lambda_v/lambda_w: {scheme} uses the [control] gain")
    cp = homography.control_point
    if scheme == "2.5d" and isinstance(cp, int):
        if cp >= n:
            raise ValueError(f"homography.control_point: {limits.quote(cp)} is not a target point index")
        if vp is not None and cp not in vp:
            raise ValueError(
                "homography.control_point: the 2.5d point must be one of virtual_points (its depth ratio "
                "comes from the plane's homography)"
            )
