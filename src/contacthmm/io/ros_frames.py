"""Frame poses composed along the ``/tf`` + ``/tf_static`` tree.

Every ``geometry_msgs/TransformStamped`` of ``/tf`` and ``/tf_static`` is an edge
parent -> child of the transform tree (a frame has one parent).  The pose of frame C in
frame P at a time t is composed along the tree: with ``T_a_b`` the pose of b in a,
``T_P_C = T_r_P^-1 T_r_C`` over the common ancestor r, each edge taken at t.  An edge of
``/tf_static`` is constant (its last message); an edge of ``/tf`` is interpolated between its
two messages around t -- the translation linearly, the rotation by spherical linear
interpolation (as tf2 does) -- and known only inside its first and last message: that span
takes part in the overlap rule of :mod:`contacthmm.io.resample`.  Frame names are compared
without a leading ``/`` (ROS 1 names often have one).
"""

from __future__ import annotations

import numpy as np

from contacthmm.errors import DataError

__all__ = ["TFTree", "TF_TOPICS", "quaternion_to_matrix", "matrix_to_pose"]

TF_TOPICS = ("/tf", "/tf_static")

#: Below this angle (rad) between two quaternions slerp becomes a normalised linear blend:
#: sin(angle) would divide round-off (1e-6 rad: the blend's error is ~1e-13, far below any
#: sensor's resolution).
SLERP_LINEAR_BELOW = 1e-6


_POSE_FIELDS = ("translation.x", "translation.y", "translation.z", "rotation.x", "rotation.y", "rotation.z",
                "rotation.w")


def _name(frame: str) -> str:
    return str(frame).lstrip("/")


