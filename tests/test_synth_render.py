"""Rendered markers: geometry of a sphere's image, shading, blur, noise and texture."""

import numpy as np
import pytest

from pipeline.synth.camera import look_at_calibration
from pipeline.synth.render import CameraView, Imaging, Scene, SphereSpec, SubStates, render_frame, render_radiance

CLEAN = Imaging(read_noise_dn=0.0, shot_noise_dn=0.0, psf_sigma_px=0.0, vignetting=0.0, ambient=1.0,
                substeps=1, supersample=6)


def _camera(dist=(0.0, 0.0, 0.0, 0.0, 0.0)):
    # looks along +y from the origin: world x -> image right, world z -> image up
    return look_at_calibration("c", (320, 240), (300.0, 300.0), (160.0, 120.0), dist, (0, 0, 0), (0, 1, 0))


def _view(cal, imaging, black=True):
    view = CameraView.build(cal, imaging, 3)
    if black:
        view.background[:] = 0.0
    return view


def _still(centres):
    c = np.asarray(centres, float)[None]
    return SubStates(c, np.zeros((1, 0, 2, 3)))


def _centroid(img):
    w = img.astype(float).sum(-1) if img.ndim == 3 else img.astype(float)
    v, u = np.mgrid[0:w.shape[0], 0:w.shape[1]]
    return np.array([(w * u).sum(), (w * v).sum()]) / w.sum()


def _ellipse_centre_offset(cal, centre, radius):
    """Predicted outward shift (px) of a sphere image's centre from its centre's projection:
    the silhouette cone (half-angle beta = asin(r/D)) around a ray at angle alpha to the axis
    meets the image plane at radial distances f tan(alpha -+ beta); the ellipse centre is their mean."""
    c = cal.to_camera(np.asarray(centre)[None])[0]
    D = np.linalg.norm(c)
    alpha, beta = np.arccos(c[2] / D), np.arcsin(radius / D)
    f = cal.K[0, 0]
    return f * (0.5 * (np.tan(alpha + beta) + np.tan(alpha - beta)) - np.tan(alpha))


def test_off_axis_sphere_image_is_shifted_outward_by_the_predicted_amount():
    cal = _camera()
    view = _view(cal, CLEAN)
    centre, radius = np.array([0.55, 2.0, 0.35]), 0.15  # ~18 deg off axis, wholly in view
    img = render_frame(Scene((SphereSpec("s", radius, (200.0, 200.0, 200.0)),)), view, _still([centre]), CLEAN,
                       np.random.default_rng(0))
    proj = cal.project(centre[None])[0]
    bias = _centroid(img) - proj
    radial = (proj - cal.K[:2, 2]) / np.linalg.norm(proj - cal.K[:2, 2])
    expected = _ellipse_centre_offset(cal, centre, radius)
    assert expected > 0.5  # the test case must have a clearly visible bias
    assert bias @ radial == pytest.approx(expected, abs=0.05)
    assert abs(bias @ np.array([-radial[1], radial[0]])) < 0.05  # and no sideways shift


@pytest.mark.parametrize("ambient", [1.0, 0.35])
def test_marker_centroid_is_within_half_a_pixel_of_the_projected_centre(ambient):
    cal = _camera(dist=(-0.2, 0.08, 0.001, -0.001, 0.0))
    imaging = Imaging(read_noise_dn=0.0, shot_noise_dn=0.0, vignetting=0.0, ambient=ambient, substeps=1)
    view = _view(cal, imaging)
    for centre in ([0.0, 2.0, 0.0], [0.5, 2.0, -0.3], [-0.6, 2.2, 0.4]):
        img = render_frame(Scene((SphereSpec("s", 0.04, (40.0, 40.0, 210.0)),)), view, _still([centre]), imaging,
                           np.random.default_rng(0))
        err = _centroid(img) - cal.project(np.asarray(centre)[None])[0]
        assert np.linalg.norm(err) < 0.5, (centre, err)


def test_frame_has_texture_noise_and_grey_mode():
    cal = _camera()
    imaging = Imaging()
    view = _view(cal, imaging, black=False)
    scene = Scene((SphereSpec("s", 0.04, (40.0, 40.0, 210.0)),))
    a = render_frame(scene, view, _still([[0.0, 2.0, 0.0]]), imaging, np.random.default_rng(1))
    b = render_frame(scene, view, _still([[0.0, 2.0, 0.0]]), imaging, np.random.default_rng(2))
    assert a.shape == (240, 320, 3) and a.dtype == np.uint8
    assert view.background.std() > 5.0  # textured, not flat
    diff = a.astype(float) - b.astype(float)
    assert 0.5 < diff.std() < 6.0  # sensor noise of a few DN
    gray = CameraView.build(cal, imaging, 3, gray=True)
    assert render_frame(scene, gray, _still([[0.0, 2.0, 0.0]]), imaging, np.random.default_rng(1)).shape == (240, 320)


def _edge_width(exposure_s):
    """Width (px) of the 90-10 % ramp of a sphere moving along image u at 10 m/s."""
    cal = _camera()
    imaging = Imaging(read_noise_dn=0.0, shot_noise_dn=0.0, psf_sigma_px=0.0, vignetting=0.0, ambient=1.0,
                      exposure_s=exposure_s, substeps=9)
    view = _view(cal, imaging)
    s = (np.arange(9) + 0.5) / 9 - 0.5
    centres = np.stack([np.array([[0.0, 2.0, 0.0]]) + np.array([10.0 * exposure_s * x, 0, 0]) for x in s])
    img = render_radiance(Scene((SphereSpec("s", 0.1, (200.0, 200.0, 200.0)),)), view,
                          SubStates(centres, np.zeros((9, 0, 2, 3))), imaging)
    row = img[120, :, 0] / img[120, :, 0].max()
    right = row[160:]
    return np.argmax(right < 0.1) - np.argmax(right < 0.9)


def test_motion_blur_widens_edges_with_exposure():
    short, long = _edge_width(0.0005), _edge_width(0.01)
    # 10 m/s for 10 ms is 0.1 m, 15 px at 300 px over 2 m: the ramp spreads over the travel
    assert short <= 2 and long >= 12
