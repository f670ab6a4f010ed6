"""The real UR5 description (example-robot-data) with a pneumatic suction gripper on tool0.

The URDF is ros-industrial's `ur5_robot.urdf` as shipped in the `example-robot-data`
wheel. Its `package://example-robot-data/...` mesh paths are rewritten to the installed
folder and two links are appended on `tool0`:

- `suction_cup`: the gripper body (aluminium cylinder) with a rubber cup at its end;
- `tcp`: a frameless link at the cup's lip, the end-effector point of the contract.

No kinematics is changed: the arm is exactly the ros-industrial UR5.
"""

import hashlib
import os
from pathlib import Path
import sys
import tempfile

import numpy as np

ARM_JOINT_NAMES = (
    'shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint',
    'wrist_1_joint', 'wrist_2_joint', 'wrist_3_joint',
)
TOOL0_LINK = 'tool0'
CUP_LINK = 'suction_cup'
TCP_LINK = 'tcp'

# Velocity limits of the UR5 (rad/s), as in the URDF <limit velocity=...>.
JOINT_VELOCITY_LIMITS = np.array([3.15, 3.15, 3.15, 3.2, 3.2, 3.2])
JOINT_EFFORT_LIMITS = np.array([150.0, 150.0, 150.0, 28.0, 28.0, 28.0])
JOINT_LOWER_LIMITS = np.array([-2 * np.pi, -2 * np.pi, -np.pi, -2 * np.pi, -2 * np.pi, -2 * np.pi])
JOINT_UPPER_LIMITS = -JOINT_LOWER_LIMITS

# Suction gripper geometry (metres): body then cup, along tool0's +z axis.
GRIPPER_BODY_LENGTH = 0.080
GRIPPER_BODY_RADIUS = 0.022
CUP_LENGTH = 0.020
CUP_RADIUS = 0.012
TOOL0_TO_TCP = GRIPPER_BODY_LENGTH + CUP_LENGTH

# Elbow-up, tool-down reference configuration: seeds IK and biases the redundancy.
REFERENCE_CONFIGURATION = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])

_GRIPPER_XML = f"""
  <!-- pneumatic suction gripper (ocm_sim) -->
  <link name="{CUP_LINK}">
    <visual>
      <origin xyz="0 0 {GRIPPER_BODY_LENGTH / 2}" rpy="0 0 0"/>
      <geometry><cylinder radius="{GRIPPER_BODY_RADIUS}" length="{GRIPPER_BODY_LENGTH}"/>
      </geometry>
      <material name="gripper_grey"><color rgba="0.55 0.57 0.6 1"/></material>
    </visual>
    <visual>
      <origin xyz="0 0 {GRIPPER_BODY_LENGTH + CUP_LENGTH / 2}" rpy="0 0 0"/>
      <geometry><cylinder radius="{CUP_RADIUS}" length="{CUP_LENGTH}"/></geometry>
      <material name="cup_black"><color rgba="0.08 0.08 0.08 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 {GRIPPER_BODY_LENGTH / 2}" rpy="0 0 0"/>
      <geometry><cylinder radius="{GRIPPER_BODY_RADIUS}" length="{GRIPPER_BODY_LENGTH}"/>
      </geometry>
    </collision>
    <collision>
      <origin xyz="0 0 {GRIPPER_BODY_LENGTH + CUP_LENGTH / 2}" rpy="0 0 0"/>
      <geometry><cylinder radius="{CUP_RADIUS}" length="{CUP_LENGTH}"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 {GRIPPER_BODY_LENGTH / 2}" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.0002" ixy="0" ixz="0" iyy="0.0002" iyz="0" izz="0.0001"/>
    </inertial>
  </link>
  <joint name="tool0-{CUP_LINK}_fixed_joint" type="fixed">
    <parent link="{TOOL0_LINK}"/>
    <child link="{CUP_LINK}"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="{TCP_LINK}">
    <inertial>
      <mass value="0.001"/>
      <inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/>
    </inertial>
  </link>
  <joint name="{CUP_LINK}-{TCP_LINK}_fixed_joint" type="fixed">
    <parent link="{CUP_LINK}"/>
    <child link="{TCP_LINK}"/>
    <origin xyz="0 0 {TOOL0_TO_TCP}" rpy="0 0 0"/>
  </joint>
"""


def example_robot_data_dir() -> Path:
    """Folder of the `example-robot-data` share directory (cmeel prefix of this interpreter)."""
    import sysconfig

    roots = [Path(sysconfig.get_paths()['purelib']), Path(sys.prefix) / 'lib'
             / f'python{sys.version_info.major}.{sys.version_info.minor}' / 'site-packages']
    for root in roots:
        cand = root / 'cmeel.prefix' / 'share' / 'example-robot-data'
        if (cand / 'robots' / 'ur_description' / 'urdf' / 'ur5_robot.urdf').is_file():
            return cand
    raise FileNotFoundError('example-robot-data (ur5_robot.urdf) not found; '
                            'pip install example-robot-data')


def source_urdf_path() -> Path:
    """Path of the unmodified ros-industrial UR5 URDF."""
    return example_robot_data_dir() / 'robots' / 'ur_description' / 'urdf' / 'ur5_robot.urdf'


def urdf_text(with_gripper: bool = True) -> str:
    """The UR5 URDF with absolute mesh paths and (optionally) the suction gripper."""
    root = example_robot_data_dir()
    text = source_urdf_path().read_text()
    text = text.replace('package://example-robot-data', str(root))
    if with_gripper:
        text = text.replace('</robot>', _GRIPPER_XML + '</robot>')
    return text


def urdf_path(with_gripper: bool = True) -> str:
    """Write (once, content-addressed) the rewritten URDF to a temp file and return its path.

    Content addressing keeps concurrent processes safe: same content, same file name, and the
    file is moved into place atomically.
    """
    text = urdf_text(with_gripper)
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    folder = Path(tempfile.gettempdir()) / f'ocm_sim_{os.getuid()}'
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f'ur5_suction_{digest}.urdf'
    if not path.is_file():
        fd, tmp = tempfile.mkstemp(dir=folder, suffix='.urdf')
        with os.fdopen(fd, 'w') as fh:
            fh.write(text)
        os.replace(tmp, path)
    return str(path)


def link_index(client_id: int, body: int, name: str) -> int:
    """Index of the link called `name` (PyBullet numbers a link like its parent joint)."""
    import pybullet as pb

    for j in range(pb.getNumJoints(body, physicsClientId=client_id)):
        if pb.getJointInfo(body, j, physicsClientId=client_id)[12].decode() == name:
            return j
    raise KeyError(name)


def arm_joint_indices(client_id: int, body: int) -> list[int]:
    """PyBullet joint indices of the six arm joints, in `ARM_JOINT_NAMES` order."""
    import pybullet as pb

    by_name = {pb.getJointInfo(body, j, physicsClientId=client_id)[1].decode(): j
               for j in range(pb.getNumJoints(body, physicsClientId=client_id))}
    return [by_name[n] for n in ARM_JOINT_NAMES]
