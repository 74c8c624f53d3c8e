"""Tests of the rotation maths (docs/architecture.md §3 conventions), against scipy's Rotation and
Drake's RotationMatrix / Quaternion as independent references."""

import numpy as np
import pytest
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RotationMatrix
from scipy.spatial.transform import Rotation

from mpic_drake.so3 import (
    check_quats,
    exp_so3,
    log_so3,
    make_sign_continuous,
    matrix_to_quat,
    quat_conjugate,
    quat_multiply,
    quat_to_matrix,
    quat_to_rot,
    quat_to_rotvec,
    quat_wxyz,
    rot_to_quat,
    rotvec_to_quat,
    skew,
    so3_left_jacobian_apply,
)

N = 500


def wxyz(rot: Rotation) -> np.ndarray:
    """scipy's (x, y, z, w) quaternions as (w, x, y, z)."""
    return np.roll(rot.as_quat(), 1, axis=-1)


def same_rotation(a, b, atol):
    """Quaternions name the same rotation (q and -q are one rotation)."""
    return np.all(np.abs(np.abs(np.sum(a * b, axis=-1)) - 1.0) <= atol)


@pytest.fixture(scope="module")
def rots():
    return Rotation.random(N, random_state=7)


def special_rotations():
    """Identity, tiny angles and half turns about axes and diagonals: every branch of the
    conversions (trace largest, each diagonal entry largest, the small-angle series)."""
    rv = [np.zeros(3), [1e-12, 0, 0], [0, 3e-9, 1e-9], [2e-5, -1e-5, 0], [0, 0, 0.5]]
    for axis in (np.eye(3).tolist() + [[1, 1, 0], [0, 1, 1], [1, 0, 1], [1, 1, 1]]):
        a = np.asarray(axis, float) / np.linalg.norm(axis)
        rv += [np.pi * a, (np.pi - 1e-6) * a, (np.pi - 1e-3) * a, 2.5 * a]
    return np.array(rv, dtype=float)


# ---- quaternion algebra ---------------------------------------------------------------------

def test_product_composes_rotations_like_scipy_and_drake(rots):
    other = Rotation.random(N, random_state=8)
    prod = quat_multiply(wxyz(rots), wxyz(other))
    assert same_rotation(prod, wxyz(rots * other), 1e-12)
    for k in range(0, N, 50):
        drake = Quaternion(wxyz(rots[k])).multiply(Quaternion(wxyz(other[k]))).wxyz()
        np.testing.assert_allclose(prod[k], drake, atol=1e-14)  # same sign too


def test_product_batch_rows_equal_single_products(rots):
    a, b = wxyz(rots), wxyz(Rotation.random(N, random_state=9))
    batch = quat_multiply(a, b)
    for k in range(0, N, 37):
        assert np.array_equal(batch[k], quat_multiply(a[k], b[k]))
    # broadcasting one quaternion against a batch
    assert np.array_equal(quat_multiply(a[0][None, :], b), quat_multiply(np.tile(a[0], (N, 1)), b))


def test_conjugate_is_the_inverse(rots):
    q = wxyz(rots)
    ident = quat_multiply(q, quat_conjugate(q))
    np.testing.assert_allclose(ident, np.tile([1.0, 0, 0, 0], (N, 1)), atol=1e-15)
    assert same_rotation(quat_conjugate(q), wxyz(rots.inv()), 1e-15)


def test_log_and_exp_match_scipy_rotation_vectors(rots):
    q = wxyz(rots)
    q[q[:, 0] < 0] *= -1.0  # scipy's rotation vector has angle <= pi
    np.testing.assert_allclose(quat_to_rotvec(q), rots.as_rotvec(), atol=1e-12)
    r = rots.as_rotvec()
    assert same_rotation(rotvec_to_quat(r), wxyz(rots), 1e-15)
    rv = special_rotations()
    assert same_rotation(rotvec_to_quat(rv), wxyz(Rotation.from_rotvec(rv)), 1e-15)


def test_log_exp_round_trips_keep_the_sign(rots):
    q = wxyz(rots)
    for qq in (q, -q):  # both halves of the double cover, angles up to 2 pi
        back = rotvec_to_quat(quat_to_rotvec(qq))
        np.testing.assert_allclose(back, qq, atol=1e-12)
    rv = special_rotations()
    np.testing.assert_allclose(quat_to_rotvec(rotvec_to_quat(rv)), rv, atol=1e-12)
    assert np.all(np.isfinite(quat_to_rotvec(np.array([[1.0, 0, 0, 0], [-1.0, 0, 0, 0]]))))


def test_log_and_exp_are_smooth_across_their_small_angle_series():
    axis = np.array([0.6, -0.8, 0.0])
    for edge in (1e-4, 2e-8):  # rotvec_to_quat switches at 1e-4 rad, quat_to_rotvec at ~2e-8
        angles = edge * np.array([0.5, 0.999, 1.001, 2.0])
        r = angles[:, None] * axis
        ref = wxyz(Rotation.from_rotvec(r))
        np.testing.assert_allclose(rotvec_to_quat(r), ref, atol=1e-16, rtol=1e-14)
        np.testing.assert_allclose(quat_to_rotvec(ref), r, rtol=1e-9)


