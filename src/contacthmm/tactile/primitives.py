"""Solid primitives for analytic ray casting, and the rigid-frame helpers they share.

Every primitive is a closed solid in one frame (the world, for the LfD tasks) and answers two
vectorised questions:

``ray_distance(origins, directions, max_distance=inf) -> (N,)``
    The Euclidean distance along each ray, ``x(s) = o + s * d / |d|`` with ``s >= 0``, to the
    first point of the solid: the entry distance if the ray starts outside, **0 if the origin is
    already inside**, ``+inf`` if the ray never reaches the solid or reaches it beyond
    ``max_distance``.  (For a ray that starts outside this is the first positive surface hit.)
``distance(points) -> (N,)``
    Signed distance to the surface: positive outside, zero on it, negative inside.  Exact for
    the convex primitives; for unions (:class:`BentTube`, :class:`Scene`) it is the minimum of
    the parts' distances, which is exact outside and, inside, a lower bound on the depth.

``transformed(pose)`` returns the same solid moved by a rigid 4x4 pose (``x' = R x + t``), which
is how objects are placed or moved in a scene.

All work is numpy: a single origin broadcast against many directions (the sensor's case) keeps
most intermediates at shape (N,).  Bounded primitives first test each ray against a bounding
sphere and run the exact test only on the rays that can hit it, so small objects cost little.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Iterable, Sequence

import numpy as np

from contacthmm.errors import DataError

#: Largest allowed entry of ``|R^T R - I|`` (and ``|det R - 1|``) for a matrix to count as a
#: rotation.  1e-6 accepts rotations stored with single-precision round-off and rejects
#: anything that is visibly not a rotation (a scale, a shear, a reflection).
ROTATION_TOLERANCE = 1e-6

__all__ = [
    "ROTATION_TOLERANCE",
    "as_rotation",
    "as_pose",
    "apply_pose",
    "make_pose",
    "Primitive",
    "Plane",
    "Sphere",
    "Cylinder",
    "Capsule",
    "Box",
    "BentTube",
    "Scene",
    "as_scene",
]

_INF = np.inf


# --------------------------------------------------------------------------------------------
# frames
# --------------------------------------------------------------------------------------------


def as_rotation(rotation, name: str = "rotation", *, tol: float = ROTATION_TOLERANCE) -> np.ndarray:
    """Check and return a proper rotation matrix.

    Parameters
    ----------
    rotation : array_like, shape (3, 3)
        Candidate rotation R.
    name : str
        What the matrix is, for the error message.
    tol : float
        Allowed ``max |R^T R - I|`` and ``|det R - 1|`` (default :data:`ROTATION_TOLERANCE`).

    Returns
    -------
    ndarray, shape (3, 3), float64

    Raises
    ------
    DataError
        Wrong shape, non-finite entries, not orthonormal, or a reflection (det = -1).
    """
    try:
        r = np.array(rotation, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{name} must be a 3x3 array of numbers ({exc})") from None
    if r.shape != (3, 3):
        raise DataError(f"{name} must have shape (3, 3), got {r.shape}")
    if not np.all(np.isfinite(r)):
        raise DataError(f"{name} has non-finite entries; give a finite rotation matrix")
    err = float(np.max(np.abs(r.T @ r - np.eye(3))))
    if err > tol:
        raise DataError(
            f"{name} is not orthonormal (max |R^T R - I| = {err:.3g} > tolerance {tol:g}); "
            "give a rotation matrix (re-orthonormalise it, e.g. by an SVD, if it drifted)"
        )
    det = float(np.linalg.det(r))
    if abs(det - 1.0) > tol:
        raise DataError(f"{name} has determinant {det:.6g}, not +1: it is a reflection, not a rotation")
    return r


def as_pose(pose, name: str = "pose", *, tol: float = ROTATION_TOLERANCE) -> np.ndarray:
    """Check and return a rigid homogeneous transform.

    Parameters
    ----------
    pose : array_like, shape (4, 4) or None
        ``[[R, t], [0, 0, 0, 1]]`` with R a rotation (checked by :func:`as_rotation`); ``None``
        means the identity.
    name : str
        What the pose is, for the error message.
    tol : float
        Rotation tolerance, and the allowed deviation of the last row from ``[0, 0, 0, 1]``.

    Returns
    -------
    ndarray, shape (4, 4), float64
    """
    if pose is None:
        return np.eye(4)
    try:
        p = np.array(pose, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{name} must be a 4x4 array of numbers ({exc})") from None
    if p.shape != (4, 4):
        raise DataError(f"{name} must be a 4x4 homogeneous transform, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise DataError(f"{name} has non-finite entries")
    if float(np.max(np.abs(p[3] - [0.0, 0.0, 0.0, 1.0]))) > tol:
        raise DataError(f"{name} last row is {p[3].tolist()}, expected [0, 0, 0, 1]")
    as_rotation(p[:3, :3], f"rotation block of {name}", tol=tol)
    return p


def make_pose(rotation=None, translation=None) -> np.ndarray:
    """Build a 4x4 pose ``[[R, t], [0, 0, 0, 1]]``.

    Parameters
    ----------
    rotation : array_like, shape (3, 3), optional
        Rotation R (identity if omitted); checked by :func:`as_rotation`.
    translation : array_like, shape (3,), optional
        Translation t (zero if omitted).

    Returns
    -------
    ndarray, shape (4, 4)
    """
    pose = np.eye(4)
    if rotation is not None:
        pose[:3, :3] = as_rotation(rotation)
    if translation is not None:
        pose[:3, 3] = _as_vector(translation, "translation")
    return pose


def apply_pose(pose, points) -> np.ndarray:
    """Map points by a pose: ``x' = R x + t``.

    Parameters
    ----------
    pose : array_like, shape (4, 4)
    points : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    p = as_pose(pose)
    x = np.asarray(points, dtype=np.float64)
    return x @ p[:3, :3].T + p[:3, 3]


