"""The simulated cell of the paper (Figure 4): a UR5 on a table, a suction gripper, task objects.

PyBullet in DIRECT mode, fixed time step (240 Hz by default), deterministic: the state right
after construction is snapshotted and every `reset` restores it before placing the objects,
so the same placements give the same trajectories bit for bit.

Nothing teleports: objects are placed only in `reset`; afterwards they move by contact,
gravity or the suction constraint. The world knows nothing about skills or tasks' rewards;
`ocm_skills.sim_arm.SimArm` drives it through the arm interface.
"""

import time

import numpy as np
import pybullet as pb

from ocm_core import cell
from ocm_core.frames import KINECT_POSITION_IN_BASE
from ocm_core.transforms import wxyz_to_xyzw, xyzw_to_wxyz
from ocm_sim import ur5_description as ur5
from ocm_sim.gripper import SuctionGripper, SuctionParams
from ocm_sim.objects import create_body, geometry_from_spec, ObjectGeometry

TIME_STEP = 1.0 / 240.0
GRAVITY = 9.81
TABLE_SIZE = (1.6, 1.4)  # x, y extent of the table top (m)
TABLE_CENTRE_XY = (0.35, 0.0)  # the robot stands near the back edge, objects in front
TABLE_THICKNESS = 0.04
TABLE_HEIGHT = 0.75  # floor is at z = -TABLE_HEIGHT
# Camera optical centre (m): one definition, in the frames of the model.
KINECT_MOUNT_POSITION = KINECT_POSITION_IN_BASE
PARK_XY = (20.0, 20.0)  # hidden shelf for objects a task does not place
PARK_Z = -10.0


#: A pause of this many wall seconds without stepping restarts real-time pacing.
PACE_RESTART_S = 0.25


