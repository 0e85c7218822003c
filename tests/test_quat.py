"""Quaternion helpers against scipy's rotations (scalar_first=True)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sinsd.nav import quat


@pytest.fixture
def rots():
    return Rotation.random(200, random_state=1)


def q_of(r):
    return r.as_quat(scalar_first=True)


def test_mul_matches_scipy_composition(rots):
    a, b = rots[:100], rots[100:]
    got = quat.mul(q_of(a), q_of(b))
    want = q_of(a * b)
    assert np.allclose(quat.positive(got), quat.positive(want), atol=1e-12)


def test_mul_single_with_out_matches_vectorised(rots):
    p, q = q_of(rots[0]), q_of(rots[1])
    out = np.zeros(4)
    quat.mul(p, q, out=out)
    assert np.allclose(out, quat.mul(p[None], q[None])[0])


def test_rotate_and_dcm_match_scipy(rots):
    v = np.random.default_rng(2).standard_normal((200, 3))
    q = q_of(rots)
    assert np.allclose(quat.rotate(q, v), rots.apply(v), atol=1e-12)
    assert np.allclose(quat.to_dcm(q), rots.as_matrix(), atol=1e-12)
    out = np.zeros(3)
    quat.rotate(q[5], v[5], out=out)
    assert np.allclose(out, rots[5].apply(v[5]), atol=1e-12)
    C = np.zeros((3, 3))
    assert np.allclose(quat.to_dcm(q[7], out=C), rots[7].as_matrix(), atol=1e-12)


def test_from_dcm_round_trip_and_sign(rots):
    q = quat.from_dcm(rots.as_matrix())
    assert np.all(q[:, 0] >= 0)
    assert np.allclose(q, quat.positive(q_of(rots)), atol=1e-12)
    # Near-π rotations exercise every Shepperd branch.
    for axis in np.eye(3):
        r = Rotation.from_rotvec(axis * (np.pi - 1e-9))
        assert quat.angle_between(quat.from_dcm(r.as_matrix()), q_of(r)) < 1e-7


def test_exp_log_match_scipy(rots):
    rv = rots.as_rotvec()
    assert np.allclose(quat.positive(quat.exp(rv)), quat.positive(q_of(rots)), atol=1e-12)
    assert np.allclose(quat.log(q_of(rots)), rv, atol=1e-9)
    tiny = np.array([1e-12, -2e-12, 3e-12])
    assert np.allclose(quat.exp(tiny), [1.0, *(tiny / 2)], atol=1e-18)
    assert np.allclose(quat.log(quat.exp(tiny)), tiny, atol=1e-18)


def test_conj_is_inverse(rots):
    q = q_of(rots)
    ident = quat.mul(q, quat.conj(q))
    assert np.allclose(quat.positive(ident), [1, 0, 0, 0], atol=1e-12)
    assert np.allclose(
        quat.conj(q), q_of(rots.inv()) * np.sign(q_of(rots.inv())[:, :1] * q[:, :1]), atol=1e-12
    )


def test_normalize_and_positive_in_place():
    q = np.array([-2.0, 0.0, 0.0, 0.0])
    quat.normalize(q, out=q)
    quat.positive(q, out=q)
    assert np.allclose(q, [1, 0, 0, 0])


def test_right_and_xi_matrices_are_the_product(rots):
    q = q_of(rots[3])
    w = np.array([0.3, -1.2, 0.7])
    pure = np.array([0.0, *w])
    assert np.allclose(quat.right_matrix(w) @ q, quat.mul(q, pure))
    assert np.allclose(quat.xi_matrix(q) @ w, quat.mul(q, pure))


@pytest.mark.parametrize("angle", [0.0, 1e-7, 0.3, 3.0])
def test_scalar_exp_and_flat_dcm_match_scipy(angle):
    """The float helpers of the per-sample paths against scipy: exp of a rotation vector
    (both of its branches: first order below 1e-6 rad) and the DCM written flat."""
    rng = np.random.default_rng(3)
    axis = rng.normal(size=3)
    rv = angle * axis / np.linalg.norm(axis)
    q = np.array(quat.exp_scalar(*rv.tolist()))
    ref = Rotation.from_rotvec(rv).as_quat(scalar_first=True)
    np.testing.assert_allclose(q, ref, atol=1e-15)
    flat = np.zeros(9)
    quat.dcm_into_flat(*q.tolist(), flat)
    np.testing.assert_allclose(flat.reshape(3, 3), Rotation.from_rotvec(rv).as_matrix(), atol=1e-15)
    v = rng.normal(size=3)
    np.testing.assert_allclose(
        quat.rotate_scalar(q.tolist(), *v.tolist()), Rotation.from_rotvec(rv).apply(v), atol=1e-14
    )


def test_the_scalar_positive_path_matches_the_array_one():
    """positive with ``out`` on one quaternion (floats) against its array path."""
    q = Rotation.random(random_state=4).as_quat(scalar_first=True)
    q *= np.sign(q[0])  # w > 0 ...
    q = -q  # ... then w < 0
    out = np.zeros(4)
    quat.positive(q, out=out)
    np.testing.assert_array_equal(out, quat.positive(q[None, :])[0])
    assert out[0] > 0.0
    quat.positive(out, out=out)  # already positive: unchanged
    np.testing.assert_array_equal(out, -q)


def test_scalar_product_matches_the_array_one():
    """mul_normalized_scalar is normalize(mul(p, q)) on floats."""
    p = Rotation.random(random_state=1).as_quat(scalar_first=True) * 1.01
    q = Rotation.random(random_state=2).as_quat(scalar_first=True)
    want = quat.normalize(quat.mul(p, q))
    np.testing.assert_allclose(quat.mul_normalized_scalar(p.tolist(), q.tolist()), want, atol=1e-15)
