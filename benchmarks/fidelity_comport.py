"""Comport et al. 2011, eq. 31–32: where the stability condition holds, and the bias term.

The condition is evaluated in the 6 × 6 form ``L̂⁺ L > 0``: every eigenvalue of ``L̂⁺ L`` has a
positive real part (eq. 32 prints the M × M product ``L L̂⁺``, which has rank 6 and so M − 6
zero eigenvalues: it is never positive definite for more than three rays). ``L`` is the true
interaction matrix of the measured lines — the known-centre matrix at the true centres and
ranges, whatever the law uses — and ``L̂`` the matrix the law inverts: the generalised
parametrisation's ``L(P⊥, ρ⊥)`` (with or without the range floor), the known-centre one from
noisy rays, or the desired pose's.

    python benchmarks/fidelity_comport.py runs      # along the Plücker built-ins
    python benchmarks/fidelity_comport.py random    # at 500 random poses within 180°

Prints the Markdown tables of ``docs/papers/comport.md``.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np

from omniservo.features.rays import model_ranges, ray_interaction
from omniservo.geometry import pose_to_matrix
from omniservo.scenarios.build import (
    build_camera,
    build_scheme,
    build_settings,
    desired_matrix,
    initial_matrix,
    target_points,
)
from omniservo.scenarios.loader import load_scenario
from omniservo.schemes import ranges
from omniservo.sim.simulator import run


def true_interaction(obs: Any, components: str) -> np.ndarray:
    """``L: (B, M, 6)`` of the observed lines at their true centres and ranges."""
    P = obs.sensor_points()
    C = np.broadcast_to(obs.centres, P.shape)
    q = P - C
    rho = np.linalg.norm(q, axis=-1)
    return ray_interaction(q / rho[..., None], C, rho, components)  # type: ignore[arg-type]


def model_interaction(scheme: Any, obs: Any, ref: Any, floor: float | None = None) -> np.ndarray:
    """``L̂: (B, M, 6)`` as the scheme's law forms it (``floor`` overrides its range floor)."""
    if scheme.law.interaction == "desired":
        return np.broadcast_to(ref.L, (obs.directions.shape[0],) + ref.L.shape[1:])
    geo = scheme.feature.lines(obs)
    depth = ranges(scheme.depth, geo.depth, ref.depth)
    if scheme.feature.parametrisation == "generalised":
        depth = model_ranges(depth, scheme.range_floor if floor is None else floor)
    L = scheme.feature.evaluate(obs, depth, geo.anchors).L
    if scheme.law.interaction == "mean":
        L = 0.5 * (L + ref.L)
    return L


def min_real_eigenvalue(L_hat: np.ndarray, L: np.ndarray) -> np.ndarray:
    """``min Re λ(L̂⁺ L)``, ``(B,)``, in chunks (the matrices have thousands of rows)."""
    out = []
    for k in range(0, L.shape[0], 25):
        X = np.linalg.pinv(L_hat[k : k + 25]) @ L[k : k + 25]
        out.append(np.linalg.eigvals(X).real.min(axis=-1))
    return np.concatenate(out)


class Probe:
    """Wraps a Plücker scheme and records ``min Re λ(L̂⁺ L)`` at every iteration."""

    def __init__(self, inner: Any) -> None:
        self.inner, self.name, self.values = inner, inner.name, []  # type: ignore[var-annotated]

    def reference(self, obs: Any) -> Any:
        self.ref = self.inner.reference(obs)
        return self.ref

    def step(self, obs: Any, ref: Any) -> Any:
        L = true_interaction(obs, self.inner.feature.components)
        self.values.append(float(min_real_eigenvalue(model_interaction(self.inner, obs, ref), L)[0]))
        return self.inner.step(obs, ref)


RUNS = [
    ("comport-generalised-sphere", []),
    ("comport-generalised-sphere-180", []),
    ("comport-generalised-sphere-moment-noise", []),
    ("comport-generalised-sphere-180", ["plucker.range_floor=0.0", "simulation.noise_direction=0.0"]),
    ("comport-nonoverlapping-stereo", []),
    ("comport-nonoverlapping-stereo", ['plucker.parametrisation="generalised"', "simulation.noise_px=0.5"]),
    ("comport-three-camera-rig", []),
    ("comport-three-camera-rig", ['plucker.parametrisation="generalised"', "simulation.noise_px=0.5"]),
    ("comport-nonoverlapping-stereo", ['control.interaction="desired"', "simulation.noise_px=0.5"]),
]


