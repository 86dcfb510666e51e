"""The contract of every feature the library offers, against the independent references.

For random scenes (hypothesis: seed, ξ ∈ [0, 2.5], focal length) each case checks
(a) the library's ``s`` and ``L`` equal the reference's (1e-9, relative to the entries' scale),
(b) ``L·x`` equals the central difference of ``s`` along the real rigid motion ``exp(h·x)``
    (h = 1e-6; truncation O(h²)·‖s‴‖ plus round-off O(ε/h): tolerance 1e-6 relative), for the
    reference and the library,
(c) a batch of B trials equals B single-trial calls (bit for bit up to 1e-12),
(d) the shapes ``s: (B, M)``, ``L: (B, M, 6)``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from omniservo.cameras.unified import UnifiedCamera
from omniservo.features import homography as lib_h
from omniservo.features import invariants as lib_inv
from omniservo.features import pose as lib_pose
from omniservo.features import rays as lib_rays
from omniservo.features import rotation_vector as lib_rv
from omniservo.features.points import RigPoints, image_points_interaction, sphere_points_interaction
from omniservo.geometry import inverse, twist_transform
from tests.reference import features as ref
from tests.reference.laws import twist_matrix

B, N, H = 3, 5, 1e-6
Eval = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]


def scene(rng: np.random.Generator) -> np.ndarray:
    """``B`` trials of ``N`` points in front of the camera, ``(B, N, 3)`` metres."""
    X = rng.uniform([-0.8, -0.8, 0.8], [0.8, 0.8, 2.5], size=(B, N, 3))
    return X


def rotation(rng: np.random.Generator, scale: float) -> np.ndarray:
    return expm(ref.skew(rng.normal(size=3) * scale))


def moved(X: np.ndarray, M: np.ndarray) -> np.ndarray:
    """World-fixed points seen from the camera after it moves by ``M: (B, 4, 4)``."""
    Mi = np.linalg.inv(M)
    return np.einsum("bij,bnj->bni", Mi[:, :3, :3], X) + Mi[:, None, :3, 3]


def make_cases(rng: np.random.Generator, xi: float, f: float) -> dict[str, Eval]:
    X = scene(rng)
    K = np.array([[f, 0.0, 320.0], [0.0, f, 240.0], [0.0, 0.0, 1.0]])
    cam = UnifiedCamera(f, f, 320.0, 240.0, xi=xi)
    cases: dict[str, Eval] = {}

    def points(M: np.ndarray, sel: np.ndarray) -> tuple:
        Y = moved(X[sel], M)
        s_ref, L_ref = ref.image_points(Y, xi)
        rho = ref.norm(Y)
        m = s_ref.reshape(len(sel), N, 2)
        return (
            m.reshape(len(sel), -1),
            image_points_interaction(cam, m, rho, Y / rho[..., None]),
            s_ref,
            L_ref,
        )

    def sphere(M: np.ndarray, sel: np.ndarray) -> tuple:
        Y = moved(X[sel], M)
        s_ref, L_ref = ref.sphere_points(Y)
        rho = ref.norm(Y)
        return (
            (Y / rho[..., None]).reshape(len(sel), -1),
            sphere_points_interaction(Y / rho[..., None], rho),
            s_ref,
            L_ref,
        )

    cases["image points"], cases["sphere points"] = points, sphere

    # homography: target plane through the points' desired positions, n*ᵀ X* = 1
    n_dir = ref.skew(rng.normal(size=3) * 0.2)
    n_star = (expm(n_dir) @ np.array([0.0, 0.0, 1.0])) / rng.uniform(0.8, 2.0)
    Xs_star = np.array([0.1, -0.05, 1.0]) / np.linalg.norm([0.1, -0.05, 1.0])
    R0 = np.stack([rotation(rng, 0.4) for _ in range(B)])
    t0 = rng.normal(size=(B, 3)) * 0.3

    def homography(M: np.ndarray, sel: np.ndarray) -> tuple:
        Mi = np.linalg.inv(M)  # cMc* after the motion: M⁻¹ cMc*
        R = Mi[:, :3, :3] @ R0[sel]
        t = np.einsum("bij,bj->bi", Mi[:, :3, :3], t0[sel]) + Mi[:, :3, 3]
        e_ref, L_ref = ref.homography_task(R, t, n_star, Xs_star)
        Hm = R + t[:, :, None] * n_star[None, None, :]
        return lib_h.task_function(Hm, Xs_star), lib_h.interaction_matrix(R, t, n_star, Xs_star), e_ref, L_ref

    cases["homography task"] = homography

    uv_star = np.stack([cam.project(X[b]) for b in range(B)])
    for kind in lib_inv.TRANSLATION_KINDS:

        def inv(M: np.ndarray, sel: np.ndarray, kind: str = kind) -> tuple:
            Y = moved(X[sel], M)
            w_ref = ref.pair_weights(uv_star[sel], K, xi) if kind == "weighted_inv_d" else None
            w_lib = lib_inv.pair_weights(cam, uv_star[sel]) if kind == "weighted_inv_d" else None
            rho = ref.norm(Y)
            out = lib_inv.translation_invariants(kind, Y / rho[..., None], rho, w_lib)  # type: ignore[arg-type]
            s_ref, L_ref = ref.invariants(kind, Y, w_ref)
            return out.s, out.L, s_ref, L_ref

        cases[f"invariant {kind}"] = inv

    S_star = X[0] / ref.norm(X[0])[:, None]
    R_rot = np.stack([rotation(rng, 0.5) for _ in range(B)])

    def rot(M: np.ndarray, sel: np.ndarray) -> tuple:
        Y = moved(np.einsum("bij,nj->bni", R_rot[sel], X[0]) + 0.05, M)
        rho = ref.norm(Y)
        r = lib_rv.rotation_feature(Y / rho[..., None], lib_rv.virtual_point_reference(S_star), rho)
        s_ref, L_ref = ref.rotation_vector(Y, S_star)
        return r.thetau, r.interaction(), s_ref, L_ref

    cases["rotation vector"] = rot

    for variant in ("two_points", "covariance"):

        def rot_v(M: np.ndarray, sel: np.ndarray, variant: str = variant) -> tuple:
            Y = moved(np.einsum("bij,nj->bni", R_rot[sel], X[0]) + 0.05, M)
            rho = ref.norm(Y)
            if variant == "two_points":
                lib_ref, coef = lib_rv.two_point_reference(S_star), ref.two_point_coefficients(N)
            else:
                lib_ref = lib_rv.virtual_point_reference(S_star, rule="covariance")
                coef = ref.virtual_coefficients(S_star, rule="covariance")
            r = lib_rv.rotation_feature(Y / rho[..., None], lib_ref, rho)
            s_ref, L_ref = ref.rotation_vector(Y, S_star, coef)
            return r.thetau, r.interaction(), s_ref, L_ref

        cases[f"rotation vector {variant}"] = rot_v

    rMc = np.stack([np.eye(4), np.eye(4)])
    rMc[0, :3, 3] = [0.0, 0.0, 0.1]
    rMc[1, :3, :3] = rotation(rng, 0.2)
    rMc[1, :3, 3] = [0.1, 0.0, -0.1]
    cams = (cam, UnifiedCamera(f, f, 320.0, 240.0, xi=0.5 * xi))
    cam_of = np.arange(N) % 2
    for rig_kind in ("image", "sphere"):

        def rig(M: np.ndarray, sel: np.ndarray, rig_kind: str = rig_kind) -> tuple:
            P = moved(X[sel], M)
            s_ref, L_ref = ref.rig_points(P, rMc, cam_of, rig_kind, np.array([xi, 0.5 * xi]))
            cMr = np.linalg.inv(rMc)[cam_of]
            Xc = np.einsum("fij,bfj->bfi", cMr[:, :3, :3], P) + cMr[:, :3, 3]
            rho = ref.norm(Xc)
            m = np.stack(
                [ref.image_points(Xc[:, k : k + 1], [xi, 0.5 * xi][cam_of[k]])[0] for k in range(N)], 1
            )
            obs = _RigObs(m, Xc / rho[..., None], cam_of)
            feature = RigPoints(rig_kind, cams, twist_transform(inverse(rMc)))  # type: ignore[arg-type]
            return feature.value(obs), feature.interaction(obs, rho), s_ref, L_ref  # type: ignore[arg-type]

        cases[f"rig {rig_kind} points"] = rig

    C = np.array([[0.0, 0.0, 0.1], [0.1, 0.0, -0.1], [-0.1, 0.05, 0.0], [0.0, 0.1, 0.05], [0.05, -0.1, 0.0]])
    for comp in ("both", "direction", "moment"):

        def plk(M: np.ndarray, sel: np.ndarray, comp: str = comp) -> tuple:
            P = moved(X[sel], M)
            s_ref, L_ref = ref.plucker(P, C)
            q = s_ref[:, : 3 * N].reshape(len(sel), N, 3)
            L_lib = lib_rays.ray_interaction(q, np.broadcast_to(C, q.shape), ref.norm(P - C), comp)  # type: ignore[arg-type]
            s_lib = lib_rays.PluckerRays(components=comp).value(  # type: ignore[arg-type]
                _LineObs(q, np.cross(q, np.broadcast_to(C, q.shape)))
            )
            return (
                s_lib,
                L_lib,
                ref.select_components(s_ref, comp, -1),
                ref.select_components(L_ref, comp, -2),
            )

        cases[f"plucker known-centre {comp}"] = plk

    def gen(M: np.ndarray, sel: np.ndarray) -> tuple:
        P = moved(X[sel], M)
        s_ref, _ = ref.plucker(P, C)
        A = ref.closest_point(s_ref)
        _, L_ref = ref.plucker(P, C, anchors=A)
        q = s_ref[:, : 3 * N].reshape(len(sel), N, 3)
        depth = np.sum((P - A) * q, -1)
        gen.points = P  # type: ignore[attr-defined]
        return s_ref, lib_rays.ray_interaction(q, A, depth), s_ref, L_ref

    cases["plucker generalised"] = gen

    cdMc0 = np.stack([np.eye(4) for _ in range(B)])
    cdMc0[:, :3, :3] = R_rot
    cdMc0[:, :3, 3] = t0

    def pbvs(M: np.ndarray, sel: np.ndarray) -> tuple:
        cdMc = cdMc0[sel] @ M
        s_lib, L_lib = lib_pose.pose_feature(cdMc)
        return (s_lib, L_lib, *ref.pbvs(cdMc))

    rho_star = 1.3

    def two_half(M: np.ndarray, sel: np.ndarray) -> tuple:
        Y = moved(X[sel], M)[:, 0]
        R = (cdMc0[sel] @ M)[:, :3, :3]
        rho = ref.norm(Y)
        s_lib, L_lib = lib_pose.two_half_d_feature(
            Y / rho[:, None], np.log(rho / rho_star), rho, ref.thetau(R)
        )
        return (s_lib, L_lib, *ref.two_half_d(Y, rho_star, R))

    cases["pbvs"], cases["2.5d"] = pbvs, two_half
    return cases


class _RigObs:
    """The three fields of an observation :class:`~omniservo.features.points.RigPoints` reads."""

    def __init__(self, m: np.ndarray, rays: np.ndarray, camera_index: np.ndarray) -> None:
        self.m, self.rays, self.camera_index = m, rays, camera_index


class _LineObs:
    """The two fields of an observation :class:`~omniservo.features.rays.PluckerRays` reads."""

    def __init__(self, directions: np.ndarray, moments: np.ndarray) -> None:
        self.directions, self.moments = directions, moments


CASE_NAMES = list(make_cases(np.random.default_rng(0), 1.0, 400.0))


def close(a: np.ndarray, b: np.ndarray, rtol: float) -> None:
    scale = max(1.0, float(np.max(np.abs(b))))
    np.testing.assert_allclose(a, b, rtol=0, atol=rtol * scale)


@pytest.mark.parametrize("name", CASE_NAMES)
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), xi=st.floats(0.0, 2.5), f=st.floats(200.0, 1200.0))
def test_feature_contract(name: str, seed: int, xi: float, f: float) -> None:
    rng = np.random.default_rng(seed)
    evaluate = make_cases(rng, xi, f)[name]
    every = np.arange(B)
    I4 = np.broadcast_to(np.eye(4), (B, 4, 4))
    s_lib, L_lib, s_ref, L_ref = evaluate(I4, every)
    P = getattr(evaluate, "points", None)
    # (d) shapes
    M_ = s_ref.shape[1]
    assert s_lib.shape == (B, M_) and L_lib.shape == (B, M_, 6) and L_ref.shape == (B, M_, 6)
    # (a) library = reference
    close(s_lib, s_ref, 1e-9)
    close(L_lib, L_ref, 1e-9)
    # (b) L·x = central difference of s along exp(h·x)
    x = rng.normal(size=(B, 6))
    plus = evaluate(expm_batch(H * x), every)
    minus = evaluate(expm_batch(-H * x), every)
    for k, L in ((0, L_lib), (2, L_ref)):
        rate = (plus[k] - minus[k]) / (2 * H)
        predicted = np.einsum("bij,bj->bi", L, x)
        if name == "plucker generalised":  # P⊥ slides: the bias of eq. 29 with its measured rate
            P_rate = (ref.closest_point(plus[2]) - ref.closest_point(minus[2])) / (2 * H)
            if k == 0:
                q = s_ref[:, : 3 * N].reshape(B, N, 3)
                A = ref.closest_point(s_ref)
                bias = lib_rays.ray_bias(q, A, np.sum((P - A) * q, -1), P_rate)
            else:
                bias = ref.plucker_bias(P, s_ref, P_rate)
            predicted = predicted + bias
        close(predicted, rate, 1e-6)
    # (c) a batch of B equals B single calls
    for b in range(B):
        one = evaluate(I4[:1], np.array([b]))
        np.testing.assert_allclose(one[0][0], s_lib[b], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(one[1][0], L_lib[b], rtol=1e-12, atol=1e-12)


def expm_batch(tw: np.ndarray) -> np.ndarray:
    return np.stack([expm(T) for T in twist_matrix(tw)])
