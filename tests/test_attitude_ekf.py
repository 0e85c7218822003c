"""The article EKF: Jacobian, update algebra, convergence, and allocation-free steps."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from alloc_counter import count_array_allocations
from sinsd.nav import quat
from sinsd.nav.attitude_ekf import OMEGA, QUAT, ArticleEkf, ArticleEkfParams
from sinsd.params import ParamError


def process(x, dt, tau=None):
    """The process model written independently: ω decays or holds, q ← (I + T/2 Ω(ω)) q."""
    w, q = x[:3], x[3:]
    a = 1.0 if tau is None else np.exp(-dt / tau)
    pure = np.concatenate([[0.0], w])
    q_next = q + 0.5 * dt * quat.mul(q[None], pure[None])[0]
    return np.concatenate([a * w, q_next])


@pytest.mark.parametrize("model", ["random_walk", "gauss_markov"])
def test_jacobian_matches_finite_differences(model):
    ekf = ArticleEkf(ArticleEkfParams(process_model=model, omega_tau_s=0.7))
    rng = np.random.default_rng(0)
    ekf.x[OMEGA] = rng.normal(0, 2.0, 3)
    ekf.x[QUAT] = Rotation.random(random_state=1).as_quat(scalar_first=True)
    dt = 0.01
    F = ekf.jacobian(dt).copy()
    tau = 0.7 if model == "gauss_markov" else None
    x0 = ekf.x.copy()
    num = np.zeros((7, 7))
    h = 1e-6
    for j in range(7):
        d = np.zeros(7)
        d[j] = h
        num[:, j] = (process(x0 + d, dt, tau) - process(x0 - d, dt, tau)) / (2 * h)
    assert np.allclose(F, num, atol=1e-8)


def test_predict_propagates_quaternion_like_scipy():
    ekf = ArticleEkf(ArticleEkfParams())
    r0 = Rotation.from_euler("zyx", [10, 20, 30], degrees=True)
    w = np.array([0.4, -0.3, 0.9])
    ekf.initialise(r0.as_quat(scalar_first=True), w, np.full(3, 1e-6))
    dt = 0.001
    for _ in range(1000):
        ekf.predict(dt)
    truth = r0 * Rotation.from_rotvec(w * 1.0)
    assert quat.angle_between(ekf.q_nb, truth.as_quat(scalar_first=True)) < 1e-5


def test_update_matches_textbook_kalman_and_keeps_P_symmetric():
    ekf = ArticleEkf(ArticleEkfParams())
    q0 = Rotation.from_euler("z", 30, degrees=True).as_quat(scalar_first=True)
    ekf.initialise(q0, np.zeros(3), np.full(3, 1e-4))
    ekf.predict(0.01)
    x_prior, P_prior = ekf.x.copy(), ekf.P.copy()
    z_w = np.array([0.01, -0.02, 0.03])
    q_obs = Rotation.from_euler("z", 32, degrees=True).as_quat(scalar_first=True)
    R_q = np.eye(4) * 1e-4
    ekf.update(z_w, q_obs, R_q)
    # Independent textbook form: K = P Hᵀ (H P Hᵀ + R)⁻¹ with H = I.
    R = np.zeros((7, 7))
    R[:3, :3] = ekf.R_omega
    R[3:, 3:] = R_q
    K = P_prior @ np.linalg.inv(P_prior + R)
    x = x_prior + K @ (np.concatenate([z_w, q_obs]) - x_prior)
    x[3:] /= np.linalg.norm(x[3:])
    P = (np.eye(7) - K) @ P_prior @ (np.eye(7) - K).T + K @ R @ K.T
    assert np.allclose(ekf.x, x, atol=1e-12)
    assert np.allclose(ekf.P, P, atol=1e-15)
    assert np.allclose(ekf.P, ekf.P.T)
    assert np.all(np.linalg.eigvalsh(ekf.P) > 0)


def test_gyro_only_update_leaves_quaternion_uncorrelated_part():
    ekf = ArticleEkf(ArticleEkfParams())
    ekf.initialise([1, 0, 0, 0], np.zeros(3), np.full(3, 1e-4))
    P_qq = ekf.P[3:, 3:].copy()
    ekf.update(np.array([0.1, 0.0, 0.0]))
    assert ekf.x[0] > 0.0
    assert np.allclose(ekf.P[3:, 3:], P_qq)


def test_converges_from_wrong_attitude():
    ekf = ArticleEkf(ArticleEkfParams())
    truth = Rotation.from_euler("zyx", [60, -20, 15], degrees=True).as_quat(scalar_first=True)
    ekf.initialise([1, 0, 0, 0], np.zeros(3), np.full(3, 1e-5))
    R_q = np.eye(4) * (np.radians(2.0) / 2) ** 2
    rng = np.random.default_rng(1)
    errs = [np.degrees(quat.angle_between(ekf.q_nb, truth))]
    for _ in range(3000):
        ekf.predict(0.005)
        z = truth + rng.normal(0, 0.01, 4)
        z /= np.linalg.norm(z)
        if np.dot(z, ekf.q_nb) < 0:
            z = -z
        ekf.update(rng.normal(0, 3e-3, 3), z, R_q)
        errs.append(np.degrees(quat.angle_between(ekf.q_nb, truth)))
    assert errs[0] > 40
    assert errs[-1] < 1.0


def test_steady_state_step_creates_no_arrays():
    ekf = ArticleEkf(ArticleEkfParams())
    ekf.initialise([1, 0, 0, 0], np.zeros(3), np.full(3, 1e-5))
    z_w, q_obs, R_q, var = np.zeros(3), np.array([1.0, 0, 0, 0]), np.eye(4) * 1e-4, np.zeros(3)
    for _ in range(3):
        ekf.predict(0.005)
        ekf.update(z_w, q_obs, R_q)
    with count_array_allocations() as c:
        for _ in range(100):
            ekf.predict(0.005)
            ekf.update(z_w, q_obs, R_q)
            ekf.predict(0.005)
            ekf.update(z_w)
            ekf.attitude_variance_n(var)
    assert c.count == 0


def test_allocation_counter_sees_temporaries():
    # The oracle itself must be able to fail.
    a = np.zeros(3)
    with count_array_allocations() as c:
        _ = a * 2.0
    assert c.count >= 1


def test_sequential_gyro_and_quaternion_updates_equal_the_joint_update():
    rng = np.random.default_rng(7)
    a, b = ArticleEkf(ArticleEkfParams()), ArticleEkf(ArticleEkfParams())
    q0 = Rotation.random(random_state=8).as_quat(scalar_first=True)
    for e in (a, b):
        e.initialise(q0, np.zeros(3), np.full(3, 1e-4))
        e.x[OMEGA] = [0.2, -0.1, 0.3]
        e.predict(0.01)
    z_w = rng.normal(0, 0.05, 3)
    q_obs = Rotation.from_quat(q0, scalar_first=True) * Rotation.from_rotvec([0.02, 0, 0.01])
    q_obs = q_obs.as_quat(scalar_first=True)
    if np.dot(q_obs, a.q_nb) < 0:
        q_obs = -q_obs
    R_q = np.eye(4) * 1e-4
    a.update(z_w, q_obs, R_q)
    b.update_gyro(z_w)
    b.update_quat(q_obs, R_q)
    # Equal up to the renormalisation between the two halves.
    assert np.allclose(a.x, b.x, atol=1e-7)
    assert np.allclose(a.P, b.P, atol=1e-9)


def test_noise_parameters_are_one_sigma_in_radians():
    rest_var = np.array([1e-6, 2e-6, 4e-6])
    ekf = ArticleEkf(ArticleEkfParams())
    ekf.initialise([1, 0, 0, 0], np.zeros(3), rest_var)
    assert np.array_equal(np.diag(ekf.R_omega), rest_var)  # unset: the rest variance
    assert np.allclose(ekf.P[QUAT, QUAT], np.eye(4) * (0.5 * np.radians(5.0)) ** 2)
    sigma, att = np.radians(0.3), np.radians(2.0)
    ekf = ArticleEkf(ArticleEkfParams(gyro_noise_rad_s=sigma, initial_attitude_sigma_rad=att))
    ekf.initialise([1, 0, 0, 0], np.zeros(3), rest_var)
    assert np.allclose(np.diag(ekf.R_omega), sigma**2)
    assert np.allclose(ekf.gyro_var_rad2_s2, sigma**2)
    assert np.allclose(ekf.P[OMEGA, OMEGA], np.eye(3) * sigma**2)
    assert np.allclose(ekf.P[QUAT, QUAT], np.eye(4) * (0.5 * att) ** 2)
    with pytest.raises(ParamError, match=r"ArticleEkfParams\.gyro_noise_rad_s: must be > 0"):
        ArticleEkfParams(gyro_noise_rad_s=0.0)
    with pytest.raises(ParamError, match=r"ArticleEkfParams\.process_model: 'ar1' is not one"):
        ArticleEkfParams(process_model="ar1")
