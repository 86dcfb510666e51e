"""The library's simulator (the compiled loop where one exists) against a reference loop written
here: reference features + reference law + ``wMc ← wMc · exp(twist · dt)``, noise-free, for
the first 50 iterations of one built-in per family.

The reference loop takes the scene's geometry directly (rays ``X/‖X‖``, the true ``cMc*``, the
target plane), where the library goes through pixels, lifting and, for the homography-based
schemes, an estimated and decomposed homography. Tolerances: 1e-9 where only the camera
model's round trip separates the two; the estimated ones are stated per scenario.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import omniservo
from omniservo.scenarios.build import build_camera, desired_matrix, initial_matrix, target_points
from omniservo.scenarios.loader import load_scenario
from tests.reference import features as ref
from tests.reference import laws

K_ITER = 50
TOLERANCE = {
    "ibvs-perspective": 1e-9,
    "ibvs-sphere-parabolic": 1e-9,
    "benhimane-parabolic": 1e-9,
    "tahri-rotation": 1e-9,
    "comport-nonoverlapping-stereo": 1e-9,
    "malis-2.5d-hyperbolic": 1e-9,
    "pbvs-hyperbolic-homography": 1e-9,
}


VARIANTS = [
    ("ibvs-perspective", ['control.interaction="mean"']),
    ("ibvs-perspective", ['control.interaction="desired"']),
    ("ibvs-perspective", ["control.dof=[1, 1, 1, 0, 0, 1]"]),
    ("ibvs-perspective", ["control.gain={lambda0 = 2.0, lambda_inf = 0.3, slope0 = 5.0}"]),
    ("ibvs-perspective", ['control.depth="desired"']),
    ("ibvs-perspective", ["control.depth=0.9"]),
    ("ibvs-sphere-parabolic", ['control.interaction="mean"', 'control.depth="desired"']),
    ("comport-nonoverlapping-stereo", ['control.interaction="mean"']),
    ("comport-nonoverlapping-stereo", ['plucker.parametrisation="generalised"', 'plucker.bias="estimated"']),
    ("comport-nonoverlapping-stereo", ['plucker.components="direction"']),
    ("tahri-rotation", ['invariants.translation_feature="area"']),
    ("ibvs-perspective", ["control.max_linear=0.05", "control.max_angular_deg=3.0"]),
    ("ibvs-sphere-parabolic", ['scheme="ibvs-points"']),
    ("ibvs-sphere-parabolic", ['scheme="ibvs-points"', "control.max_linear=0.02"]),
    ("malis-2.5d-hyperbolic", ["control.dof=[1, 1, 1, 1, 1, 0]", 'control.interaction="mean"']),
    ("pbvs-hyperbolic-homography", ["control.max_angular=0.05", 'control.interaction="desired"']),
    (
        "ibvs-sphere-parabolic",
        ["control.gain={lambda0 = 1.5, lambda_inf = 0.2, slope0 = 4.0}", "control.dof=[0, 1, 1, 1, 1, 0]"],
    ),
    (
        "benhimane-parabolic",
        ["homography.control_point=2", "homography.lambda_v=0.7", "homography.lambda_w=1.3"],
    ),
    ("benhimane-parabolic", ["control.max_linear=0.1", "control.max_angular=0.05"]),
    ("comport-nonoverlapping-stereo", ["control.max_linear=0.01", "control.dof=[1, 1, 0, 1, 1, 1]"]),
    ("comport-nonoverlapping-stereo", ["control.gain={lambda0 = 1.0, lambda_inf = 0.1, slope0 = 2.0}"]),
    ("tahri-rotation", ['invariants.translation_feature="cos_alpha"', 'invariants.rotation="two_points"']),
]
"""Options of the compiled point and Plücker loops (interaction choice, DOF selection, adaptive
gain, depth policy), each against the same reference loop (1e-9)."""


def in_frame(aMw: np.ndarray, Pw: np.ndarray) -> np.ndarray:
    """World points ``(N, 3)`` in frame a, ``(1, N, 3)``."""
    return (Pw @ aMw[:3, :3].T + aMw[:3, 3])[None]


def gain_of(control: object) -> object:
    g = control.gain  # type: ignore[attr-defined]
    if isinstance(g, float):
        return laws.constant_gain(g)
    return laws.adaptive_gain(g.lambda0, g.lambda_inf, g.slope0)


def limits(control: object) -> tuple[float | None, float | None]:
    deg = control.max_angular_deg  # type: ignore[attr-defined]
    return control.max_linear, math.radians(deg) if deg is not None else control.max_angular  # type: ignore[attr-defined]


class ReferenceLoop:
    """One scenario's reference controller: ``twist(wMc) → (1, 6)``."""

    def __init__(self, name: str, sc: object) -> None:
        self.sc = sc
        self.Pw = target_points(sc.target)  # type: ignore[attr-defined]
        self.wMcd = desired_matrix(sc)  # type: ignore[arg-type]
        self.sensor = build_camera(sc.camera)  # type: ignore[attr-defined]
        self.scheme = sc.scheme  # type: ignore[attr-defined]
        self.gain = gain_of(sc.control)  # type: ignore[attr-defined]
        self.dof = tuple(bool(f) for f in sc.control.dof)  # type: ignore[attr-defined]
        self.max_linear, self.max_angular = limits(sc.control)  # type: ignore[attr-defined]
        Xd = in_frame(np.linalg.inv(self.wMcd), self.Pw)
        self.Xd = Xd
        self.Sd = Xd[0] / ref.norm(Xd[0])[:, None]
        if self.scheme == "plucker":
            rMc = np.asarray(self.sensor.rMc)
            self.C = rMc[:, :3, 3]
            # each point is seen by the camera it lies in front of
            front = np.stack([(in_frame(np.linalg.inv(M), Xd[0])[0][:, 2] > 0) for M in rMc], 1)
            assert (front.sum(1) == 1).all()
            self.cam_of = front.argmax(1)
            self.plk = sc.plucker  # type: ignore[attr-defined]
            self.s_star, self.L_star = self.lines(Xd)
        if self.scheme == "invariants":
            cam = self.sensor
            self.K, self.xi = np.asarray(cam.K), float(cam.xi)
            m = ref.image_points(Xd, self.xi)[0].reshape(1, -1, 2)
            uv = m @ self.K[:2, :2].T + self.K[:2, 2]
            self.kind = sc.invariants.translation_feature if sc.invariants else "weighted_inv_d"  # type: ignore[attr-defined]
            self.w = ref.pair_weights(uv, self.K, self.xi) if self.kind == "weighted_inv_d" else None
            self.st_star = ref.invariants(self.kind, Xd, self.w)[0]
            two = sc.invariants is not None and sc.invariants.rotation == "two_points"  # type: ignore[attr-defined]
            self.coef = ref.two_point_coefficients(len(self.Sd)) if two else None
        if self.scheme == "homography":
            n, *_ = np.linalg.lstsq(Xd[0], np.ones(len(Xd[0])), rcond=None)  # n*ᵀ X* = 1
            self.n_star = n
            c = self.Sd.mean(0)
            point = sc.homography.control_point  # type: ignore[attr-defined]
            self.control = c / np.linalg.norm(c) if point == "mean" else self.Sd[int(point)]
            h = sc.homography  # type: ignore[attr-defined]
            g = sc.control.gain  # type: ignore[attr-defined]
            self.lv = h.lambda_v if h.lambda_v is not None else g
            self.lw = h.lambda_w if h.lambda_w is not None else g

    def model_ranges(self, P: np.ndarray, s: np.ndarray) -> np.ndarray:
        """The generalised parametrisation's signed ranges from ``P⊥``, each ``|ρ⊥|`` raised to
        ``range_floor`` times the trial's median (see :func:`omniservo.features.rays.model_ranges`)."""
        A = ref.closest_point(s)
        q = s[:, : s.shape[1] // 2].reshape(A.shape)
        rho = np.sum((P - A) * q, -1)
        low = self.plk.range_floor * np.median(np.abs(rho), -1, keepdims=True)
        return np.where(np.abs(rho) < low, np.where(rho < 0, -low, low), rho)

    def lines(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The Plücker task and its ``L`` at rig-frame points ``P: (1, F, 3)``."""
        C = self.C[self.cam_of]
        s, L = ref.plucker(P, C)
        if self.plk is not None and self.plk.parametrisation == "generalised":
            A = ref.closest_point(s)
            L = ref.plucker(P, C, anchors=A, ranges=self.model_ranges(P, s))[1]
            if not hasattr(self, "anchor_star"):
                self.anchor_star = A
        comp = "both" if self.plk is None else self.plk.components
        return ref.select_components(s, comp, -1), ref.select_components(L, comp, -2)

    def twist(self, wMc: np.ndarray) -> np.ndarray:
        sc, scheme = self.sc, self.scheme
        X = in_frame(np.linalg.inv(wMc), self.Pw)
        interaction = sc.control.interaction  # type: ignore[attr-defined]
        if scheme in ("ibvs-points", "ibvs-sphere"):
            depth = sc.control.depth  # type: ignore[attr-defined]
            rays = X / ref.norm(X)[..., None]
            if depth == "desired":  # L at the current rays with the desired ranges
                X_L = rays * ref.norm(self.Xd)[..., None]
            elif depth == "true":
                X_L = X
            else:
                X_L = rays * float(depth)
            X_Ld = self.Xd if depth in ("true", "desired") else self.Sd[None] * float(depth)
            if scheme == "ibvs-points":
                xi = float(self.sensor.xi)
                s, s_d = ref.image_points(X, xi)[0], ref.image_points(self.Xd, xi)[0]
                L, L_d = ref.image_points(X_L, xi)[1], ref.image_points(X_Ld, xi)[1]
            else:
                s, s_d = ref.sphere_points(X)[0], ref.sphere_points(self.Xd)[0]
                L, L_d = ref.sphere_points(X_L)[1], ref.sphere_points(X_Ld)[1]
            tw = laws.pseudo_inverse_law(s - s_d, L, L_d, interaction, self.gain, self.dof)
        elif scheme == "homography":
            cMcd = np.linalg.inv(wMc) @ self.wMcd
            e, _ = ref.homography_task(cMcd[None, :3, :3], cMcd[None, :3, 3], self.n_star, self.control)
            tw = laws.homography_law(e, self.lv, self.lw)
        elif scheme == "invariants":
            s_t, L_t = ref.invariants(self.kind, X, self.w)
            tu, L_tu = ref.rotation_vector(X, self.Sd, self.coef)
            tw = laws.decoupled_law(s_t - self.st_star, L_t, tu, L_tu, self.gain)
        elif scheme == "plucker":
            P = in_frame(np.linalg.inv(wMc), self.Pw)
            s, L = self.lines(P)
            e = s - self.s_star
            bias = None
            generalised = self.plk is not None and self.plk.parametrisation == "generalised"
            if generalised and self.plk.bias == "estimated":  # Ṗ⊥ ≈ −λ (P⊥ − P⊥*)
                full = ref.plucker(P, self.C[self.cam_of])[0]
                rate = -self.gain(e)[:, None, None] * (ref.closest_point(full) - self.anchor_star)
                bias = ref.plucker_bias(P, full, rate, self.model_ranges(P, full))
                bias = ref.select_components(bias, self.plk.components, -1)
            tw = laws.pseudo_inverse_law(e, L, self.L_star, interaction, self.gain, self.dof, bias)
        elif scheme == "2.5d":
            p = sc.homography.control_point  # type: ignore[attr-defined]
            cdRc = (np.linalg.inv(self.wMcd) @ wMc)[None, :3, :3]
            rho_star = ref.norm(self.Xd[0, p])
            s, L = ref.two_half_d(X[:, p], np.array([rho_star]), cdRc)
            s_d, L_d = ref.two_half_d(self.Xd[:, p], np.array([rho_star]), np.eye(3)[None])
            tw = laws.pseudo_inverse_law(s - s_d, L, L_d, interaction, self.gain, self.dof)
        else:
            assert scheme == "pbvs"
            s, L = ref.pbvs((np.linalg.inv(self.wMcd) @ wMc)[None])
            L_d = ref.pbvs(np.eye(4)[None])[1]
            tw = laws.pseudo_inverse_law(s, L, L_d, interaction, self.gain, self.dof)
        return laws.saturate(tw, self.max_linear, self.max_angular)


def pose_vector(M: np.ndarray) -> np.ndarray:
    return np.concatenate([M[:3, 3], Rotation.from_matrix(M[:3, :3]).as_rotvec()])


CASES = [(name, []) for name in TOLERANCE] + VARIANTS


@pytest.mark.parametrize(("name", "overrides"), CASES, ids=[" ".join([n, *o]) for n, o in CASES])
def test_first_iterations_match_the_reference_loop(name: str, overrides: list[str]) -> None:
    sc = load_scenario(
        name,
        [
            f"simulation.iterations={K_ITER}",
            "simulation.noise_px=0.0",
            "simulation.stop_error=0.0",
            *overrides,
        ],
    )
    result = omniservo.simulate(sc)
    K = int(result.iterations[0])
    assert K == K_ITER, result.stop_reason
    loop = ReferenceLoop(name, sc)
    wMc = initial_matrix(sc)
    dt = sc.simulation.dt
    tol = TOLERANCE[name]
    for k in range(K):
        tw = loop.twist(wMc)
        np.testing.assert_allclose(
            result.poses[0, k], pose_vector(wMc), rtol=0, atol=tol, err_msg=f"pose {k}"
        )
        np.testing.assert_allclose(result.twists[0, k], tw[0], rtol=0, atol=tol, err_msg=f"twist {k}")
        wMc = laws.move(wMc[None], tw, dt)[0]