class TFTree:
    """Collects the edges of ``/tf`` / ``/tf_static`` messages, then composes poses.

    Parameters
    ----------
    source : str
        The bag, for messages.
    use_header : bool
        Times of ``/tf`` edges: each transform's ``header.stamp`` (True) or the receive time.
    """

    def __init__(self, source: str, use_header: bool):
        self.source = source
        self.use_header = use_header
        self.edges: dict[str, tuple[str, bool]] = {}  # child -> (parent, static)
        self.samples: dict[str, tuple[list, list]] = {}  # child -> (times ns, [x y z qx qy qz qw])
        #: transforms dropped for an empty frame name (tf2 drops them too: no frame is named "")
        self.unnamed = 0

    def handler(self, static: bool):
        def add(msg, receive_ns):
            for tr in msg.transforms:
                child, parent = _name(tr.child_frame_id), _name(tr.header.frame_id)
                if not child or not parent:
                    self.unnamed += 1
                    continue
                known = self.edges.get(child)
                if known is not None and known[0] != parent:
                    raise DataError(f"{self.source}: /tf: frame {child!r} has two parents, {known[0]!r} and "
                                    f"{parent!r}; a transform tree gives each frame one parent")
                self.edges[child] = (parent, static or (known is not None and known[1]))
                st = tr.header.stamp
                nsec = getattr(st, "nanosec", None)
                stamp = int(st.sec) * 1_000_000_000 + int(getattr(st, "nsec", 0) if nsec is None else nsec)
                t, q = tr.transform.translation, tr.transform.rotation
                v = (float(t.x), float(t.y), float(t.z), float(q.x), float(q.y), float(q.z), float(q.w))
                self._check(v, TF_TOPICS[1] if static else TF_TOPICS[0], parent, child, stamp)
                times, vals = self.samples.setdefault(child, ([], []))
                times.append(stamp if self.use_header and not static else receive_ns)
                vals.append(v)
        return add

    def _check(self, v, topic, parent, child, stamp):
        """A transform must be finite with a rotation that can be normalised (a unit quaternion)."""
        where = f"{self.source}: {topic}: transform {parent!r} -> {child!r} stamped {stamp} ns"
        bad = [n for n, x in zip(_POSE_FIELDS, v) if not np.isfinite(x)]
        if bad:
            raise DataError(f"{where}: {bad[0]} is {v[_POSE_FIELDS.index(bad[0])]}; expected finite numbers "
                            "(the recording is broken: drop the message or the bag)")
        if not np.hypot.reduce(v[3:]) > 0:
            raise DataError(f"{where}: the rotation is the zero quaternion; expected a unit quaternion "
                            "(the recording is broken: drop the message or the bag)")

    def _chain(self, frame: str) -> list[str]:
        """frame, its parent, ..., the root."""
        out = [frame]
        while out[-1] in self.edges:
            out.append(self.edges[out[-1]][0])
            if len(out) > len(self.edges) + 1:
                raise DataError(f"{self.source}: /tf: the frames {out[-4:]} form a loop; a transform tree has none")
        return out

    def path(self, parent: str, child: str, where: str):
        """(edges up from child to the common ancestor, edges up from parent to it)."""
        parent, child = _name(parent), _name(child)
        known = sorted(set(self.edges) | {p for p, _ in self.edges.values()})
        for f in (parent, child):
            if f not in known:
                raise DataError(f"{self.source}: {where}: frame {f!r} is not in /tf or /tf_static; the frames are "
                                f"{known}; fix the frame name")
        up_c, up_p = self._chain(child), self._chain(parent)
        common = next((f for f in up_c if f in up_p), None)
        if common is None:
            raise DataError(f"{self.source}: {where}: frames {parent!r} and {child!r} are in two separate trees "
                            f"(roots {up_p[-1]!r} and {up_c[-1]!r}); no transform connects them")
        return up_c[: up_c.index(common)], up_p[: up_p.index(common)]

    def spans(self, parent: str, child: str, where: str) -> list[tuple[str, int, int]]:
        """(label, first ns, last ns) of every moving edge on the path."""
        a, b = self.path(parent, child, where)
        out = []
        for c in a + b:
            p, static = self.edges[c]
            if not static:
                t = np.asarray(self.samples[c][0], dtype=np.int64)
                out.append((f"/tf {p}->{c}", int(t.min()), int(t.max())))
        return out

    def _edge(self, child: str, t: np.ndarray) -> np.ndarray:
        """(m, 4, 4) pose of child in its parent at times t (ns)."""
        parent, static = self.edges[child]
        times, vals = self.samples[child]
        v = np.asarray(vals, dtype=np.float64)
        if static:
            pose = np.broadcast_to(v[-1], (t.size, 7))
        else:
            ts = np.asarray(times, dtype=np.int64)
            order = np.argsort(ts, kind="stable")
            ts, v = ts[order], v[order]
            keep = np.ones(ts.size, dtype=bool)
            keep[:-1] = ts[1:] != ts[:-1]  # several at one time: the last received
            ts, v = ts[keep], v[keep]
            pose = _interpolate_poses(ts, v, t)
        return _to_matrix(pose)

    def pose(self, parent: str, child: str, t: np.ndarray, where: str) -> np.ndarray:
        """(m, 4, 4): the pose of ``child`` in ``parent`` at times ``t`` (ns, inside the spans)."""
        a, b = self.path(parent, child, where)
        t = np.asarray(t, dtype=np.int64)
        eye = np.broadcast_to(np.eye(4), (t.size, 4, 4))
        T_c = eye.copy()
        for c in a:  # common <- ... <- child: T_common_child = T_common_x ... T_y_child
            T_c = self._edge(c, t) @ T_c
        T_p = eye.copy()
        for c in b:
            T_p = self._edge(c, t) @ T_p
        return _inverse(T_p) @ T_c


