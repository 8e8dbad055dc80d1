"""The simulated soft tactile sensor: ray layout, closed-form depths, and a flat press."""

import numpy as np
import pytest

from contacthmm.errors import DataError
from contacthmm.tactile import (
    DEFORMATION_THRESHOLD,
    Box,
    Capsule,
    Cylinder,
    Plane,
    SoftTactileSensor,
    Sphere,
    apply_pose,
    deformation_mask,
    extract_features,
    hemisphere_directions,
    make_pose,
    palm_down_pose,
)

R = 0.05


@pytest.fixture(scope="module")
def exact():
    return SoftTactileSensor(noise_std=0.0)


def _random_rotation(rng):
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


# ------------------------------------------------------------------ ray layout


def test_directions_cover_the_hemisphere_with_equal_solid_angles():
    d = hemisphere_directions(224, 171)
    assert d.shape == (171, 224, 3)
    valid = ~np.isnan(d[..., 0])
    # Valid pixels are those whose centre lies in the inscribed ellipse of the image.
    a = 2 * (np.arange(224) + 0.5) / 224 - 1
    b = 2 * (np.arange(171) + 0.5) / 171 - 1
    np.testing.assert_array_equal(valid, (a[None, :] ** 2 + b[:, None] ** 2) <= 1)
    v = d[valid]
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-15)
    assert v[:, 2].min() >= 0 and v[:, 2].min() < 0.01 and v[:, 2].max() > 0.9999
    # Equal solid angle per ray: the share of rays within polar angle theta is the cap's share
    # of the hemisphere, 1 - cos(theta) (Archimedes); the grid makes it exact to ~1/sqrt(N).
    for z0 in (0.2, 0.5, 0.8, 0.9):
        assert np.mean(v[:, 2] > z0) == pytest.approx(1 - z0, rel=0.01)
    # Organised like an image: x grows along columns, y along rows (optical-frame convention).
    assert np.all(np.diff(d[85, 10:-10, 0]) > 0) and np.all(np.diff(d[5:-5, 112, 1]) > 0)


def test_undeformed_read_equals_reference(exact):
    ref = exact.reference()
    assert ref.shape == (171, 224, 3)
    np.testing.assert_array_equal(exact.read(None), ref)
    far = Sphere([0, 0, 0.2], 0.1)  # in front of the camera but out of the membrane's reach
    np.testing.assert_array_equal(exact.read([far]), ref)
    np.testing.assert_allclose(np.linalg.norm(ref, axis=-1)[~np.isnan(ref[..., 0])], R, rtol=1e-15)


def test_noise_is_along_the_ray_and_reproducible():
    sensor = SoftTactileSensor(noise_std=3e-4, seed=7)
    ref = sensor.reference()
    cloud = sensor.read(None)
    valid = ~np.isnan(ref[..., 0])
    np.testing.assert_array_equal(np.isnan(cloud[..., 0]), ~valid)
    rng_dist = np.linalg.norm(cloud[valid], axis=1)
    residual = rng_dist - R
    assert residual.std() == pytest.approx(3e-4, rel=0.03)
    assert abs(residual.mean()) < 1e-5
    # Noise only changes the range: every point stays on its ray.
    np.testing.assert_allclose(cloud[valid] / rng_dist[:, None], sensor.directions[valid], atol=1e-12)
    # Seeded, and a per-call rng overrides the sensor's generator.
    np.testing.assert_array_equal(SoftTactileSensor(seed=7).read(None), cloud)
    np.testing.assert_array_equal(sensor.read(None, rng=1), sensor.read(None, rng=1))
    # Free air never reads as contact at the default threshold (~7 noise sigmas).
    assert not deformation_mask(cloud, ref).any()


# ------------------------------------------------------------------ closed-form depths


def _same_on_image(dist, want, rtol=0.0, atol=0.0):
    """Equal inside the image circle, NaN outside it."""
    valid = ~np.isnan(hemisphere_directions()[..., 0])
    assert np.all(np.isnan(dist[~valid]))
    np.testing.assert_allclose(dist[valid], want[valid], rtol=rtol, atol=atol)


