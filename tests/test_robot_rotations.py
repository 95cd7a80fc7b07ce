import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dsbench.robot import rotations as R


def _rotvecs(n=500, seed=0):
    rv = Rotation.random(n, random_state=seed).as_rotvec()
    tiny = rv[:20] / np.linalg.norm(rv[:20], axis=1, keepdims=True) * 1e-9
    return np.concatenate([rv, tiny, [[0.0, 0.0, 0.0]], [[0.0, 0.0, np.pi - 1e-9]]])


def test_rotvec_quaternion_round_trip_matches_scipy():
    rv = _rotvecs()
    q = R.rotvec_to_quat(rv)
    np.testing.assert_allclose(q, Rotation.from_rotvec(rv).as_quat(), atol=1e-12)  # scalar-last, as scipy
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(R.quat_to_rotvec(q), rv, atol=1e-9)
    # q and -q are the same rotation: the UR rotation vector (angle in [0, pi]) is unique
    np.testing.assert_allclose(R.quat_to_rotvec(-q), rv, atol=1e-9)


def test_single_values_take_the_same_answer_as_batches():
    rv = _rotvecs(50, seed=1)
    m = R.rotvec_to_matrix(rv)
    for i in range(len(rv)):
        np.testing.assert_allclose(R.rotvec_to_matrix(rv[i]), m[i], atol=1e-15)
        np.testing.assert_allclose(R.matrix_to_rotvec(m[i]), rv[i], atol=1e-9)
    np.testing.assert_allclose(m, Rotation.from_rotvec(rv).as_matrix(), atol=1e-12)


def test_matrix_quaternion_conversions_agree_with_scipy():
    rot = Rotation.random(300, random_state=2)
    q = R.matrix_to_quat(rot.as_matrix())
    q_ref = rot.as_quat()
    np.testing.assert_allclose(np.abs(np.sum(q * q_ref, axis=1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(R.quat_to_matrix(q_ref), rot.as_matrix(), atol=1e-12)


def test_log_exp_and_relative_rotation():
    a, b = Rotation.random(2, random_state=3)
    qa, qb = a.as_quat(), b.as_quat()
    rel = R.relative_rotvec(qa, qb)
    np.testing.assert_allclose(rel, (a.inv() * b).as_rotvec(), atol=1e-12)
    np.testing.assert_allclose(R.quat_mul(qa, R.quat_exp(rel)) * np.sign(qb[3]), qb * np.sign(qb[3]), atol=1e-12)
    np.testing.assert_allclose(R.relative_rotvec(qa, qa), 0.0, atol=1e-12)
    assert R.quat_log(np.array([0.0, 0.0, 0.0, 1.0])) == pytest.approx([0.0, 0.0, 0.0])


def test_pose_matrix_round_trip():
    rng = np.random.default_rng(4)
    poses = np.concatenate([rng.uniform(-1, 1, (100, 3)), Rotation.random(100, random_state=4).as_rotvec()], axis=1)
    np.testing.assert_allclose(R.matrix_to_pose(R.pose_to_matrix(poses)), poses, atol=1e-9)
    v, u = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(R.skew(v) @ u, np.cross(v, u), atol=1e-15)
