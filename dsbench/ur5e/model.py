"""The UR5e, written from its published kinematics: DH forward kinematics and a generated URDF.

No UR model ships offline, so the URDF is built here. Its joint frames follow the standard
(distal) DH convention of Universal Robots exactly, so the PyBullet base frame is the
controller's base frame and ``tool0`` is the controller's tool flange: with the TCP offset set
on the arm, ``actual_TCP_pose`` of a real UR5e and ``tcp_pose()`` of the sim agree.

Masses are the ones Universal Robots publishes per link; inertias are those of the solid
cylinders that also serve as collision and visual shapes (plausible, not measured).
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dsbench.control.safety import KinematicGuard
from dsbench.robot.rotations import matrix_to_rotvec
from dsbench.files import atomic_write_text

# Official UR5e DH parameters (m, rad): T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)
DH_D = np.array([0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996])
DH_A = np.array([0.0, -0.425, -0.3922, 0.0, 0.0, 0.0])
DH_ALPHA = np.array([math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0])

JOINT_NAMES = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
JOINT_LIMIT = 2 * math.pi  # rad, every joint
JOINT_SPEED_LIMIT = math.pi  # rad/s, every joint
JOINT_MARGIN = 0.2  # rad from a joint's limit at which kinematic_guard stops a run
MIN_MANIPULABILITY = 0.01  # √det(J Jᵀ): kinematic_guard stops a run heading below it
GUARD_LOOKAHEAD = 0.2  # s the guard extrapolates the measured joint speeds
JOINT_TORQUE_LIMIT = np.array([150.0, 150.0, 150.0, 28.0, 28.0, 28.0])  # N m, UR5e size 3 / size 1 joints
LINK_MASS = (4.0, 3.761, 8.058, 2.846, 1.37, 1.3, 0.365)  # base, shoulder .. wrist 3 (kg)

#: the TCP of the default gripper: between the fingertips, 10 mm above them
DEFAULT_TCP_OFFSET = 0.14
GRIPPER_STROKE = 0.0425  # m per finger, 85 mm opening
FINGER_TIP = 0.15  # fingertips this far along tool0 z


def dh_transforms(q) -> np.ndarray:
    """The six DH link transforms T_{i-1,i} for joint angles q (..., 6) -> (..., 6, 4, 4)."""
    q = np.asarray(q, dtype=float)
    ct, st = np.cos(q), np.sin(q)
    ca, sa = np.cos(DH_ALPHA), np.sin(DH_ALPHA)
    t = np.zeros(q.shape + (4, 4))
    t[..., 0, 0], t[..., 0, 1], t[..., 0, 2], t[..., 0, 3] = ct, -st * ca, st * sa, DH_A * ct
    t[..., 1, 0], t[..., 1, 1], t[..., 1, 2], t[..., 1, 3] = st, ct * ca, -ct * sa, DH_A * st
    t[..., 2, 1], t[..., 2, 2], t[..., 2, 3] = sa, ca, DH_D
    t[..., 3, 3] = 1.0
    return t


def forward_kinematics(q, tcp_offset: float = 0.0) -> np.ndarray:
    """Closed-form DH pose of tool0 (or of a TCP ``tcp_offset`` m along its z) as (..., 4, 4)."""
    t = dh_transforms(q)
    out = t[..., 0, :, :]
    for i in range(1, 6):
        out = out @ t[..., i, :, :]
    if tcp_offset:
        out = out.copy()
        out[..., :3, 3] += tcp_offset * out[..., :3, 2]
    return out


def joint_frames(q, tcp_offset: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint axes (6, 3) and origins (6, 3) in the base frame, and the TCP transform (4, 4)."""
    t = dh_transforms(q)
    axes = np.empty((6, 3))
    origins = np.empty((6, 3))
    acc = np.eye(4)
    for i in range(6):
        axes[i], origins[i] = acc[:3, 2], acc[:3, 3]
        acc = acc @ t[i]
    acc[:3, 3] += tcp_offset * acc[:3, 2]
    return axes, origins, acc