def test_sphere_depth_matches_closed_form(exact):
    D, rho = 0.07, 0.03  # ball on the optical axis, 10 mm into the membrane
    dist = exact.ray_distances([Sphere([0, 0, D], rho)])
    d = exact.directions
    cos = d[..., 2]
    disc = rho**2 - D**2 * (1 - cos**2)
    with np.errstate(invalid="ignore"):
        hit = np.where(disc >= 0, D * cos - np.sqrt(disc), np.inf)
    _same_on_image(dist, np.minimum(hit, R), atol=1e-15)
    # No ray lies exactly on the optical axis (W is even), so the deepest ray falls short of
    # the apex by O(theta^2) with theta ~ 1/224 rad: a few micrometres.
    assert exact.indentation([Sphere([0, 0, D], rho)]) == pytest.approx(R - (D - rho), abs=1e-5)


def test_plane_depth_matches_closed_form(exact):
    h = 0.035
    # Plane perpendicular to the optical axis at z = h, solid beyond it: range h / cos(theta).
    dist = exact.ray_distances([Plane([0, 0, h], [0, 0, -1])])
    with np.errstate(divide="ignore"):
        want = np.minimum(h / exact.directions[..., 2], R)
    _same_on_image(dist, want, rtol=1e-14)


def test_cylinder_depth_matches_closed_form(exact):
    D, r = 0.055, 0.012  # axis along camera x at z = D: perpendicular to the optical axis
    dist = exact.ray_distances([Cylinder([-0.2, 0, D], [0.2, 0, D], r)])
    dy, dz = exact.directions[..., 1], exact.directions[..., 2]
    # (t dy)^2 + (t dz - D)^2 = r^2 in the cylinder's cross-section plane.
    a = dy**2 + dz**2
    disc = (D * dz) ** 2 - a * (D * D - r * r)
    with np.errstate(invalid="ignore"):
        hit = np.where(disc >= 0, (D * dz - np.sqrt(disc)) / a, np.inf)
    _same_on_image(dist, np.minimum(hit, R), atol=1e-15)
    assert np.sum(dist < R) > 1000


def test_max_penetration_stops_the_membrane():
    sensor = SoftTactileSensor(noise_std=0.0, max_penetration=0.01)
    deep = Sphere([0, 0, 0.045], 0.03)  # would push the membrane in by 35 mm
    dist = sensor.ray_distances([deep])
    assert np.nanmin(dist) == pytest.approx(R - 0.01)
    assert sensor.indentation([deep]) == pytest.approx(0.01)
    inside = sensor.ray_distances([Sphere([0, 0, 0], 0.01)])  # camera inside an object
    np.testing.assert_allclose(inside[~np.isnan(inside)], R - 0.01)


def test_pose_moves_the_camera_not_the_reading(exact):
    """Reading in the camera frame: moving scene and sensor together changes nothing."""
    rng = np.random.default_rng(3)
    objects = [Capsule([-0.02, 0.0, 0.012], [0.02, 0.005, 0.012], 0.012), Plane([0, 0, 0], [0, 0, 1])]
    pose = palm_down_pose([0.003, -0.002, 0.062], yaw=0.4)
    g = make_pose(_random_rotation(rng), rng.uniform(-0.5, 0.5, 3))
    a = exact.read(objects, pose)
    b = exact.read([o.transformed(g) for o in objects], g @ pose)
    np.testing.assert_allclose(a, b, atol=1e-12, equal_nan=True)
    assert np.sum(np.linalg.norm(a - exact.reference(), axis=-1) > 1e-3) > 100
    # The world-frame features follow the global motion.
    ref = exact.reference()
    fa = extract_features(a, ref, camera_pose=pose)
    fb = extract_features(b, ref, camera_pose=g @ pose)
    np.testing.assert_allclose(fb.centroid, apply_pose(g, fa.centroid), atol=1e-12)
    np.testing.assert_allclose(fb.variances, fa.variances, rtol=1e-9, atol=1e-16)
    for k in range(3):
        np.testing.assert_allclose(abs(fb.axes[:, k] @ (g[:3, :3] @ fa.axes[:, k])), 1.0, atol=1e-9)


