"""Building blocks of the reconstruction filter against independent computations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from scipy.integrate import quad_vec
from scipy.linalg import expm

from pipeline.model.geometry import rig_points
from pipeline.ukf_filter import FilterRun, FilterSetup, Group, _update
from pipeline.ukf_model import (StateLayout, initial_angles, process_noise, sphere_image_centre, transition)
from reconstruct_fixtures import A_S, FRONT, OBLIQUE, look_at_camera


def test_transition_and_noise_integrate_the_continuous_model():
    """F = expm(A dt) and Q = int_0^dt expm(A s) G q G' expm(A s)' ds for the chain of integrators."""
    for order in (2, 3):
        lay = StateLayout(n_angles=2, pivot=True, order=order)
        dt, q_a, q_p = 0.037, 2.5, 0.3
        Ac = np.kron(np.eye(order, k=1), np.eye(lay.n_pos))
        Qc = np.zeros((lay.n, lay.n))
        top = lay.block(order - 1)
        Qc[top, top] = np.diag([q_a, q_a, q_p, q_p, q_p])
        np.testing.assert_allclose(transition(lay, dt), expm(Ac * dt), atol=1e-14)
        Q_ref = quad_vec(lambda s: expm(Ac * s) @ Qc @ expm(Ac * s).T, 0.0, dt)[0]
        np.testing.assert_allclose(process_noise(lay, dt, q_a, q_p), Q_ref, rtol=1e-9, atol=1e-18)


def test_sphere_image_centre_matches_a_rasterized_sphere():
    """Centroid of the pinhole silhouette of a sphere, by brute-force ray casting on a fine grid."""
    cal = look_at_camera("c", FRONT, dist=(0, 0, 0, 0, 0))
    centre = np.array([[1.9, 0.6, 2.0]])  # well off-axis, where the bias is largest
    r = 0.08
    K = np.asarray(cal.K)
    uv0 = cal.project(centre)[0]
    u, v = np.meshgrid(np.arange(uv0[0] - 40, uv0[0] + 40, 0.05), np.arange(uv0[1] - 40, uv0[1] + 40, 0.05))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    c = cal.to_camera(centre)[0]
    hit = np.linalg.norm(c - (rays @ c)[..., None] * rays, axis=-1) < r  # ray passes within r of the centre
    measured = np.array([u[hit].mean(), v[hit].mean()])
    predicted = cal.project(sphere_image_centre(cal.R, cal.tvec, centre, np.array([r])))[0]
    assert np.linalg.norm(measured - uv0) > 0.1  # the bias is real here...
    np.testing.assert_allclose(predicted, measured, atol=0.01)  # ...and modelled


def test_initial_angles_ray_cast_recovers_the_truth():
    cal = look_at_camera("c", OBLIQUE)
    q = np.radians([8.0, -5.0, 12.0, 6.0])
    M, K = rig_points(A_S, q, 1.0, 0.5)
    uv = cal.project(np.stack([M, K]))
    q_est, spread = initial_angles(cal, uv[0], uv[1], A_S, 1.0, 0.5)
    np.testing.assert_allclose(q_est, q, atol=1e-9)
    np.testing.assert_array_equal(spread, 0.0)  # from 35 deg above, the far branch swings > 45 deg


def test_vectorized_update_equals_filterpy_ukf():
    """Our batched unscented update == filterpy's UnscentedKalmanFilter.update (same points, R)."""
    lay = StateLayout(n_angles=4, pivot=False, order=2)
    cal = look_at_camera("c", FRONT)
    rng = np.random.default_rng(0)
    x = np.concatenate([np.radians([5.0, 3.0, -4.0, 2.0]), np.radians([10.0, -5.0, 20.0, 3.0])])
    P = np.diag(np.radians([1.0, 1.0, 2.0, 2.0, 10.0, 10.0, 10.0, 10.0]) ** 2)

    def h_batch(sigmas, A, cam, roles):
        M, K = rig_points(A, sigmas[:, :4], 1.0, 0.5)
        return cal.project(np.stack([M, K], axis=1).reshape(-1, 3)).reshape(len(sigmas), 4)

    z = h_batch(x[None], A_S, 0, None)[0] + rng.normal(0, 0.3, 4)
    setup = FilterSetup(np.zeros(1), [[]], A_S[None], h_batch, lay, x, P, np.array([0.3]))
    run = FilterRun(*(np.zeros(1) for _ in range(4)), {})
    x_ours, P_ours = _update(setup, x, P, Group(0, 0, 0, 0, np.array([0, 1]), z), run, score=False)

    ukf = UnscentedKalmanFilter(8, 4, 0.03, hx=lambda s: h_batch(s[None], A_S, 0, None)[0], fx=lambda s, dt: s,
                                points=MerweScaledSigmaPoints(8, alpha=1.0, beta=2.0, kappa=0.0))
    ukf.x, ukf.P, ukf.R = x.copy(), P.copy(), 0.09 * np.eye(4)
    ukf.sigmas_f = ukf.points_fn.sigma_points(ukf.x, ukf.P)  # as predict() leaves them with Q = 0
    ukf.update(z)
    np.testing.assert_allclose(x_ours, ukf.x, atol=1e-10)
    np.testing.assert_allclose(P_ours, ukf.P, atol=1e-12)