def test_sign_continuous_rotation_vectors_do_not_jump():
    # a half turn about z that passes w = 0, written with w >= 0 (the sign flips halfway)
    theta = np.linspace(2.5, 3.8, 400)
    q = np.stack([np.cos(theta / 2), 0 * theta, 0 * theta, np.sin(theta / 2)], axis=1)
    q[q[:, 0] < 0] *= -1.0
    flipped = np.sum(q[1:] * q[:-1], axis=1) < 0
    assert flipped.sum() == 1
    c = make_sign_continuous(q)
    assert np.all(np.sum(c[1:] * c[:-1], axis=1) >= 0)
    assert np.array_equal(c[0], q[0])
    assert np.all((c == q).all(axis=1) | (c == -q).all(axis=1))  # only signs change
    assert np.array_equal(make_sign_continuous(c), c)
    r = quat_to_rotvec(c)
    assert np.max(np.linalg.norm(np.diff(r, axis=0), axis=1)) < 2 * np.diff(theta).max()
    np.testing.assert_allclose(r[:, 2], theta, atol=1e-12)  # on one branch: the angle itself


def test_left_jacobian_gives_the_world_angular_rate(rots):
    r = rots.as_rotvec()[:50]
    dr = np.random.default_rng(3).standard_normal(r.shape)
    h = 1e-6
    plus, minus = Rotation.from_rotvec(r + h * dr), Rotation.from_rotvec(r - h * dr)
    fd = (plus * minus.inv()).as_rotvec() / (2 * h)  # world-axes rate of exp(r)
    np.testing.assert_allclose(so3_left_jacobian_apply(r, dr), fd, atol=1e-7)
    tiny = 1e-6 * r  # the small-angle series: J_l -> I + [r]x / 2
    np.testing.assert_allclose(so3_left_jacobian_apply(tiny, dr),
                               dr + 0.5 * np.cross(tiny, dr), atol=1e-12)


def test_check_quats_normalises_and_names_the_problem():
    q = check_quats([[2.0, 0, 0, 0], [0, 0, 3.0, 4.0]], "goal")
    np.testing.assert_allclose(q, [[1, 0, 0, 0], [0, 0, 0.6, 0.8]])
    with pytest.raises(ValueError, match=r"goal must have shape \(K, 4\)"):
        check_quats(np.zeros((3, 3)), "goal")
    with pytest.raises(ValueError, match="goal contains NaN"):
        check_quats([[np.nan, 0, 0, 1]], "goal")
    with pytest.raises(ValueError, match="zero quaternion at sample 1"):
        check_quats([[1.0, 0, 0, 0], [0, 0, 0, 0]], "goal")


# ---- matrices ------------------------------------------------------------------------------

def test_skew_is_the_cross_product():
    rng = np.random.default_rng(1)
    a, b = rng.standard_normal((20, 3)), rng.standard_normal((20, 3))
    np.testing.assert_allclose(np.einsum("kij,kj->ki", skew(a), b), np.cross(a, b), atol=1e-15)
    np.testing.assert_allclose(skew(a[0]) @ b[0], np.cross(a[0], b[0]), atol=1e-15)
    assert np.array_equal(skew(a[0]), -skew(a[0]).T)


def test_batched_matrix_conversions_match_scipy(rots):
    rv = special_rotations()
    every = Rotation.concatenate([rots, Rotation.from_rotvec(rv)])
    np.testing.assert_allclose(quat_to_rot(wxyz(every)), every.as_matrix(), atol=1e-15)
    q = rot_to_quat(every.as_matrix())
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
    assert same_rotation(q, wxyz(every), 1e-15)


def test_rodrigues_exp_and_log_match_scipy(rots):
    rv = np.concatenate([rots.as_rotvec()[:100], special_rotations()])
    for r in rv:
        R = exp_so3(r)
        np.testing.assert_allclose(R, Rotation.from_matrix(R).as_matrix(), atol=1e-15)
        np.testing.assert_allclose(R, Rotation.from_rotvec(r).as_matrix(), atol=1e-12)
        back, ref = log_so3(R), Rotation.from_matrix(R).as_rotvec()
        to_half_turn = np.pi - np.linalg.norm(r)
        # within 1e-4 rad of a half turn the axis comes from the symmetric part of R alone
        tol = 2.0 * to_half_turn + 1e-9 if to_half_turn < 1e-4 else 1e-9
        err = np.abs(back - ref).max()
        if to_half_turn < 1e-12:  # a half turn: r and -r are the same rotation
            err = min(err, np.abs(back + ref).max())
        assert err <= tol, (r, back, ref)


def test_drake_conversions_agree_with_the_batched_ones(rots):
    q, R = wxyz(rots), rots.as_matrix()
    batch_R, batch_q = quat_to_rot(q), rot_to_quat(R)
    for k in range(0, N, 25):
        np.testing.assert_allclose(quat_to_matrix(q[k]), batch_R[k], atol=2e-15)
        np.testing.assert_allclose(quat_wxyz(R[k]), batch_q[k], atol=1e-15)
        m = matrix_to_quat(R[k])
        np.testing.assert_allclose(m * np.sign(m[0]), batch_q[k], atol=1e-15)
        drake = RotationMatrix(Quaternion(q[k])).matrix()
        np.testing.assert_allclose(quat_to_matrix(q[k]), drake, atol=0)


def test_drake_conversions_normalise_and_project():
    np.testing.assert_allclose(quat_to_matrix([2.0, 0, 0, 2.0]),
                               Rotation.from_euler("z", 90, degrees=True).as_matrix(), atol=1e-15)
    R = Rotation.from_rotvec([0.3, -0.2, 2.9]).as_matrix()
    drifted = R + 1e-7 * np.random.default_rng(5).standard_normal((3, 3))  # off SO(3)
    q = quat_wxyz(drifted)
    assert q[0] >= 0 and abs(np.linalg.norm(q) - 1.0) <= 1e-15
    assert same_rotation(q, rot_to_quat(R[None])[0], 1e-12)
    assert quat_wxyz(Rotation.from_rotvec([0, 0, 3.5]).as_matrix())[0] >= 0  # w >= 0 always