def _interpolate_poses(ts: np.ndarray, v: np.ndarray, t: np.ndarray) -> np.ndarray:
    if ts.size == 1:
        return np.broadcast_to(v[0], (t.size, 7)).copy()
    i = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, ts.size - 2)
    t0, t1 = ts[i], ts[i + 1]
    u = ((t - t0).astype(np.float64) / (t1 - t0).astype(np.float64))[:, None]
    out = np.empty((t.size, 7))
    out[:, :3] = v[i, :3] + (v[i + 1, :3] - v[i, :3]) * u
    q0 = _unit(v[i, 3:])
    q1 = _unit(v[i + 1, 3:])
    d = np.einsum("ij,ij->i", q0, q1)
    q1 = np.where(d[:, None] < 0, -q1, q1)  # the shorter way round
    d = np.abs(d)
    ang = np.arccos(np.clip(d, -1.0, 1.0))[:, None]
    small = ang < SLERP_LINEAR_BELOW
    s = np.sin(np.where(small, 1.0, ang))
    w0 = np.where(small, 1.0 - u, np.sin((1.0 - u) * ang) / s)
    w1 = np.where(small, u, np.sin(u * ang) / s)
    out[:, 3:] = _unit(w0 * q0 + w1 * q1)
    return out


def _unit(q: np.ndarray) -> np.ndarray:
    # scaled by the largest component first, so that 1e300-sized components do not overflow the norm
    m = np.max(np.abs(q), axis=-1, keepdims=True)
    if np.any(m == 0):
        raise DataError("a /tf rotation is the zero quaternion; the recording is broken")
    q = q / m
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """(m, 3, 3) rotation matrices of unit quaternions (m, 4) ordered x, y, z, w."""
    x, y, z, w = _unit(np.asarray(q, dtype=np.float64)).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


def _to_matrix(pose: np.ndarray) -> np.ndarray:
    T = np.zeros((pose.shape[0], 4, 4))
    T[:, :3, :3] = quaternion_to_matrix(pose[:, 3:])
    T[:, :3, 3] = pose[:, :3]
    T[:, 3, 3] = 1.0
    return T


def _inverse(T: np.ndarray) -> np.ndarray:
    out = np.zeros_like(T)
    R = T[:, :3, :3]
    out[:, :3, :3] = np.swapaxes(R, 1, 2)
    out[:, :3, 3] = -np.einsum("tji,tj->ti", R, T[:, :3, 3])
    out[:, 3, 3] = 1.0
    return out


def matrix_to_pose(T: np.ndarray) -> np.ndarray:
    """(m, 7): x, y, z, qx, qy, qz, qw of poses (m, 4, 4), with qw >= 0."""
    R = T[:, :3, :3]
    m = T.shape[0]
    q = np.empty((m, 4))
    tr = np.trace(R, axis1=1, axis2=2)
    # Shepperd's method: divide by the largest of the four candidate components
    cand = np.stack([tr, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)
    k = np.argmax(cand, axis=1)
    for j in range(4):
        s = k == j
        if not s.any():
            continue
        r = R[s]
        if j == 0:
            w = np.sqrt(1.0 + tr[s]) / 2
            q[s] = np.stack([(r[:, 2, 1] - r[:, 1, 2]) / (4 * w), (r[:, 0, 2] - r[:, 2, 0]) / (4 * w),
                             (r[:, 1, 0] - r[:, 0, 1]) / (4 * w), w], axis=1)
        else:
            a = j - 1
            b, c = (a + 1) % 3, (a + 2) % 3
            e = np.sqrt(1.0 + r[:, a, a] - r[:, b, b] - r[:, c, c]) / 2
            comp = np.empty((s.sum(), 4))
            comp[:, a] = e
            comp[:, b] = (r[:, b, a] + r[:, a, b]) / (4 * e)
            comp[:, c] = (r[:, c, a] + r[:, a, c]) / (4 * e)
            comp[:, 3] = (r[:, c, b] - r[:, b, c]) / (4 * e)
            q[s] = comp
    q = np.where(q[:, 3:4] < 0, -q, q)
    return np.concatenate([T[:, :3, 3], q], axis=1)