def test_palm_down_pose():
    pose = palm_down_pose([1, 2, 3], yaw=np.pi / 2)
    np.testing.assert_allclose(pose[:3, :3] @ [0, 0, 1], [0, 0, -1], atol=1e-15)
    np.testing.assert_allclose(pose[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(pose[:3, 3], [1, 2, 3])


# ------------------------------------------------------------------ a flat press


@pytest.mark.parametrize("delta", [0.006, 0.01, 0.015])
def test_flat_press_gives_a_disc(exact, delta):
    """Palm pressed delta into a table: a disc of deformed points on the table.

    Geometry: the camera is at height h = R - delta; a ray at polar angle theta reaches the
    table at range h / cos(theta) and radius rho = h tan(theta), and is deformed by
    R - h / cos(theta).  All points with rho < r = sqrt(R^2 - h^2) lie on the table.

    Expected variances: the rays are equal-solid-angle, and a solid angle dOmega lands on an
    area dA = h^2 dOmega / cos^3(theta) of the table, so the deformed points have density
    proportional to cos^3(theta) = (h^2 / (h^2 + rho^2))^(3/2) over the disc.  With the
    threshold tau the disc ends where the deformation R - sqrt(h^2 + rho^2) equals tau, i.e.
    at sqrt(h^2 + rho^2) = D := R - tau, and integrating rho^2 against that density gives
    E[rho^2] = h (D - h), i.e. lambda_1 = lambda_2 = h (D - h) / 2 (a uniform disc would give
    (D^2 - h^2) / 4, 10 % more at delta = 10 mm).  The grid's quantisation error on these
    second moments is below 1 % for 1,000+ points, hence rel=0.02.
    """
    h = R - delta
    pose = palm_down_pose([0.1, -0.2, h], yaw=0.3)
    table = Plane([0, 0, 0], [0, 0, 1])
    cloud = exact.read([table], pose)
    ref = exact.reference()

    mask = deformation_mask(cloud, ref, threshold=1e-9)  # noiseless: every touched ray counts
    pts = apply_pose(pose, cloud[mask])
    np.testing.assert_allclose(pts[:, 2], 0.0, atol=1e-15)
    rho = np.hypot(pts[:, 0] - 0.1, pts[:, 1] + 0.2)
    r = np.sqrt(R**2 - h**2)
    # The disc radius, to within one ray spacing at the rim (~0.9 mm for 30,092 rays).
    assert r - 1e-3 < rho.max() <= r + 1e-12
    n_valid = np.sum(~np.isnan(ref[..., 0]))
    assert mask.sum() == pytest.approx(n_valid * (1 - h / R), rel=0.02)  # the cap's solid angle

    f = extract_features(cloud, ref, camera_pose=pose)
    D = R - DEFORMATION_THRESHOLD
    assert f.in_contact and f.n_deformed == pytest.approx(n_valid * (1 - h / D), rel=0.02)
    np.testing.assert_allclose(f.centroid, [0.1, -0.2, 0.0], atol=1e-9)
    expected = h * (D - h) / 2
    np.testing.assert_allclose(f.variances[:2], expected, rtol=0.02)
    assert f.variances[2] < 1e-15
    np.testing.assert_allclose(f.e3, [0, 0, 1], atol=1e-9)  # the table normal (sign rule: +z)


def _rot_z(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_prism_and_capsule_contacts_are_elongated(exact):
    """A long thin contact has lambda_1 >> lambda_2 and e1 along the object's length."""
    ref = exact.reference()
    yaw = 0.5
    axis = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    objects = {
        "capsule": Capsule(-0.03 * axis + [0, 0, 0.006], 0.03 * axis + [0, 0, 0.006], 0.006),
        "prism": Box([0, 0, 0.01], [0.0375, 0.005, 0.01], _rot_z(yaw)),
    }
    for name, obj in objects.items():
        top = 0.012 if name == "capsule" else 0.02
        pose = palm_down_pose([0, 0, top + R - 0.006])
        f = extract_features(exact.read([obj, Plane([0, 0, 0], [0, 0, 1])], pose), ref, camera_pose=pose)
        assert f.variances[0] > 4 * f.variances[1], name
        assert abs(f.e1 @ axis) > 0.999, name
        assert f.e1[np.argmax(np.abs(f.e1))] > 0


def test_sensor_validation():
    with pytest.raises(DataError, match="max_penetration"):
        SoftTactileSensor(max_penetration=0.06)
    with pytest.raises(DataError, match="noise_std"):
        SoftTactileSensor(noise_std=-1.0)
    with pytest.raises(DataError, match="image size"):
        hemisphere_directions(0, 10)
    sensor = SoftTactileSensor(noise_std=0.0, width=20, height=16)
    with pytest.raises(DataError, match="4x4"):
        sensor.read(None, np.eye(3))
    with pytest.raises(DataError, match="orthonormal"):
        sensor.read(None, np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(DataError, match="Primitive"):
        sensor.read(["not a solid"])