def jacobian(q, tcp_offset: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Geometric Jacobian (6, 6) of the TCP twist (v, w) in the base frame, and the TCP transform."""
    axes, origins, tcp = joint_frames(q, tcp_offset)
    d = tcp[:3, 3] - origins
    jac = np.empty((6, 6))
    # axes x d written out: numpy.cross costs more than the rest of the control step on one state
    jac[0] = axes[:, 1] * d[:, 2] - axes[:, 2] * d[:, 1]
    jac[1] = axes[:, 2] * d[:, 0] - axes[:, 0] * d[:, 2]
    jac[2] = axes[:, 0] * d[:, 1] - axes[:, 1] * d[:, 0]
    jac[3:] = axes.T
    return jac, tcp


def manipulability(q, tcp_offset: float = DEFAULT_TCP_OFFSET) -> float:
    """Yoshikawa's manipulability √det(J Jᵀ) of the TCP Jacobian at joint angles q."""
    jac = jacobian(q, tcp_offset)[0]
    return math.sqrt(max(float(np.linalg.det(jac @ jac.T)), 0.0))


def kinematic_guard(tcp_offset: float = DEFAULT_TCP_OFFSET) -> KinematicGuard:
    """The safety hook that stops a UR5e run before a joint's end of travel or deeper into a singularity.

    Its manipulability threshold is where the simulated controller's damped least squares starts
    to damp (``dsbench.ur5e.sim.MANIP_THRESHOLD``): above it the TCP moves exactly as commanded.
    """
    return KinematicGuard(lambda q: jacobian(q, tcp_offset)[0], min_manipulability=MIN_MANIPULABILITY,
                          joint_limit=JOINT_LIMIT, joint_margin=JOINT_MARGIN, lookahead=GUARD_LOOKAHEAD)


# -- URDF ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Cyl:
    radius: float
    length: float
    xyz: tuple = (0.0, 0.0, 0.0)
    rpy: tuple = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class _Box:
    size: tuple
    xyz: tuple = (0.0, 0.0, 0.0)


_ALONG_X = (0.0, math.pi / 2, 0.0)  # turns a URDF cylinder (along z) to lie along x

# Shapes per link, in the link frame (z = the link's joint axis). The upper arm and forearm run
# along -x, offset along their joint axis as on the real arm.
_SHAPES = {
    "base_link": [_Cyl(0.075, 0.09, (0, 0, 0.045))],
    "shoulder_link": [_Cyl(0.06, 0.12, (0, 0, -0.03)), _Cyl(0.06, 0.13, (0, -0.02, 0), (math.pi / 2, 0, 0))],
    "upper_arm_link": [_Cyl(0.054, 0.425, (-0.2125, 0, 0.13), _ALONG_X), _Cyl(0.06, 0.13, (0, 0, 0.065)),
                       _Cyl(0.045, 0.13, (-0.425, 0, 0.065))],
    "forearm_link": [_Cyl(0.04, 0.3922, (-0.1961, 0, 0.01), _ALONG_X), _Cyl(0.04, 0.12, (-0.3922, 0, 0.07))],
    "wrist_1_link": [_Cyl(0.045, 0.11, (0, 0, 0))],
    "wrist_2_link": [_Cyl(0.045, 0.11, (0, 0, 0))],
    "wrist_3_link": [_Cyl(0.045, 0.045, (0, 0, -0.0225))],
}
_COLOURS = {"base_link": "0.2 0.2 0.22 1", "wrist_3_link": "0.2 0.2 0.22 1"}
_ARM_COLOUR = "0.55 0.7 0.85 1"
_GRIPPER_COLOUR = "0.15 0.15 0.15 1"


def _f(v) -> str:
    return " ".join(repr(float(x)) for x in v)


def _geometry(shape) -> tuple[str, str]:
    if isinstance(shape, _Cyl):
        return (f'<origin xyz="{_f(shape.xyz)}" rpy="{_f(shape.rpy)}"/>',
                f'<geometry><cylinder radius="{shape.radius!r}" length="{shape.length!r}"/></geometry>')
    return f'<origin xyz="{_f(shape.xyz)}" rpy="0 0 0"/>', f'<geometry><box size="{_f(shape.size)}"/></geometry>'


def _inertia(mass: float, shapes) -> str:
    """Inertia of the first (main) shape as a solid body of the link's mass, at its centre."""
    s = shapes[0]
    if isinstance(s, _Cyl):
        axial = mass * s.radius**2 / 2
        perp = mass * (3 * s.radius**2 + s.length**2) / 12
        ixx, iyy, izz, rpy = perp, perp, axial, s.rpy
    else:
        x, y, z = s.size
        ixx, iyy, izz, rpy = mass * (y * y + z * z) / 12, mass * (x * x + z * z) / 12, mass * (x * x + y * y) / 12, (0, 0, 0)
    return (f'<inertial><origin xyz="{_f(s.xyz)}" rpy="{_f(rpy)}"/><mass value="{mass!r}"/>'
            f'<inertia ixx="{ixx!r}" ixy="0" ixz="0" iyy="{iyy!r}" iyz="0" izz="{izz!r}"/></inertial>')


def _link(name: str, mass: float, shapes, colour: str) -> str:
    parts = [f'<link name="{name}">', _inertia(mass, shapes) if mass else ""]
    for s in shapes:
        origin, geom = _geometry(s)
        parts.append(f'<visual>{origin}{geom}<material name="{name}_m"><color rgba="{colour}"/></material></visual>')
        parts.append(f"<collision>{origin}{geom}</collision>")
    parts.append("</link>")
    return "".join(parts)


def _frame_link(name: str) -> str:
    """A frame without a body; PyBullet would give a link without <inertial> 1 kg."""
    return (f'<link name="{name}"><inertial><mass value="0.001"/>'
            f'<inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial></link>')


def _joint(name, kind, parent, child, xyz=(0, 0, 0), rpy=(0, 0, 0), axis=(0, 0, 1), limit="") -> str:
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{_f(xyz)}" rpy="{_f(rpy)}"/><axis xyz="{_f(axis)}"/>{limit}</joint>')


def urdf(tcp_offset: float = DEFAULT_TCP_OFFSET) -> str:
    """The URDF text of the UR5e with its gripper; the ``tcp`` link sits ``tcp_offset`` m along tool0 z.

    Joint i's origin is the fixed part of DH step i-1 followed by the offset d_i along the new z
    (Rz(q) and Tz(d) commute), so the joint rotates exactly about the DH z axis.
    """
    links = ["base_link", "shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link",
             "wrist_3_link"]
    parts = ['<?xml version="1.0"?><robot name="ur5e">']
    for name, mass in zip(links, LINK_MASS):
        parts.append(_link(name, mass, _SHAPES[name], _COLOURS.get(name, _ARM_COLOUR)))
    for i, jname in enumerate(JOINT_NAMES):
        a_prev = DH_A[i - 1] if i else 0.0
        alpha_prev = DH_ALPHA[i - 1] if i else 0.0
        xyz = (a_prev, -math.sin(alpha_prev) * DH_D[i], math.cos(alpha_prev) * DH_D[i])
        limit = (f'<limit lower="{-JOINT_LIMIT!r}" upper="{JOINT_LIMIT!r}" effort="{float(JOINT_TORQUE_LIMIT[i])!r}" '
                 f'velocity="{JOINT_SPEED_LIMIT!r}"/>')
        parts.append(_joint(jname, "revolute", links[i], links[i + 1], xyz, (alpha_prev, 0, 0), limit=limit))
    # tool0 = the last DH frame (a6 = alpha6 = 0), i.e. the wrist 3 link frame itself
    parts.append(_frame_link("tool0"))
    parts.append(_joint("wrist_3_tool0", "fixed", "wrist_3_link", "tool0"))
    parts.append(_link("gripper_base", 0.9, [_Box((0.05, 0.11, 0.06), (0, 0, 0.06)), _Cyl(0.038, 0.03, (0, 0, 0.015))],
                       _GRIPPER_COLOUR))
    parts.append(_joint("tool0_gripper", "fixed", "tool0", "gripper_base"))
    finger_len = FINGER_TIP - 0.09
    for side, sign in (("left", 1.0), ("right", -1.0)):
        name = f"finger_{side}"
        # at joint value 0 the inner faces touch; opening moves each finger out by the joint value
        box = _Box((0.02, 0.012, finger_len), (0, sign * 0.006, 0.09 + finger_len / 2))
        parts.append(_link(name, 0.05, [box], _GRIPPER_COLOUR))
        limit = f'<limit lower="0" upper="{GRIPPER_STROKE!r}" effort="100" velocity="0.15"/>'
        parts.append(_joint(f"{name}_joint", "prismatic", "gripper_base", name, axis=(0, sign, 0), limit=limit))
    parts.append(_frame_link("tcp"))
    parts.append(_joint("tool0_tcp", "fixed", "tool0", "tcp", xyz=(0, 0, tcp_offset)))
    parts.append("</robot>")
    return "\n".join(parts)


def write_urdf(tcp_offset: float = DEFAULT_TCP_OFFSET, folder: Path | None = None) -> Path:
    """Write the URDF to a file (PyBullet loads from files); same text, same file name."""
    folder = Path(folder) if folder is not None else Path(tempfile.gettempdir()) / "dsbench-ur5e"
    folder.mkdir(parents=True, exist_ok=True)
    text = urdf(tcp_offset)
    path = folder / f"ur5e_tcp{tcp_offset:.6f}.urdf"
    if not path.is_file() or path.read_text() != text:
        atomic_write_text(path, text)  # concurrent writers each use their own temporary file
    return path


def inverse_kinematics(target: np.ndarray, q_seed, tcp_offset: float = 0.0, *, tol: float = 1e-10,
                       max_iter: int = 200) -> np.ndarray:
    """Joint angles putting the TCP at the 4x4 ``target``, by Newton steps from ``q_seed``.

    Steps are capped at 0.2 rad so it stays on the seed's branch (shoulder, elbow, wrist
    configuration), and each angle is returned within pi of its seed. Raises ValueError when it
    does not converge (target out of reach or at a singularity).
    """
    seed = np.array(q_seed, dtype=float)
    q = seed.copy()
    for _ in range(max_iter):
        jac, tcp = jacobian(q, tcp_offset)
        err = np.concatenate([target[:3, 3] - tcp[:3, 3], matrix_to_rotvec(target[:3, :3] @ tcp[:3, :3].T)])
        if np.linalg.norm(err) < tol:
            return seed + (q - seed + np.pi) % (2 * np.pi) - np.pi
        step = np.linalg.lstsq(jac, err, rcond=None)[0]
        q = q + step * min(1.0, 0.2 / np.max(np.abs(step)))
    raise ValueError(f"inverse kinematics did not converge (error {np.linalg.norm(err):.3g})")

