"""The tracker's slow errors from the cameras' disagreement (pipeline/reconstruct_bias.py)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.reconstruct_bias import slow_error_sigmas, slow_error_std, stacked


def _geometry(rng, n: int, m: int, a: int):
    """Per frame a random sensitivity H (n, m, a) and its least-squares gain G (n, a, m)."""
    H = rng.normal(size=(n, m, a))
    G = np.linalg.solve(np.einsum("nma,nmb->nab", H, H), np.swapaxes(H, 1, 2))
    return H, G


def slow_error_sigma(rbar, white, H, G, C):
    """One sigma_b pooled over every track (one group), or None."""
    sigmas = slow_error_sigmas(rbar, white, H, G, C, np.zeros(rbar.shape[1], int))
    return None if sigmas is None else float(sigmas[0])


def _residuals(H, G, shifts):
    """What no pose absorbs of pixel shifts (n, m): P shifts, P = I - H G."""
    return shifts - np.einsum("nma,nak,nk->nm", H, G, shifts)


def test_sigma_recovered_from_the_disagreement_alone():
    rng = np.random.default_rng(1)
    H, G = _geometry(rng, 4000, 8, 4)  # two cameras, hook and payload, u and v; four angles
    rbar = _residuals(H, G, rng.normal(0.0, 0.03, (4000, 8)))
    assert slow_error_sigma(rbar, np.zeros_like(rbar), H, G, None) == pytest.approx(0.03, rel=0.05)


def test_a_pivots_larger_slow_errors_get_their_own_sigma():
    """Hook and payload err by 0.01 px, the pivot (its own columns) by 0.03 px: pooled, the pivot's
    errors were charged to the hook and payload too (sweep 6)."""
    rng = np.random.default_rng(2)
    H, G = _geometry(rng, 4000, 12, 7)  # two cameras, hook, payload and pivot, u and v; four angles and dA
    groups = np.tile([0, 0, 0, 0, 1, 1], 2)
    rbar = _residuals(H, G, rng.normal(0.0, 1.0, (4000, 12)) * np.where(groups == 1, 0.03, 0.01))
    sigmas = slow_error_sigmas(rbar, np.zeros_like(rbar), H, G, None, groups)
    np.testing.assert_allclose(sigmas, [0.01, 0.03], rtol=0.1)
    assert 0.015 < slow_error_sigma(rbar, np.zeros_like(rbar), H, G, None) < 0.03  # one pooled size: neither
    np.testing.assert_allclose(slow_error_std(G, sigmas[groups]),
                               np.sqrt((G[:, :, groups == 0] ** 2).sum(axis=2) * 1e-4 + (G[:, :, groups == 1] ** 2).sum(axis=2) * 9e-4),
                               rtol=0.2)


def test_white_share_and_calibration_disagreement_are_taken_out():
    rng = np.random.default_rng(2)
    n, m = 4000, 8
    H, G = _geometry(rng, n, m, 4)
    A = rng.normal(size=(m, m)) * 0.01
    C = np.tile(A @ A.T, (n, 1, 1))  # a calibration's correlated pixel covariance
    shifts = rng.normal(0.0, 0.02, (n, m)) + rng.multivariate_normal(np.zeros(m), C[0], n)
    rbar = _residuals(H, G, shifts + rng.normal(0.0, 0.01, (n, m)))
    P = np.eye(m) - np.einsum("nma,nak->nmk", H, G)
    white = 0.01**2 * np.einsum("nij,nij->ni", P, P)  # the white noise's variance in each residual, as measured there
    assert slow_error_sigma(rbar, white, H, G, C) == pytest.approx(0.02, rel=0.1)
    assert slow_error_sigma(rbar, white, H, G, None) > 0.03  # left in, the calibration's share would count


def test_one_camera_has_no_disagreement_to_measure():
    rng = np.random.default_rng(3)
    H, G = _geometry(rng, 200, 4, 4)  # one camera: four pixels fix the four angles
    rbar = rng.normal(0.0, 0.03, (200, 4))
    assert slow_error_sigma(rbar, np.zeros_like(rbar), H, G, None) is None


def test_std_is_the_gain_times_sigma_and_stacking_keeps_camera_order():
    rng = np.random.default_rng(4)
    H, G = _geometry(rng, 5, 8, 4)
    gains = [(0, G[:, :, :4], H[:, :4]), (1, G[:, :, 4:], H[:, 4:])]
    Hs, Gs = stacked(gains)
    np.testing.assert_array_equal(Hs, H)
    np.testing.assert_array_equal(Gs, G)
    np.testing.assert_allclose(slow_error_std(G, 0.05), 0.05 * np.sqrt((G**2).sum(axis=2)))