def along_runs() -> list[dict[str, Any]]:
    rows = []
    for name, sets in RUNS:
        sc = load_scenario(name, sets)
        camera = build_camera(sc.camera)
        probe = Probe(build_scheme(sc, camera))
        r = run(
            camera,
            probe,
            target_points(sc.target),
            desired_matrix(sc),
            initial_matrix(sc)[None],
            build_settings(sc),
        )
        v = np.array(probe.values)
        rows.append(
            {
                "scenario": name,
                "overrides": sets,
                "iterations": int(r.iterations[0]),
                "stop_reason": str(r.stop_reason[0]),
                "min_eig": float(v.min()),
                "first_eig": float(v[0]),
                "holds_fraction": float((v > 0).mean()),
            }
        )
    return rows


def random_starts(n: int, seed: int) -> np.ndarray:
    """As ``tests/sim/test_comport_scenarios.py``: angle uniform in [0, 180°] about a uniform
    axis, the position uniform in a 1.6 m ball around the desired (0, 0, 1)."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = rng.uniform(0.0, np.pi, (n, 1))
    offset = rng.normal(size=(n, 3))
    offset *= 1.6 * rng.uniform(0.0, 1.0, (n, 1)) ** (1 / 3) / np.linalg.norm(offset, axis=1, keepdims=True)
    return np.concatenate([offset + [0.0, 0.0, 1.0], axis * angle], axis=1)


def at_random_poses(n: int = 500) -> dict[str, Any]:
    poses = random_starts(n, 2011)
    angle = np.degrees(np.linalg.norm(poses[:, 3:], axis=1))
    out: dict[str, Any] = {"angle_deg": angle.tolist()}
    for label, sets, floor in [
        ("generalised, current, noise-free", ["simulation.noise_direction=0.0"], None),
        ("generalised, current, no range floor, noise-free", ["simulation.noise_direction=0.0"], 0.0),
        ("generalised, current, σ = 0.05 on q̂", [], None),
        ("generalised, desired", ['control.interaction="desired"', "simulation.noise_direction=0.0"], None),
        ("generalised, mean", ['control.interaction="mean"', "simulation.noise_direction=0.0"], None),
    ]:
        sc = load_scenario("comport-generalised-sphere", sets)
        sensor = build_camera(sc.camera)
        scheme = build_scheme(sc, sensor)
        pts, wMd = target_points(sc.target), desired_matrix(sc)
        feats = sensor.features(wMd, pts)
        ref = scheme.reference(sensor.observe(wMd[None], pts, feats))
        settings = build_settings(sc)
        vals = []
        for k in range(0, n, 25):
            T = pose_to_matrix(poses[k : k + 25])
            obs = sensor.observe(T, pts, feats, settings.noise, np.arange(k, min(k + 25, n)), 0)
            vals.append(
                min_real_eigenvalue(model_interaction(scheme, obs, ref, floor), true_interaction(obs, "both"))
            )
        out[label] = np.concatenate(vals).tolist()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["runs", "random"])
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    if args.what == "runs":
        rows = along_runs()
        print("| scenario | overrides | stop | iterations | min Re λ(L̂⁺L) along the run | at k = 0 | holds |")
        print("|---|---|---|---|---|---|---|")
        for r in rows:
            sets = ", ".join(f"`{s}`" for s in r["overrides"]) or "—"
            print(
                f"| `{r['scenario']}` | {sets} | {r['stop_reason']} | {r['iterations']} | {r['min_eig']:.3g} "
                f"| {r['first_eig']:.3g} | {100 * r['holds_fraction']:.0f} % |"
            )
        data: Any = rows
    else:
        data = at_random_poses()
        angle = np.array(data["angle_deg"])
        bins = [(0, 45), (45, 90), (90, 135), (135, 180)]
        head = " | ".join(f"{a}–{b}°" for a, b in bins)
        print(f"| L̂ | holds (all 500) | min Re λ | {head} |")
        print("|---|---|---|" + "---|" * len(bins))
        for label, vals in data.items():
            if label == "angle_deg":
                continue
            v = np.array(vals)
            cells = " | ".join(f"{100 * (v[(angle >= a) & (angle < b)] > 0).mean():.0f} %" for a, b in bins)
            print(f"| {label} | {100 * (v > 0).mean():.1f} % | {v.min():.3g} | {cells} |")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=1)


if __name__ == "__main__":
    main()