# --------------------------------------------------------------------------------------------
# small vector helpers
# --------------------------------------------------------------------------------------------


def _as_vector(x, name: str) -> np.ndarray:
    try:
        v = np.array(x, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{name} must be 3 numbers ({exc})") from None
    if v.shape != (3,):
        raise DataError(f"{name} must have 3 elements, got {v.size}")
    if not np.all(np.isfinite(v)):
        raise DataError(f"{name} must be finite, got {v.tolist()}")
    return v


def _as_positive(x, name: str) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise DataError(f"{name} must be a number, got {x!r}") from None
    if not (np.isfinite(v) and v > 0):
        raise DataError(f"{name} must be a finite positive number, got {v}")
    return v


def _as_points(points, name: str = "points") -> np.ndarray:
    try:
        x = np.array(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{name} must be an array of numbers ({exc})") from None
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2 or x.shape[1] != 3:
        raise DataError(f"{name} must have shape (N, 3) or (3,), got {np.shape(points)}")
    return x


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product of (3,) / (N, 3) arrays, keeping (3,) x (N, 3) products as matmuls."""
    if a.ndim == 1 and b.ndim == 1:
        return np.dot(a, b)
    if a.ndim == 1:
        return b @ a
    if b.ndim == 1:
        return a @ b
    return np.einsum("ij,ij->i", a, b)


def _slab(s0, ds, lo, hi):
    """Ray-parameter interval on which ``lo <= s0 + t * ds <= hi`` (empty: t_in > t_out)."""
    s0 = np.asarray(s0, dtype=np.float64)
    ds = np.asarray(ds, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / ds
        t1 = (lo - s0) * inv
        t2 = (hi - s0) * inv
    t_in = np.minimum(t1, t2)
    t_out = np.maximum(t1, t2)
    parallel = ds == 0.0
    if np.any(parallel):
        # A ray parallel to the slab is inside for all t or for none.
        inside = (s0 >= lo) & (s0 <= hi)
        t_in = np.where(parallel, np.where(inside, -_INF, _INF), t_in)
        t_out = np.where(parallel, np.where(inside, _INF, -_INF), t_out)
    return t_in, t_out


def _entry(t_in, t_out):
    """Distance to the solid from an interval of a convex solid: max(t_in, 0), or inf on a miss."""
    hit = (t_in <= t_out) & (t_out >= 0.0)
    return np.where(hit, np.maximum(t_in, 0.0), _INF)


def _sphere_interval(o, d, center, radius):
    """Interval of unit rays o + t d inside the ball |x - center| <= radius."""
    w = o - center
    b = _dot(d, w)
    c = _dot(w, w) - radius * radius
    disc = b * b - c
    with np.errstate(invalid="ignore"):
        root = np.sqrt(disc)
    miss = disc < 0.0
    t_in = np.where(miss, _INF, -b - root)
    t_out = np.where(miss, -_INF, -b + root)
    return t_in, t_out


def _tube_interval(o, d, p0, u, radius):
    """Interval of unit rays inside the infinite cylinder of axis (p0, unit u) and radius."""
    w = o - p0
    du = _dot(d, u)
    wu = _dot(w, u)
    # Perpendicular parts: d_perp . d_perp = 1 - (d.u)^2 for unit d, and
    # w_perp . d_perp = w.d - (w.u)(d.u).
    a = 1.0 - du * du
    b = _dot(d, w) - wu * du
    c = _dot(w, w) - wu * wu - radius * radius
    disc = b * b - a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        root = np.sqrt(disc)
        t_in = (-b - root) / a
        t_out = (-b + root) / a
    ok = (a > 0.0) & (disc >= 0.0)
    t_in = np.where(ok, t_in, _INF)
    t_out = np.where(ok, t_out, -_INF)
    parallel = a <= 0.0
    if np.any(parallel):
        inside = np.broadcast_to(c <= 0.0, np.shape(parallel))
        t_in = np.where(parallel & inside, -_INF, t_in)
        t_out = np.where(parallel & inside, _INF, t_out)
    return t_in, t_out, du, wu


def _capsule_entry(o, d, p0, p1, u, length, radius):
    """Entry distance of unit rays into the capsule (union of its body and two end balls)."""
    t_in, t_out, du, wu = _tube_interval(o, d, p0, u, radius)
    s_in, s_out = _slab(wu, du, 0.0, length)
    body = _entry(np.maximum(t_in, s_in), np.minimum(t_out, s_out))
    ball0 = _entry(*_sphere_interval(o, d, p0, radius))
    ball1 = _entry(*_sphere_interval(o, d, p1, radius))
    return np.minimum(body, np.minimum(ball0, ball1))


def _segment_distance(x, p0, u, length):
    """Distance of points x (N, 3) to the segment p0 + s u, s in [0, length] (p0, u: (3,))."""
    w = x - p0
    s = np.clip(w @ u, 0.0, length)
    return np.linalg.norm(w - s[:, None] * u, axis=1)


# --------------------------------------------------------------------------------------------
# primitives
# --------------------------------------------------------------------------------------------


class Primitive(ABC):
    """A closed solid; see the module docstring for the contract of the two queries."""

    #: Ray fraction above which culling by the bounding sphere is not worth the gather.
    _CULL_FRACTION = 0.6

    def ray_distance(self, origins, directions, max_distance: float = _INF) -> np.ndarray:
        """Distance along each ray to the solid.

        Parameters
        ----------
        origins : array_like, shape (3,) or (N, 3)
            Ray origins o (one origin is shared by all rays).
        directions : array_like, shape (N, 3)
            Ray directions d, any non-zero length (normalised here).
        max_distance : float
            Hits farther than this are reported as ``+inf`` (default: no limit).

        Returns
        -------
        ndarray, shape (N,)
            ``min {s >= 0 : o + s d/|d| in solid}``; 0 if o is inside; ``+inf`` if none
            within ``max_distance``.
        """
        o, d = _prepare_rays(origins, directions)
        max_distance = float(max_distance)
        if not max_distance > 0:
            raise DataError(f"max_distance must be positive, got {max_distance}")
        return self._cast(o, d, max_distance)

    def _cast(self, o: np.ndarray, d: np.ndarray, max_distance: float) -> np.ndarray:
        """Entry distances of unit rays (o: (3,) or (N, 3)); culls by the bounding sphere."""
        n = d.shape[0]
        sphere = self.bounding_sphere
        if sphere is None:
            out = self._entry(o, d)
        else:
            center, radius = sphere
            cand = _sphere_candidates(o, d, center, radius, max_distance)
            if cand is None:
                out = self._entry(o, d)
            else:
                out = np.full(n, _INF)
                if cand.size:
                    sub_o = o if o.ndim == 1 else o[cand]
                    out[cand] = self._entry(sub_o, d[cand])
        if np.isfinite(max_distance):
            out = np.where(out <= max_distance, out, _INF)
        return out

    @property
    def bounding_sphere(self) -> tuple[np.ndarray, float] | None:
        """(center, radius) of a ball containing the solid, or None if it is unbounded."""
        return None

    @abstractmethod
    def _entry(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Entry distance of unit rays, no culling."""

    def distance(self, points) -> np.ndarray:
        """Signed distance of points to the surface (negative inside).

        Parameters
        ----------
        points : array_like, shape (N, 3) or (3,)

        Returns
        -------
        ndarray, shape (N,)
        """
        return self._distance(_as_points(points))

    @abstractmethod
    def _distance(self, x: np.ndarray) -> np.ndarray:
        """Signed distance of validated points (N, 3)."""

    @abstractmethod
    def transformed(self, pose) -> "Primitive":
        """The same solid moved by a rigid pose ``x' = R x + t`` (4x4)."""


def _prepare_rays(origins, directions):
    try:
        o = np.array(origins, dtype=np.float64)
        d = np.array(directions, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataError(f"ray origins and directions must be arrays of numbers ({exc})") from None
    if d.ndim == 1:
        d = d[None, :]
    if d.ndim != 2 or d.shape[1] != 3:
        raise DataError(f"ray directions must have shape (N, 3), got {np.shape(directions)}")
    if o.shape not in ((3,), d.shape):
        if o.shape == (1, 3):
            o = o[0]
        else:
            raise DataError(f"ray origins must have shape (3,) or {d.shape}, got {o.shape}")
    if not (np.all(np.isfinite(o)) and np.all(np.isfinite(d))):
        raise DataError("ray origins and directions must be finite")
    norm = np.linalg.norm(d, axis=1)
    if np.any(norm == 0.0):
        raise DataError(f"ray direction {int(np.argmin(norm))} is the zero vector; give non-zero directions")
    return o, d / norm[:, None]


def _sphere_candidates(o, d, center, radius, max_distance):
    """Indices of unit rays that can meet the ball (center, radius) within max_distance.

    Returns None when the test would not save work (origin inside the ball, several origins,
    or most rays are candidates), so that the caller tests all rays directly.
    """
    if o.ndim != 1:
        return None
    w = center - o
    dist2 = float(np.dot(w, w))
    c = dist2 - radius * radius
    if c <= 0.0:
        return None  # origin inside the ball: every ray meets it
    if np.sqrt(dist2) - radius > max_distance:
        return np.empty(0, dtype=np.intp)  # the whole ball is out of reach
    # From outside, a unit ray meets the ball iff its projection on w is at least
    # sqrt(|w|^2 - radius^2) (it points at the ball and passes within radius of the centre).
    cand = np.flatnonzero(d @ w >= np.sqrt(c))
    if cand.size > Primitive._CULL_FRACTION * d.shape[0]:
        return None
    return cand


class Plane(Primitive):
    """The closed half-space below a plane: ``{x : n . (x - p) <= 0}``.

    Parameters
    ----------
    point : array_like, shape (3,)
        A point p on the plane.
    normal : array_like, shape (3,)
        Outward normal n (pointing out of the solid, i.e. "up" for a table top); normalised.
    """

    def __init__(self, point, normal):
        self.point = _as_vector(point, "plane point")
        n = _as_vector(normal, "plane normal")
        norm = np.linalg.norm(n)
        if norm == 0.0:
            raise DataError("plane normal is the zero vector")
        self.normal = n / norm

    def _entry(self, o, d):
        s0 = _dot(o - self.point, self.normal)
        ds = _dot(d, self.normal)
        return _entry(*_slab(s0, ds, -_INF, 0.0))

    def _cast(self, o, d, max_distance):
        if o.ndim == 1:
            s0 = float(np.dot(o - self.point, self.normal))
            if s0 > max_distance:  # the plane is farther than any ray may go
                return np.full(d.shape[0], _INF)
        return super()._cast(o, d, max_distance)

    def _distance(self, x):
        return (x - self.point) @ self.normal

    def transformed(self, pose):
        p = as_pose(pose)
        return Plane(p[:3, :3] @ self.point + p[:3, 3], p[:3, :3] @ self.normal)

    def __repr__(self):
        return f"Plane(point={self.point.tolist()}, normal={self.normal.tolist()})"


class Sphere(Primitive):
    """A solid ball ``{x : |x - c| <= r}``.

    Parameters
    ----------
    center : array_like, shape (3,)
    radius : float
    """

    def __init__(self, center, radius):
        self.center = _as_vector(center, "sphere center")
        self.radius = _as_positive(radius, "sphere radius")

    @property
    def bounding_sphere(self):
        return self.center, self.radius

    def _entry(self, o, d):
        return _entry(*_sphere_interval(o, d, self.center, self.radius))

    def _distance(self, x):
        return np.linalg.norm(x - self.center, axis=1) - self.radius

    def transformed(self, pose):
        return Sphere(apply_pose(pose, self.center), self.radius)

    def __repr__(self):
        return f"Sphere(center={self.center.tolist()}, radius={self.radius})"


class _Segment:
    """Shared axis bookkeeping of the solids built on a segment p0 -> p1."""

    def _set_axis(self, p0, p1, radius, what):
        self.p0 = _as_vector(p0, f"{what} p0")
        self.p1 = _as_vector(p1, f"{what} p1")
        self.radius = _as_positive(radius, f"{what} radius")
        axis = self.p1 - self.p0
        self.length = float(np.linalg.norm(axis))
        if self.length == 0.0:
            raise DataError(f"{what} end points p0 and p1 coincide; give distinct end points (or use a Sphere)")
        self.axis = axis / self.length


class Cylinder(_Segment, Primitive):
    """A solid finite cylinder with flat caps: axis segment p0 -> p1, radius r.

    Parameters
    ----------
    p0, p1 : array_like, shape (3,)
        Centres of the two caps (distinct).
    radius : float
    """

    def __init__(self, p0, p1, radius):
        self._set_axis(p0, p1, radius, "cylinder")

    @property
    def bounding_sphere(self):
        return 0.5 * (self.p0 + self.p1), float(np.hypot(0.5 * self.length, self.radius))

    def _entry(self, o, d):
        t_in, t_out, du, wu = _tube_interval(o, d, self.p0, self.axis, self.radius)
        s_in, s_out = _slab(wu, du, 0.0, self.length)
        return _entry(np.maximum(t_in, s_in), np.minimum(t_out, s_out))

    def _distance(self, x):
        w = x - self.p0
        a = w @ self.axis
        radial = np.linalg.norm(w - a[:, None] * self.axis, axis=1) - self.radius
        axial = np.abs(a - 0.5 * self.length) - 0.5 * self.length
        outside = np.hypot(np.maximum(radial, 0.0), np.maximum(axial, 0.0))
        return outside + np.minimum(np.maximum(radial, axial), 0.0)

    def transformed(self, pose):
        return Cylinder(apply_pose(pose, self.p0), apply_pose(pose, self.p1), self.radius)

    def __repr__(self):
        return f"Cylinder(p0={self.p0.tolist()}, p1={self.p1.tolist()}, radius={self.radius})"


class Capsule(_Segment, Primitive):
    """A solid capsule: all points within ``radius`` of the segment p0 -> p1.

    Parameters
    ----------
    p0, p1 : array_like, shape (3,)
        End points of the axis segment (distinct); the caps are half-balls around them.
    radius : float
    """

    def __init__(self, p0, p1, radius):
        self._set_axis(p0, p1, radius, "capsule")

    @property
    def bounding_sphere(self):
        return 0.5 * (self.p0 + self.p1), 0.5 * self.length + self.radius

    def _entry(self, o, d):
        return _capsule_entry(o, d, self.p0, self.p1, self.axis, self.length, self.radius)

    def _distance(self, x):
        return _segment_distance(x, self.p0, self.axis, self.length) - self.radius

    def transformed(self, pose):
        return Capsule(apply_pose(pose, self.p0), apply_pose(pose, self.p1), self.radius)

    def __repr__(self):
        return f"Capsule(p0={self.p0.tolist()}, p1={self.p1.tolist()}, radius={self.radius})"


class Box(Primitive):
    """A solid box (rectangular prism).

    Parameters
    ----------
    center : array_like, shape (3,)
    half_extents : array_like, shape (3,)
        Half side lengths (hx, hy, hz) along the box's own axes, all positive.
    rotation : array_like, shape (3, 3), optional
        World-from-box rotation; its columns are the box axes (identity if omitted).
    """

    def __init__(self, center, half_extents, rotation=None):
        self.center = _as_vector(center, "box center")
        h = _as_vector(half_extents, "box half_extents")
        if np.any(h <= 0):
            raise DataError(f"box half_extents must all be positive, got {h.tolist()}")
        self.half_extents = h
        self.rotation = np.eye(3) if rotation is None else as_rotation(rotation, "box rotation")

    @property
    def bounding_sphere(self):
        return self.center, float(np.linalg.norm(self.half_extents))

    def _entry(self, o, d):
        # Slab method in the box frame.
        ob = (o - self.center) @ self.rotation
        db = d @ self.rotation
        t_in = np.full(d.shape[0], -_INF)
        t_out = np.full(d.shape[0], _INF)
        for k in range(3):
            s_in, s_out = _slab(ob[..., k], db[:, k], -self.half_extents[k], self.half_extents[k])
            t_in = np.maximum(t_in, s_in)
            t_out = np.minimum(t_out, s_out)
        return _entry(t_in, t_out)

    def _distance(self, x):
        q = np.abs((x - self.center) @ self.rotation) - self.half_extents
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        return outside + np.minimum(q.max(axis=1), 0.0)

    def transformed(self, pose):
        p = as_pose(pose)
        return Box(apply_pose(p, self.center), self.half_extents, p[:3, :3] @ self.rotation)

    def __repr__(self):
        return (
            f"Box(center={self.center.tolist()}, half_extents={self.half_extents.tolist()}, "
            f"rotation={self.rotation.tolist()})"
        )


class BentTube(Primitive):
    """A tube of constant radius along a 3-D polyline: the union of capsules on its segments.

    Parameters
    ----------
    points : array_like, shape (M, 3), M >= 2
        Polyline vertices; consecutive vertices must differ.
    radius : float

    Notes
    -----
    Ray casting tests every (ray, segment) pair against the segment's bounding ball with one
    matrix product, then runs the exact capsule test only on the pairs that pass, so a long,
    finely sampled tube costs about as much as the few segments near the rays.
    """

    def __init__(self, points, radius):
        try:
            pts = np.array(points, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise DataError(f"bent tube points must be an (M, 3) array of numbers ({exc})") from None
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2:
            raise DataError(f"bent tube points must have shape (M, 3) with M >= 2, got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise DataError("bent tube points must be finite")
        seg = np.diff(pts, axis=0)
        lengths = np.linalg.norm(seg, axis=1)
        if np.any(lengths == 0.0):
            i = int(np.flatnonzero(lengths == 0.0)[0])
            raise DataError(f"bent tube points {i} and {i + 1} coincide; drop repeated vertices")
        self.points = pts
        self.radius = _as_positive(radius, "bent tube radius")
        self._p0 = pts[:-1]
        self._p1 = pts[1:]
        self._len = lengths
        self._u = seg / lengths[:, None]
        self._mid = 0.5 * (self._p0 + self._p1)
        self._ball = 0.5 * lengths + self.radius

    @property
    def bounding_sphere(self):
        lo, hi = self.points.min(axis=0), self.points.max(axis=0)
        center = 0.5 * (lo + hi)
        return center, float(np.max(np.linalg.norm(self.points - center, axis=1))) + self.radius

    def _cast(self, o, d, max_distance):
        return self._pair_entry(o, d, max_distance)

    def _entry(self, o, d):
        return self._pair_entry(o, d, _INF)

    def _pair_entry(self, o, d, max_distance):
        n = d.shape[0]
        out = np.full(n, _INF)
        if o.ndim == 1:
            # Segments whose ball is out of reach of the shared origin cannot be hit.
            w = self._mid - o  # (S, 3)
            dist = np.linalg.norm(w, axis=1)
            segs = np.flatnonzero(dist - self._ball <= max_distance)
            if segs.size == 0:
                return out
            w = w[segs]
            c = dist[segs] ** 2 - self._ball[segs] ** 2
            # A ray meets a ball seen from outside iff d.w >= sqrt(|w|^2 - rho^2); every ray
            # meets a ball around the origin.  (S, N) layout keeps the broadcast row-wise.
            with np.errstate(invalid="ignore"):
                thr = np.where(c > 0.0, np.sqrt(c), -_INF)
            ok = (w @ d.T) >= thr[:, None]
            col, ray = np.nonzero(ok)
        else:
            segs = np.arange(len(self._len))
            mid = self._mid
            b = np.einsum("nk,nk->n", d, o)[:, None] - d @ mid.T
            oo = np.einsum("nk,nk->n", o, o)[:, None]
            c = oo - 2.0 * (o @ mid.T) + np.einsum("ij,ij->i", mid, mid) - self._ball**2
            disc = b * b - c
            with np.errstate(invalid="ignore"):
                root = np.sqrt(disc)
            ok = (disc >= 0.0) & (root - b >= 0.0) & (-b - root <= max_distance)
            ray, col = np.nonzero(ok)
        if ray.size == 0:
            return out
        seg = segs[col]
        sub_o = o if o.ndim == 1 else o[ray]
        hit = _capsule_entry(
            sub_o, d[ray], self._p0[seg], self._p1[seg], self._u[seg], self._len[seg], self.radius
        )
        np.minimum.at(out, ray, hit)
        if np.isfinite(max_distance):
            out = np.where(out <= max_distance, out, _INF)
        return out

    def _distance(self, x):
        w = x[:, None, :] - self._p0[None, :, :]  # (N, S, 3)
        s = np.clip(np.einsum("nsk,sk->ns", w, self._u), 0.0, self._len)
        dist = np.linalg.norm(w - s[..., None] * self._u[None], axis=2)
        return dist.min(axis=1) - self.radius

    def transformed(self, pose):
        return BentTube(apply_pose(pose, self.points), self.radius)

    def __repr__(self):
        return f"BentTube({len(self.points)} points, radius={self.radius})"


class Scene(Primitive):
    """The union of primitives: ray distance and signed distance are minima over the parts.

    Parameters
    ----------
    primitives : iterable of Primitive
        Parts (nested scenes are flattened).  An empty scene is allowed and never hit.
    """

    def __init__(self, primitives: Iterable[Primitive] = ()):
        parts: list[Primitive] = []
        for p in primitives:
            if isinstance(p, Scene):
                parts.extend(p.primitives)
            elif isinstance(p, Primitive):
                parts.append(p)
            else:
                raise DataError(f"a scene holds Primitive objects, got {type(p).__name__}")
        self.primitives: tuple[Primitive, ...] = tuple(parts)

    def _cast(self, o, d, max_distance):
        out = np.full(d.shape[0], _INF)
        for p in self.primitives:
            np.minimum(out, p._cast(o, d, max_distance), out=out)
        return out

    def _entry(self, o, d):
        return self._cast(o, d, _INF)

    def _distance(self, x):
        out = np.full(x.shape[0], _INF)
        for p in self.primitives:
            np.minimum(out, p._distance(x), out=out)
        return out

    def transformed(self, pose):
        return Scene(p.transformed(pose) for p in self.primitives)

    def __len__(self):
        return len(self.primitives)

    def __repr__(self):
        return f"Scene({list(self.primitives)!r})"


def as_scene(objects: Primitive | Sequence[Primitive] | None) -> Scene:
    """Wrap objects as a :class:`Scene`.

    Parameters
    ----------
    objects : Primitive, sequence of Primitive, Scene, or None
        None gives the empty scene.

    Returns
    -------
    Scene
    """
    if objects is None:
        return Scene()
    if isinstance(objects, Scene):
        return objects
    if isinstance(objects, Primitive):
        return Scene([objects])
    try:
        return Scene(list(objects))
    except TypeError:
        raise DataError(f"objects must be a Primitive or a sequence of them, got {type(objects).__name__}") from None
