"""Rotation vectors (UR convention), unit quaternions (scalar-last, as scipy) and matrices.

All functions take one value or a batch along the leading axes. The rotation vector is the
axis times the angle in [0, pi]; the quaternion log/exp maps are the rotation-vector maps
(log(q) = rotvec, not half of it), so that ``log(q_goal^-1 q)`` is the orientation error in
radians used by the pose datasets.
"""

from __future__ import annotations

import math

import numpy as np

# Below this angle the series expansions are used: sin(a/2)/a and friends lose precision
# as a -> 0, and at exactly 0 they are 0/0.
_SMALL = 1e-6


def _half_sinc(angle: np.ndarray) -> np.ndarray:
    """sin(angle/2) / angle, exact at 0."""
    small = angle < _SMALL
    safe = np.where(small, 1.0, angle)
    return np.where(small, 0.5 - angle**2 / 48.0, np.sin(safe / 2) / safe)


def rotvec_to_quat(rv) -> np.ndarray:
    rv = np.asarray(rv, dtype=float)
    angle = np.linalg.norm(rv, axis=-1, keepdims=True)
    return np.concatenate([rv * _half_sinc(angle), np.cos(angle / 2)], axis=-1)


def quat_to_rotvec(q) -> np.ndarray:
    """The rotation vector with angle in [0, pi] (q and -q give the same one)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(q[..., 3:] < 0, -q, q)  # w >= 0 picks the short way round
    v, w = q[..., :3], q[..., 3:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2 * np.arctan2(s, w)
    return v / _half_sinc(angle)


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product a * b (apply b, then a)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    av, aw = a[..., :3], a[..., 3:]
    bv, bw = b[..., :3], b[..., 3:]
    v = aw * bv + bw * av + np.cross(av, bv)
    w = aw * bw - np.sum(av * bv, axis=-1, keepdims=True)
    return np.concatenate([v, w], axis=-1)


def quat_conj(q) -> np.ndarray:
    """The inverse of a unit quaternion."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def quat_log(q) -> np.ndarray:
    """Log map to the tangent space at the identity, as a rotation vector (rad)."""
    return quat_to_rotvec(q)


def quat_exp(rv) -> np.ndarray:
    """Exp map from a rotation vector (rad) to a unit quaternion."""
    return rotvec_to_quat(rv)


def relative_rotvec(q_ref, q) -> np.ndarray:
    """log(q_ref^-1 q): the orientation of q seen from q_ref's frame, in radians."""
    return quat_log(quat_mul(quat_conj(q_ref), q))


def rotvec_to_matrix(rv) -> np.ndarray:
    """Rodrigues' formula."""
    rv = np.asarray(rv, dtype=float)
    if rv.shape == (3,):
        return _rotvec_to_matrix_one(float(rv[0]), float(rv[1]), float(rv[2]))
    angle = np.linalg.norm(rv, axis=-1)[..., None, None]
    small = angle < _SMALL
    safe = np.where(small, 1.0, angle)
    a = np.where(small, 1.0 - angle**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - angle**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    k = skew(rv)
    return np.eye(3) + a * k + b * (k @ k)


def matrix_to_quat(m) -> np.ndarray:
    m = np.asarray(m, dtype=float)
    if m.shape == (3, 3):
        return np.array(_matrix_to_quat_one(m.tolist()))
    return np.array([_matrix_to_quat_one(r) for r in m.reshape(-1, 3, 3).tolist()]).reshape(*m.shape[:-2], 4)


def _matrix_to_quat_one(r) -> tuple:
    """Shepperd's method: branch on the largest of w, x, y, z so the square root is well away from 0."""
    tr = r[0][0] + r[1][1] + r[2][2]
    i = max(range(3), key=lambda k: r[k][k])
    if tr >= r[i][i]:
        s = 2.0 * math.sqrt(1.0 + tr)
        return ((r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s, s / 4)
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * math.sqrt(1.0 + r[i][i] - r[j][j] - r[k][k])
    q = [0.0, 0.0, 0.0, (r[k][j] - r[j][k]) / s]
    q[i], q[j], q[k] = s / 4, (r[j][i] + r[i][j]) / s, (r[k][i] + r[i][k]) / s
    return tuple(q)


def _rotvec_to_matrix_one(x: float, y: float, z: float) -> np.ndarray:
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < _SMALL:
        a, b = 1.0 - angle**2 / 6.0, 0.5 - angle**2 / 24.0
    else:
        a, b = math.sin(angle) / angle, (1.0 - math.cos(angle)) / angle**2
    xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z
    return np.array([[1.0 - b * (yy + zz), b * xy - a * z, b * xz + a * y],
                     [b * xy + a * z, 1.0 - b * (xx + zz), b * yz - a * x],
                     [b * xz - a * y, b * yz + a * x, 1.0 - b * (xx + yy)]])


def _quat_to_rotvec_one(x: float, y: float, z: float, w: float) -> np.ndarray:
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if w < 0:
        n = -n
    x, y, z, w = x / n, y / n, z / n, w / n
    s = math.sqrt(x * x + y * y + z * z)
    angle = 2.0 * math.atan2(s, w)
    k = 1.0 / (0.5 - angle**2 / 48.0) if angle < _SMALL else angle / math.sin(angle / 2)
    return np.array([x * k, y * k, z * k])


def quat_to_matrix(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    x, y, z, w = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-2)


def matrix_to_rotvec(m) -> np.ndarray:
    m = np.asarray(m, dtype=float)
    if m.shape == (3, 3):
        return _quat_to_rotvec_one(*_matrix_to_quat_one(m.tolist()))
    return quat_to_rotvec(matrix_to_quat(m))


def skew(v) -> np.ndarray:
    """The cross-product matrix [v]x, so that skew(v) @ u == cross(v, u)."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([
        np.stack([z, -w, y], axis=-1),
        np.stack([w, z, -x], axis=-1),
        np.stack([-y, x, z], axis=-1),
    ], axis=-2)


def pose_to_matrix(pose) -> np.ndarray:
    """A UR pose (x, y, z, rx, ry, rz) as a 4x4 homogeneous transform."""
    pose = np.asarray(pose, dtype=float)
    out = np.zeros(pose.shape[:-1] + (4, 4))
    out[..., :3, :3] = rotvec_to_matrix(pose[..., 3:])
    out[..., :3, 3] = pose[..., :3]
    out[..., 3, 3] = 1.0
    return out


def matrix_to_pose(m) -> np.ndarray:
    m = np.asarray(m, dtype=float)
    return np.concatenate([m[..., :3, 3], matrix_to_rotvec(m[..., :3, :3])], axis=-1)
