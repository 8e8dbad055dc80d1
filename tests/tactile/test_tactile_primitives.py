"""Ray casting and signed distances of the solid primitives against closed forms and brute force."""

import numpy as np
import pytest

from contacthmm.errors import DataError
from contacthmm.tactile.primitives import (
    BentTube,
    Box,
    Capsule,
    Cylinder,
    Plane,
    Scene,
    Sphere,
    apply_pose,
    as_pose,
    as_rotation,
    make_pose,
)


def _rot(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _random_rotation(rng):
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


Z = np.array([[0.0, 0.0, 1.0]])
X = np.array([[1.0, 0.0, 0.0]])


# ------------------------------------------------------------------ closed forms


def test_sphere_closed_forms():
    s = Sphere([0.0, 0.0, 0.1], 0.03)
    # Straight at the centre: |c - o| - r.
    assert s.ray_distance([0, 0, 0], Z)[0] == pytest.approx(0.07, abs=1e-15)
    # Offset by e from the centre line: D - sqrt(r^2 - e^2).
    e = 0.02
    assert s.ray_distance([e, 0, 0], Z)[0] == pytest.approx(0.1 - np.sqrt(0.03**2 - e**2), abs=1e-15)
    # Passing at more than r: miss; pointing away: miss.
    assert s.ray_distance([0.031, 0, 0], Z)[0] == np.inf
    assert s.ray_distance([0, 0, 0], -Z)[0] == np.inf
    # Origin inside: 0.
    assert s.ray_distance([0, 0, 0.11], Z)[0] == 0.0
    # Direction length does not matter: distances are Euclidean.
    assert s.ray_distance([0, 0, 0], 7.0 * Z)[0] == pytest.approx(0.07, abs=1e-15)


def test_sphere_general_rays_match_quadratic_solution():
    rng = np.random.default_rng(0)
    c, r = np.array([0.01, -0.02, 0.06]), 0.025
    d = _unit(rng.standard_normal((2000, 3)) + 2.0 * _unit(c))  # biased towards the ball
    got = Sphere(c, r).ray_distance([0, 0, 0], d)
    # |t d - c|^2 = r^2 -> t = d.c - sqrt((d.c)^2 - |c|^2 + r^2), origin outside.
    b = d @ c
    disc = b * b - c @ c + r * r
    want = np.where((disc >= 0) & (b > 0), b - np.sqrt(np.clip(disc, 0, None)), np.inf)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)
    assert np.isfinite(got).sum() > 100  # the test exercised hits


def test_plane_below_origin():
    h = 0.03
    plane = Plane([0, 0, -h], [0, 0, 1])
    rng = np.random.default_rng(1)
    d = _unit(rng.standard_normal((500, 3)))
    got = plane.ray_distance([0, 0, 0], d)
    # Downward rays hit at h / cos(theta) = h / (-d_z); upward rays never do.
    want = np.where(d[:, 2] < 0, h / -np.where(d[:, 2] < 0, d[:, 2], -1.0), np.inf)
    np.testing.assert_allclose(got, want, rtol=1e-14)
    # Horizontal ray above the plane: miss; below the plane (inside the half-space): 0.
    assert plane.ray_distance([0, 0, 0], X)[0] == np.inf
    assert plane.ray_distance([0, 0, -0.05], X)[0] == 0.0
    assert plane.ray_distance([0, 0, -0.05], Z)[0] == 0.0


def test_cylinder_closed_forms():
    D, r, L = 0.08, 0.01, 0.05
    cyl = Cylinder([-L, 0, D], [L, 0, D], r)  # axis along x, perpendicular to rays along z
    assert cyl.ray_distance([0, 0, 0], Z)[0] == pytest.approx(D - r, abs=1e-15)
    e = 0.006  # offset across the axis
    assert cyl.ray_distance([0.02, e, 0], Z)[0] == pytest.approx(D - np.sqrt(r * r - e * e), abs=1e-15)
    # Beyond the flat end: miss, even though the infinite cylinder would be hit.
    assert cyl.ray_distance([L + 1e-4, 0, 0], Z)[0] == np.inf
    # Along the axis: hits the flat cap.
    assert cyl.ray_distance([-L - 0.02, 0.003, D], X)[0] == pytest.approx(0.02, abs=1e-15)
    # Parallel to the axis but outside the radius: miss; inside: 0.
    assert cyl.ray_distance([-0.2, 0.02, D], X)[0] == np.inf
    assert cyl.ray_distance([0.0, 0.002, D], X)[0] == 0.0