class World:
    """UR5 + suction gripper + table + objects in one PyBullet DIRECT client.

    `objects` are `ObjectGeometry`s or task `ObjectSpec`s, or pass `task` (its objects and
    distractors, in scene order).
    """

    def __init__(self, task=None, objects=None, *, time_step: float = TIME_STEP,
                 solver_iterations: int = 50, suction: SuctionParams | None = None,
                 home_configuration=None, home_ee_position=None, ee_down_quaternion=None):
        if objects is None:
            objects = [] if task is None else list(task.all_objects)
        self.task = task
        geoms = [o if isinstance(o, ObjectGeometry) else geometry_from_spec(o) for o in objects]
        self.object_ids: tuple[str, ...] = tuple(g.object_id for g in geoms)
        self.geometries: dict[str, ObjectGeometry] = {g.object_id: g for g in geoms}
        self.time_step = float(time_step)
        self.client = pb.connect(pb.DIRECT)
        c = self.client
        pb.setTimeStep(self.time_step, physicsClientId=c)
        pb.setGravity(0, 0, -GRAVITY, physicsClientId=c)
        pb.setPhysicsEngineParameter(numSolverIterations=solver_iterations,
                                     deterministicOverlappingPairs=1, physicsClientId=c)
        self._build_table()
        self.robot = pb.loadURDF(ur5.urdf_path(), [0, 0, 0], [0, 0, 0, 1], useFixedBase=True,
                                 flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
        self.arm_joints = ur5.arm_joint_indices(c, self.robot)
        self.tcp_link = ur5.link_index(c, self.robot, ur5.TCP_LINK)
        self.cup_link = ur5.link_index(c, self.robot, ur5.CUP_LINK)
        self.tool0_link = ur5.link_index(c, self.robot, ur5.TOOL0_LINK)
        for j in range(pb.getNumJoints(self.robot, physicsClientId=c)):
            # No joint damping beyond the URDF's; the motors do the work.
            pb.changeDynamics(self.robot, j, linearDamping=0.0, angularDamping=0.0,
                              physicsClientId=c)
        self.gripper = SuctionGripper(self, suction or SuctionParams())
        self.home_configuration = self._home_configuration(
            home_configuration, home_ee_position, ee_down_quaternion)
        self._reset_arm(self.home_configuration)
        # Objects are built once, parked on a hidden shelf far from the cell until `reset`
        # places them (no mass or body changes later: keeps resets bit-identical).
        shelf = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[5, 5, 0.05],
                                        physicsClientId=c)
        pb.createMultiBody(0, shelf, -1, [PARK_XY[0], PARK_XY[1], PARK_Z - 0.05],
                           physicsClientId=c)
        self.bodies: dict[str, int] = {}
        self._park: dict[str, list[float]] = {}
        for k, oid in enumerate(self.object_ids):
            g = self.geometries[oid]
            self._park[oid] = [PARK_XY[0] + 0.3 * (k % 8), PARK_XY[1] + 0.3 * (k // 8),
                               PARK_Z + g.half_height]
            self.bodies[oid] = create_body(pb, c, g, self._park[oid], [0, 0, 0, 1])
        self.body_to_id = {b: oid for oid, b in self.bodies.items()}
        self._initial_state = pb.saveState(physicsClientId=c)
        self.sim_time = 0.0
        self.step_count = 0
        #: Pace physics to the wall clock: 1.0 = real time, 0.0 = as fast as the CPU allows
        #: (the default: training and tests). Watching a run, or holding the arm long
        #: enough for a person or a test to act during a skill, wants real time.
        self.real_time_factor = 0.0
        self._pace_anchor: tuple[float, float] | None = None  # (wall, sim) when pacing began
        self._placed = False

    # --- construction ---------------------------------------------------------------------
    def _build_table(self) -> None:
        c = self.client
        sx, sy = TABLE_SIZE
        cx, cy = TABLE_CENTRE_XY
        half = [sx / 2, sy / 2, TABLE_THICKNESS / 2]
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half,
                                   rgbaColor=[0.78, 0.66, 0.5, 1], physicsClientId=c)
        self.table = pb.createMultiBody(0, col, vis, [cx, cy, -TABLE_THICKNESS / 2],
                                        physicsClientId=c)
        pb.changeDynamics(self.table, -1, lateralFriction=0.7, physicsClientId=c)
        # Visual-only legs, floor and Kinect2 mount (the camera of Figure 4).
        leg_half = [0.03, 0.03, (TABLE_HEIGHT - TABLE_THICKNESS) / 2]
        leg_vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=leg_half,
                                       rgbaColor=[0.35, 0.3, 0.25, 1], physicsClientId=c)
        for dx in (-1, 1):
            for dy in (-1, 1):
                pos = [cx + dx * (sx / 2 - 0.06), cy + dy * (sy / 2 - 0.06),
                       -TABLE_THICKNESS - leg_half[2]]
                pb.createMultiBody(0, -1, leg_vis, pos, physicsClientId=c)
        floor_vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[3, 3, 0.005],
                                         rgbaColor=[0.5, 0.5, 0.52, 1], physicsClientId=c)
        pb.createMultiBody(0, -1, floor_vis, [cx, cy, -TABLE_HEIGHT - 0.005], physicsClientId=c)
        # Kinect2 on a boom from a pole at the side of the table, looking straight down.
        kx, ky, kz = KINECT_MOUNT_POSITION
        dark = [0.2, 0.2, 0.22, 1]
        pole_y = cy + sy / 2 - 0.04
        pole_h = kz + 0.08 + TABLE_HEIGHT
        pole_vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[0.02, 0.02, pole_h / 2],
                                        rgbaColor=dark, physicsClientId=c)
        pb.createMultiBody(0, -1, pole_vis, [kx, pole_y, -TABLE_HEIGHT + pole_h / 2],
                           physicsClientId=c)
        boom_vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[0.015, (pole_y - ky) / 2, 0.015],
                                        rgbaColor=dark, physicsClientId=c)
        pb.createMultiBody(0, -1, boom_vis, [kx, (pole_y + ky) / 2, kz + 0.065],
                           physicsClientId=c)
        kin_vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[0.033, 0.125, 0.033],
                                       rgbaColor=[0.05, 0.05, 0.05, 1], physicsClientId=c)
        pb.createMultiBody(0, -1, kin_vis, [kx, ky, kz + 0.033], physicsClientId=c)

    def _home_configuration(self, q_home, home_ee_position, ee_down_quaternion) -> np.ndarray:
        """Joint configuration whose FK is `HOME_EE_POSITION` (contract: within 1 cm)."""
        if q_home is not None:
            return np.asarray(q_home, dtype=float)
        if home_ee_position is None or ee_down_quaternion is None:
            home_ee_position = cell.HOME_EE_POSITION if home_ee_position is None \
                else home_ee_position
            ee_down_quaternion = cell.EE_DOWN_QUATERNION if ee_down_quaternion is None \
                else ee_down_quaternion
        target = np.asarray(home_ee_position, dtype=float)
        q = ur5.REFERENCE_CONFIGURATION.copy()
        best, best_err = q, np.inf
        for _ in range(20):
            self._reset_arm(q)
            if best_err == np.inf:  # first pass: null-space IK keeps the elbow-up branch
                sol = pb.calculateInverseKinematics(
                    self.robot, self.tcp_link, target.tolist(),
                    wxyz_to_xyzw(ee_down_quaternion),
                    lowerLimits=ur5.JOINT_LOWER_LIMITS.tolist(),
                    upperLimits=ur5.JOINT_UPPER_LIMITS.tolist(),
                    jointRanges=(ur5.JOINT_UPPER_LIMITS - ur5.JOINT_LOWER_LIMITS).tolist(),
                    restPoses=ur5.REFERENCE_CONFIGURATION.tolist(), maxNumIterations=200,
                    residualThreshold=1e-7, physicsClientId=self.client)
            else:  # then plain DLS from there converges to < 0.1 mm
                sol = pb.calculateInverseKinematics(
                    self.robot, self.tcp_link, target.tolist(),
                    wxyz_to_xyzw(ee_down_quaternion), maxNumIterations=100,
                    residualThreshold=1e-7, physicsClientId=self.client)
            q = np.asarray(sol[:6])
            self._reset_arm(q)
            err = float(np.linalg.norm(self.tcp_pose()[0] - target))
            if err < best_err:
                best, best_err = q.copy(), err
            if err < 1e-4:
                break
        if best_err > 0.01:
            raise RuntimeError(f'home pose unreachable (residual {best_err:.3f} m)')
        return best

    def _reset_arm(self, q) -> None:
        for j, qi in zip(self.arm_joints, q):
            pb.resetJointState(self.robot, j, float(qi), 0.0, physicsClientId=self.client)
        pb.setJointMotorControlArray(self.robot, self.arm_joints, pb.POSITION_CONTROL,
                                     targetPositions=[float(v) for v in q],
                                     forces=ur5.JOINT_EFFORT_LIMITS.tolist(),
                                     physicsClientId=self.client)

    # --- episode --------------------------------------------------------------------------
    def reset(self, poses: dict | None = None, *, scene=None, seed: int | None = None,
              settle_time: float = 0.1):
        """Restore the initial state, place objects, arm home, vacuum off, let it settle.

        `poses` maps object id -> (position, quaternion wxyz); or pass a `Scene` (e.g. from
        `task.sample_initial_scene`); or a `seed`: the task's sampler with
        `np.random.default_rng(seed)` (= gymnasium's `np_random` of that seed). Objects not
        given stay parked out of the cell. Returns the placed scene (None for `poses`).
        """
        if seed is not None and scene is None and poses is None:
            if self.task is None:
                raise ValueError('reset(seed=...) needs a World built from a task')
            scene = self.task.sample_initial_scene(np.random.default_rng(seed))
        if scene is not None:
            poses = {oid: (scene.positions[i], scene.quaternions[i])
                     for i, oid in enumerate(scene.object_ids)}
        poses = poses or {}
        self.gripper.release()
        self.gripper.reset()
        # Purge contact manifolds (with their warm-start impulses) of the last episode:
        # move every object far apart into empty space and run collision detection once,
        # which destroys the pairs. restoreState alone keeps them, and a reset would then
        # depend on the previous episode.
        for k, body in enumerate(self.bodies.values()):
            pb.resetBasePositionAndOrientation(body, [-50.0 - 5.0 * k, -50.0, 50.0],
                                               [0, 0, 0, 1], physicsClientId=self.client)
        pb.performCollisionDetection(physicsClientId=self.client)
        pb.restoreState(self._initial_state, physicsClientId=self.client)
        self._reset_arm(self.home_configuration)
        for oid, body in self.bodies.items():
            if oid in poses:
                pos, quat = poses[oid]
                pos, quat = [float(v) for v in pos], wxyz_to_xyzw(quat)
            else:
                pos, quat = self._park[oid], [0, 0, 0, 1]
            pb.resetBasePositionAndOrientation(body, pos, quat, physicsClientId=self.client)
            pb.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
        self.sim_time = 0.0
        self.step_count = 0
        self._placed = True
        self.step(int(round(settle_time / self.time_step)))
        self.sim_time = 0.0
        self.step_count = 0
        return scene

    def step(self, n: int = 1) -> None:
        """Advance physics by `n` fixed steps (suction update after each), paced to the wall
        clock when `real_time_factor` > 0."""
        for _ in range(int(n)):
            pb.stepSimulation(physicsClientId=self.client)
            self.gripper.update()
            self.step_count += 1
            if self.real_time_factor > 0.0:
                self._pace(self.step_count * self.time_step)
        self.sim_time = self.step_count * self.time_step

    def _pace(self, sim_time: float) -> None:
        """Sleep until the wall clock has caught up with the simulated time.

        Pacing restarts after a pause without stepping (between skills) or a reset, so
        that an idle second is not spent afterwards as a burst of unpaced physics.
        """
        now = time.monotonic()
        anchor = self._pace_anchor
        if anchor is None or (now - anchor[0]) - (sim_time - anchor[1]) \
                / self.real_time_factor > PACE_RESTART_S:
            self._pace_anchor = anchor = (now, sim_time - self.time_step)
        ahead = (sim_time - anchor[1]) / self.real_time_factor - (now - anchor[0])
        if ahead > 0.0:
            time.sleep(ahead)

    def close(self) -> None:
        """Disconnect the PyBullet client."""
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None

    def __del__(self):  # noqa: D105
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    # --- arm ------------------------------------------------------------------------------
    def joint_positions(self) -> np.ndarray:
        """Arm joint angles (rad)."""
        st = pb.getJointStates(self.robot, self.arm_joints, physicsClientId=self.client)
        return np.array([s[0] for s in st])

    def joint_velocities(self) -> np.ndarray:
        """Arm joint velocities (rad/s)."""
        st = pb.getJointStates(self.robot, self.arm_joints, physicsClientId=self.client)
        return np.array([s[1] for s in st])

    def set_joint_targets(self, q, qd=None, position_gain: float = 0.3) -> None:
        """Position-control targets for the arm motors (torque-limited by the URDF efforts)."""
        qd = np.zeros(6) if qd is None else qd
        pb.setJointMotorControlArray(
            self.robot, self.arm_joints, pb.POSITION_CONTROL,
            targetPositions=[float(v) for v in q], targetVelocities=[float(v) for v in qd],
            forces=ur5.JOINT_EFFORT_LIMITS.tolist(), positionGains=[position_gain] * 6,
            velocityGains=[1.0] * 6, physicsClientId=self.client)

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Ground-truth suction-cup tip pose: position, quaternion (w, x, y, z)."""
        st = pb.getLinkState(self.robot, self.tcp_link, computeForwardKinematics=True,
                             physicsClientId=self.client)
        return np.array(st[4]), xyzw_to_wxyz(st[5])

    # --- objects --------------------------------------------------------------------------
    def body_pose(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """Pose of a body: position, quaternion (w, x, y, z)."""
        pos, quat = pb.getBasePositionAndOrientation(body, physicsClientId=self.client)
        return np.array(pos), xyzw_to_wxyz(quat)

    def object_pose(self, object_id: str) -> tuple[np.ndarray, np.ndarray]:
        """Ground-truth pose of one object: position, quaternion (w, x, y, z)."""
        return self.body_pose(self.bodies[object_id])

    def object_poses(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Ground-truth poses of all objects, in task order."""
        return {oid: self.object_pose(oid) for oid in self.object_ids}

    def object_speed(self, object_id: str) -> float:
        """Linear speed of an object (m/s)."""
        v, _ = pb.getBaseVelocity(self.bodies[object_id], physicsClientId=self.client)
        return float(np.linalg.norm(v))

    def in_contact(self, a: str, b: str) -> bool:
        """True when objects `a` and `b` touch."""
        return len(pb.getContactPoints(self.bodies[a], self.bodies[b],
                                       physicsClientId=self.client)) > 0

    @property
    def held_object_id(self) -> str | None:
        """Id of the object on the suction cup, or None."""
        return self.gripper.held_object_id

    @property
    def suction_on(self) -> bool:
        """True while the vacuum is switched on."""
        return bool(self.gripper.vacuum)

    def break_grasp(self) -> None:
        """Fault injection: the vacuum hose leaks, the constraint is gone (object falls)."""
        if self.gripper.held_body is not None:
            self.gripper.release()
            self.gripper.dropped = True