def _two_marker_setup(cals, P):
    """FilterSetup, x0 and h_batch for hook + payload seen by the cameras ``cals`` (state at rest)."""
    lay = StateLayout(n_angles=4, pivot=False, order=2)
    x = np.zeros(8)

    def h_batch(sigmas, A, cam, roles):
        M, K = rig_points(A, sigmas[:, :4], 1.0, 0.5)
        return cals[cam].project(np.stack([M, K], axis=1).reshape(-1, 3)).reshape(len(sigmas), 4)

    return FilterSetup(np.zeros(1), [[]], A_S[None], h_batch, lay, x, P, np.full(len(cals), 0.3)), x, h_batch


def test_gate_drops_only_the_outlying_marker():
    P = np.diag(np.radians([0.5] * 4 + [5.0] * 4) ** 2)
    setup, x, h_batch = _two_marker_setup([look_at_camera("c", FRONT)], P)
    z = h_batch(x[None], A_S, 0, None)[0] + np.array([0.2, -0.1, 25.0, 0.0])  # payload 25 px off
    run = FilterRun(*(np.zeros(1) for _ in range(4)), {})
    x_new, _ = _update(setup, x, P, Group(0, 0, 0, 0, np.array([0, 1]), z), run, score=True)
    np.testing.assert_array_equal(run.accepted[0], [True, False])
    assert run.n_gated == 1 and run.dof == 4
    assert np.all(np.abs(np.degrees(x_new[:4])) < 0.2)  # the outlier did not pull the state


def test_a_gated_marker_that_another_camera_corroborates_is_used_down_weighted():
    """The state has drifted (payload 1.5 px off in one camera, 5 sigma): gated, but it pulls at once,
    down-weighted, because the other camera saw the payload pass the gate; with no such camera it is
    dropped."""
    P = np.diag(np.radians([0.01] * 4 + [0.1] * 4) ** 2)  # a confident state: S is mostly R
    setup, x, h_batch = _two_marker_setup([look_at_camera("c0", FRONT), look_at_camera("c1", OBLIQUE)], P)
    z = h_batch(x[None], A_S, 1, None)[0] + np.array([0.0, 0.0, 1.5, 0.0])
    g = Group(0, 0, 1, 0, np.array([0, 1]), z)
    for corroborated in (True, False):
        run = FilterRun(*(np.zeros(1) for _ in range(4)), {})
        if corroborated:
            run.last_accepted[(0, 1)] = 0.0  # camera 0's payload passed the gate just now
        x_new, _ = _update(setup, x, P, g, run, score=False)
        np.testing.assert_array_equal(run.accepted[0], [True, False])  # gated (and counted) either way
        pull = np.degrees(np.abs(x_new[2:4]).max())
        assert (pull > 1e-3) == corroborated, pull  # down-weighted, but it pulls
        assert pull < 0.05  # ... by far less than a full update would


def test_measurement_function_kernel_equals_the_numpy_geometry():
    """MarkerProjector's numba pass = points() + sphere_image_centre + projection, for the layouts."""
    from pipeline.ukf_model import MarkerProjector
    cals = [look_at_camera("c0", FRONT), look_at_camera("c1", OBLIQUE)]
    rng = np.random.default_rng(0)
    for layout, L2, roles in ((StateLayout(4, False), 0.5, [0, 1, 2]), (StateLayout(4, True), 0.5, [1, 0]),
                              (StateLayout(2, False, order=2), None, [0, 2])):
        h = MarkerProjector(cals, layout, 1.0, L2, np.array([0.05, 0.04, 0.02]))
        sigmas = rng.normal(0.0, 0.2, (2 * layout.n + 1, layout.n))
        P = h.points(sigmas, A_S)[:, roles, :].reshape(-1, 3)
        R, t = h.poses[1]
        expected = cals[1].project(sphere_image_centre(R, t, P, np.tile(h.radii[roles], len(sigmas))))
        np.testing.assert_allclose(h(sigmas, A_S, 1, np.array(roles)), expected.reshape(len(sigmas), -1), atol=1e-9)


@pytest.mark.parametrize("dist", [[-0.2, 0.08, 0.001, -0.002, -0.01],  # the contract's five
                                  [-0.2, 0.08, 0.001, -0.002, -0.01, 0.05, -0.02, 0.01],  # rational
                                  [-0.2, 0.08, 0.001, -0.002, -0.01, 0.05, -0.02, 0.01, 1e-3, -2e-3, 3e-3, -1e-3],
                                  [-0.2, 0.08, 0.001, -0.002, -0.01, 0.05, -0.02, 0.01, 0, 0, 0, 0, 0.01, -0.02]])
def test_measurement_function_projects_every_lens_model_as_opencv(dist):
    """The filter's own projection (numba) = cv2.projectPoints for OpenCV's lens models; a tilted
    sensor (14 numbers) is projected by OpenCV itself."""
    from pipeline.ukf_model import MarkerProjector
    cal = dataclasses.replace(look_at_camera("c0", OBLIQUE), dist=np.array(dist))
    layout = StateLayout(4, False)
    h = MarkerProjector([cal], layout, 1.0, 0.5, np.array([0.05, 0.04, 0.02]))
    sigmas = np.random.default_rng(1).normal(0.0, 0.4, (2 * layout.n + 1, layout.n))  # up to ~60 deg swings
    roles = np.array([0, 1, 2])
    P = h.points(sigmas, A_S)[:, roles, :].reshape(-1, 3)
    R, t = h.poses[0]
    expected = cal.project(sphere_image_centre(R, t, P, np.tile(h.radii[roles], len(sigmas))))
    np.testing.assert_allclose(h(sigmas, A_S, 0, roles), expected.reshape(len(sigmas), -1), atol=1e-8)