def test_box_face_and_rotated_edge():
    D, a = 0.1, 0.02
    box = Box([D, 0, 0], [a, a, 0.01])
    assert box.ray_distance([0, 0, 0], X)[0] == pytest.approx(D - a, abs=1e-15)
    assert box.ray_distance([0, 0, 0], [[0, 1, 0]])[0] == np.inf
    # Turned 45 degrees about z, the ray along x meets the vertical edge at D - a sqrt(2).
    turned = Box([D, 0, 0], [a, a, 0.01], _rot([0, 0, 1], np.pi / 4))
    assert turned.ray_distance([0, 0, 0], X)[0] == pytest.approx(D - a * np.sqrt(2), abs=1e-14)
    # From inside: 0.
    assert box.ray_distance([D, 0, 0], Z)[0] == 0.0


def test_capsule_cap_and_body():
    D, r, L = 0.07, 0.008, 0.03
    along_z = Capsule([0, 0, D], [0, 0, D + L], r)
    assert along_z.ray_distance([0, 0, 0], Z)[0] == pytest.approx(D - r, abs=1e-15)  # cap apex
    along_x = Capsule([-L, 0, D], [L, 0, D], r)
    assert along_x.ray_distance([0.01, 0, 0], Z)[0] == pytest.approx(D - r, abs=1e-15)  # body
    e = 0.005  # beyond the end of the axis: hits the spherical cap at D - sqrt(r^2 - e^2)
    assert along_x.ray_distance([L + e, 0, 0], Z)[0] == pytest.approx(D - np.sqrt(r * r - e * e), abs=1e-15)
    assert along_x.ray_distance([L + r + 1e-4, 0, 0], Z)[0] == np.inf


def test_bent_tube_equals_capsule_union():
    pts = np.array([[-0.04, 0.0, 0.05], [0.0, 0.01, 0.06], [0.03, -0.02, 0.05]])
    r = 0.006
    tube = BentTube(pts, r)
    caps = [Capsule(pts[0], pts[1], r), Capsule(pts[1], pts[2], r)]
    rng = np.random.default_rng(2)
    d = _unit(rng.standard_normal((4000, 3)) + [0, 0, 2.0])
    # One shared origin (the sensor's fast path) ...
    got = tube.ray_distance([0, 0, 0], d)
    want = np.minimum(caps[0].ray_distance([0, 0, 0], d), caps[1].ray_distance([0, 0, 0], d))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-15)  # same hits, round-off apart
    assert np.isfinite(got).sum() > 200
    # ... and one origin per ray (the general path).
    o = rng.uniform(-0.02, 0.02, (4000, 3))
    got = tube.ray_distance(o, d)
    want = np.minimum(caps[0].ray_distance(o, d), caps[1].ray_distance(o, d))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-15)
    # Signed distance is the minimum of the capsules' distances.
    x = rng.uniform(-0.05, 0.05, (500, 3)) + [0, 0, 0.05]
    np.testing.assert_allclose(tube.distance(x), np.minimum(caps[0].distance(x), caps[1].distance(x)), atol=1e-15)


def test_max_distance_cuts_far_hits():
    s = Sphere([0, 0, 0.1], 0.03)
    assert s.ray_distance([0, 0, 0], Z, max_distance=0.0701)[0] == pytest.approx(0.07)
    assert s.ray_distance([0, 0, 0], Z, max_distance=0.0699)[0] == np.inf
    tube = BentTube([[-0.1, 0, 0.1], [0.1, 0, 0.1]], 0.01)
    assert tube.ray_distance([0, 0, 0], Z, max_distance=0.05)[0] == np.inf
    assert tube.ray_distance([0, 0, 0], Z, max_distance=0.095)[0] == pytest.approx(0.09)
    table = Plane([0, 0, -0.2], [0, 0, 1])
    assert table.ray_distance([0, 0, 0], -Z, max_distance=0.1)[0] == np.inf


def test_scene_is_the_union():
    a, b = Sphere([0, 0, 0.1], 0.02), Box([0, 0, 0.05], [0.01, 0.01, 0.01])
    scene = Scene([a, Scene([b])])
    assert len(scene) == 2
    rng = np.random.default_rng(3)
    d = _unit(rng.standard_normal((1000, 3)) + [0, 0, 3.0])
    o = np.zeros(3)
    np.testing.assert_array_equal(scene.ray_distance(o, d), np.minimum(a.ray_distance(o, d), b.ray_distance(o, d)))
    x = rng.uniform(-0.1, 0.1, (200, 3))
    np.testing.assert_array_equal(scene.distance(x), np.minimum(a.distance(x), b.distance(x)))
    assert Scene().ray_distance([0, 0, 0], Z)[0] == np.inf


# ------------------------------------------------------------------ signed distances


