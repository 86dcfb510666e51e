"""The references themselves against hand-checkable truths (they must not only agree with the
library): the textbook perspective matrix, Tahri's Lemma 1, the homography's transfer relation,
and PBVS's straight line."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from tests.reference import features as ref
from tests.reference import laws

rng = np.random.default_rng(7)
X = rng.uniform([-0.5, -0.5, 0.8], [0.5, 0.5, 2.0], size=(3, 6, 3))


def test_unified_image_points_at_xi_zero_are_chaumettes_matrix() -> None:
    np.testing.assert_allclose(ref.image_points(X, 0.0)[1], ref.image_points_classic(X), atol=1e-14)


def test_rotation_vector_under_pure_rotation_is_the_camera_rotation() -> None:
    """Lemma 1: for X = cRc* X*, θu(R*_n R_nᵀ) is the rotation of c*Rc, whatever the rays."""
    cdRc = Rotation.from_rotvec(rng.normal(size=(3, 3)) * 0.4).as_matrix()
    Xd = X[0]
    Xc = np.einsum("bji,nj->bni", cdRc, Xd)  # X = c*Rcᵀ X*
    tu, _ = ref.rotation_vector(Xc, Xd / ref.norm(Xd)[:, None])
    np.testing.assert_allclose(tu, ref.thetau(cdRc), atol=1e-12)


def test_homography_transfers_the_rays() -> None:
    """DESIGN §4: ``(ρ/ρ*) Xs = H Xs*`` with ``H = R + t n*ᵀ`` for points of the plane."""
    n_star = np.array([0.1, -0.2, 1.0]) / 1.5
    Xd = rng.normal(size=(5, 3)) * 0.3
    Xd[:, 2] = (1 - Xd[:, :2] @ n_star[:2]) / n_star[2]  # on n*ᵀ X* = 1
    R = Rotation.from_rotvec([0.1, 0.2, -0.3]).as_matrix()
    t = np.array([0.05, -0.1, 0.2])
    Xc = Xd @ R.T + t
    H = R + np.outer(t, n_star)
    np.testing.assert_allclose(Xd @ H.T, Xc, atol=1e-14)  # (ρ/ρ*) Xs = H Xs*, times ρ*
    e, _ = ref.homography_task(np.eye(3)[None], np.zeros((1, 3)), n_star, Xd[:1] / ref.norm(Xd[:1]))
    np.testing.assert_allclose(e, 0.0, atol=1e-15)  # Theorem 1: zero at the goal


def test_pbvs_drives_the_centre_straight_to_the_goal() -> None:
    """With ``L`` invertible, ``v = −λ L⁻¹ s`` gives ``d(c*tc)/dt = c*Rc v = −λ c*tc`` (a straight
    line of the centre) and ``d(θu)/dt = −λ θu``: checked on the central difference of the motion."""
    cdMc = np.eye(4)[None].copy()
    cdMc[0, :3, :3] = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    cdMc[0, :3, 3] = [0.4, -0.3, 0.2]
    s, L = ref.pbvs(cdMc)
    tw = laws.pseudo_inverse_law(s, L, gain=laws.constant_gain(0.8))
    h = 1e-6
    rate = (ref.pbvs(laws.move(cdMc, tw, h))[0] - ref.pbvs(laws.move(cdMc, tw, -h))[0]) / (2 * h)
    np.testing.assert_allclose(rate, -0.8 * s, atol=1e-8)
