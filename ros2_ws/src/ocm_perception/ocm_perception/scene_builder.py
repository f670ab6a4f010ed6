"""Ground-truth poses -> `ocm_core.scene.Scene`, with optional Gaussian pose noise.

Stands in for the Kinect2 pose estimation of the paper: the simulator (or a real detector)
gives object and end-effector poses; this module orders them like the task, fills sizes
and holes from the task and perturbs positions (and yaw) with its own random generator, so
noise never consumes the environment's `np_random`.
"""

import numpy as np

from ocm_core.scene import Scene


class SceneBuilder:
    """Builds Scenes for one task; `position_noise_std` (m) and `yaw_noise_std` (rad)."""

    def __init__(self, task, *, position_noise_std: float = 0.0, yaw_noise_std: float = 0.0,
                 seed: int | None = None):
        self.task = task
        self.position_noise_std = float(position_noise_std)
        self.yaw_noise_std = float(yaw_noise_std)
        self.rng = np.random.default_rng(seed)

    def seed(self, seed: int | None) -> None:
        """Re-seed the noise generator (e.g. from the episode seed)."""
        self.rng = np.random.default_rng(seed)

    def build(self, object_poses: dict, ee_pose, gripper_closed: bool,
              held_id: str | None) -> Scene:
        """Scene from `{id: (position, quaternion wxyz)}`, the EE pose and gripper state.

        The EE and the held object get no noise: the robot knows its own TCP, and the held
        object is known to hang below it.
        """
        ids = self.task.object_ids
        pos = np.array([object_poses[i][0] for i in ids], dtype=np.float64)
        quat = np.array([object_poses[i][1] for i in ids], dtype=np.float64)
        held = None if held_id is None else ids.index(held_id)
        if self.position_noise_std > 0.0 or self.yaw_noise_std > 0.0:
            noisy = np.ones(len(ids), dtype=bool)
            if held is not None:
                noisy[held] = False
            pos[noisy] += self.rng.normal(0.0, self.position_noise_std, (int(noisy.sum()), 3))
            if self.yaw_noise_std > 0.0:
                yaw = self.rng.normal(0.0, self.yaw_noise_std, int(noisy.sum()))
                dq = np.column_stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw),
                                      np.sin(yaw / 2)])
                quat[noisy] = _quat_mul(dq, quat[noisy])
        quat /= np.linalg.norm(quat, axis=1, keepdims=True)
        ee_pos, ee_quat = ee_pose
        return self.task.make_scene(pos, quat, np.asarray(ee_pos, dtype=np.float64),
                                    np.asarray(ee_quat, dtype=np.float64),
                                    bool(gripper_closed), held)


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise Hamilton product of (M, 4) wxyz quaternions."""
    w1, x1, y1, z1 = a.T
    w2, x2, y2, z2 = b.T
    return np.column_stack([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])


def scene_from_world(world, task, builder: SceneBuilder | None = None) -> Scene:
    """Scene of an `ocm_sim.world.World` (ground truth, or noisy through `builder`)."""
    builder = builder or SceneBuilder(task)
    return builder.build(world.object_poses(), world.tcp_pose(), world.gripper.vacuum,
                         world.held_object_id)