def test_signed_distance_closed_forms():
    assert Plane([0, 0, 1], [0, 0, 2]).distance([0.3, 0.4, 3.0])[0] == pytest.approx(2.0)
    assert Sphere([1, 0, 0], 0.5).distance([[1, 0, 0], [3, 0, 0]]).tolist() == pytest.approx([-0.5, 1.5])
    box = Box([0, 0, 0], [1, 2, 3])
    assert box.distance([2, 3, 3])[0] == pytest.approx(np.sqrt(2.0))  # off an edge
    assert box.distance([0.5, 0, 0])[0] == pytest.approx(-0.5)  # inside: minus the nearest face gap
    cyl = Cylinder([0, 0, 0], [0, 0, 1], 0.5)
    assert cyl.distance([1.5, 0, 2])[0] == pytest.approx(np.sqrt(2.0))  # off the cap rim
    assert cyl.distance([0.2, 0, 0.5])[0] == pytest.approx(-0.3)
    assert cyl.distance([0, 0, 1.5])[0] == pytest.approx(0.5)
    cap = Capsule([0, 0, 0], [0, 0, 1], 0.5)
    assert cap.distance([0, 0, 2])[0] == pytest.approx(0.5)
    assert cap.distance([1, 0, 0.5])[0] == pytest.approx(0.5)


PRIMITIVES = {
    "plane": Plane([0, 0, -0.02], _unit([0.1, -0.2, 1.0])),
    "sphere": Sphere([0.01, 0.02, 0.04], 0.015),
    "cylinder": Cylinder([-0.03, 0.0, 0.04], [0.02, 0.01, 0.05], 0.008),
    "capsule": Capsule([-0.02, -0.01, 0.03], [0.03, 0.01, 0.05], 0.007),
    "box": Box([0.0, 0.01, 0.04], [0.03, 0.005, 0.01], _rot([1, 2, 3], 0.7)),
    "bent_tube": BentTube([[-0.05, 0, 0.03], [-0.01, 0.01, 0.04], [0.01, -0.01, 0.035], [0.05, 0.0, 0.05]], 0.006),
}


@pytest.mark.parametrize("name", sorted(PRIMITIVES))
def test_ray_distance_agrees_with_signed_distance(name):
    """Brute force: the hit point is on the surface and no earlier point of the ray is inside."""
    prim = PRIMITIVES[name]
    rng = np.random.default_rng(4)
    o = rng.uniform(-0.01, 0.01, 3)
    d = _unit(rng.standard_normal((300, 3)) + [0, 0, 1.5])
    dist = prim.ray_distance(o, d)
    hits = np.isfinite(dist)
    assert 20 < hits.sum() < 300 or name == "plane"
    hit_points = o + dist[hits, None] * d[hits]
    np.testing.assert_allclose(prim.distance(hit_points), 0.0, atol=1e-12)
    s = np.linspace(0.0, 1.0, 400)[:-1]
    for i in range(len(d)):
        length = dist[i] if hits[i] else 0.2
        before = o + (s * length)[:, None] * d[i]
        assert np.all(prim.distance(before) > -1e-12), f"ray {i} passes through the solid before its hit"


@pytest.mark.parametrize("name", sorted(PRIMITIVES))
def test_transformed_moves_the_solid(name):
    prim = PRIMITIVES[name]
    rng = np.random.default_rng(5)
    pose = make_pose(_random_rotation(rng), rng.uniform(-1, 1, 3))
    moved = prim.transformed(pose)
    o = rng.uniform(-0.01, 0.01, 3)
    d = _unit(rng.standard_normal((500, 3)) + [0, 0, 1.5])
    np.testing.assert_allclose(
        moved.ray_distance(apply_pose(pose, o), d @ pose[:3, :3].T), prim.ray_distance(o, d), rtol=1e-9, atol=1e-12
    )
    x = rng.uniform(-0.06, 0.06, (300, 3))
    np.testing.assert_allclose(moved.distance(apply_pose(pose, x)), prim.distance(x), atol=1e-12)


# ------------------------------------------------------------------ validation


def test_validation_errors():
    with pytest.raises(DataError, match="not orthonormal"):
        Box([0, 0, 0], [1, 1, 1], np.diag([1.0, 1.0, 1.1]))
    with pytest.raises(DataError, match="reflection"):
        as_rotation(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(DataError, match="coincide"):
        Capsule([0, 0, 0], [0, 0, 0], 0.1)
    with pytest.raises(DataError, match="coincide"):
        BentTube([[0, 0, 0], [1, 0, 0], [1, 0, 0]], 0.1)
    with pytest.raises(DataError, match="positive"):
        Sphere([0, 0, 0], -1.0)
    with pytest.raises(DataError, match="zero vector"):
        Sphere([0, 0, 1], 0.1).ray_distance([0, 0, 0], [[0, 0, 0]])
    with pytest.raises(DataError, match="shape"):
        Sphere([0, 0, 1], 0.1).ray_distance(np.zeros((2, 3)), np.ones((3, 3)))
    with pytest.raises(DataError, match="4x4"):
        as_pose(np.eye(3))
    bad = np.eye(4)
    bad[3, 0] = 1.0
    with pytest.raises(DataError, match="last row"):
        as_pose(bad)
