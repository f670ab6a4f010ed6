"""The simulated cell: real UR5 description, home pose, objects, suction, camera, determinism."""

import math

import numpy as np
import pybullet as pb
import pytest

from ocm_core import cell
from ocm_core.task import load_task
from ocm_core.transforms import quat_to_matrix_wxyz, wxyz_to_xyzw
from ocm_sim import ur5_description as ur5
from ocm_sim.camera import KINECT2_COLOR, overhead_kinect
from ocm_sim.world import World


def test_urdf_is_the_ros_industrial_ur5():
    text = ur5.source_urdf_path().read_text()
    assert 'ur5' in text and 'package://example-robot-data' in text
    rewritten = ur5.urdf_text()
    assert 'package://' not in rewritten
    assert str(ur5.example_robot_data_dir()) in rewritten
    # Official UR5 DH lengths appear unchanged in the kinematic chain.
    for length in ('0.089159', '0.425', '0.39225', '0.09465', '0.0823'):
        assert length in rewritten


def test_world_kinematics_and_home(cell_b):
    w = cell_b.world
    names = [pb.getJointInfo(w.robot, j, physicsClientId=w.client)[1].decode()
             for j in w.arm_joints]
    assert tuple(names) == ur5.ARM_JOINT_NAMES
    # Robot base at the world origin, on the table top z = TABLE_Z.
    assert np.allclose(pb.getBasePositionAndOrientation(w.robot, physicsClientId=w.client)[0],
                       0.0)
    cell_b.reset(0)
    pos, quat = w.tcp_pose()
    assert np.linalg.norm(pos - np.array(cell.HOME_EE_POSITION)) < 0.01
    assert abs(np.dot(quat, cell.EE_DOWN_QUATERNION)) > 0.999
    # TCP = cup lip, 10 cm beyond tool0 along the tool axis.
    t0 = np.array(pb.getLinkState(w.robot, w.tool0_link, computeForwardKinematics=True,
                                  physicsClientId=w.client)[4])
    assert math.isclose(np.linalg.norm(pos - t0), ur5.TOOL0_TO_TCP, abs_tol=1e-6)
    assert pos[2] < t0[2]  # pointing down


def test_objects_match_the_task_files(cell_c):
    cell_c.reset(3)
    w = cell_c.world
    for spec in cell_c.task.all_objects:
        body = w.bodies[spec.id]
        lo, hi = (np.array(v) for v in pb.getAABB(body, physicsClientId=w.client))
        ext = hi - lo
        assert ext[2] == pytest.approx(spec.height, abs=2e-3)
        assert ext[0] == pytest.approx(2 * spec.half_extent_xy, abs=2e-3)
        assert pb.getDynamicsInfo(body, -1, physicsClientId=w.client)[0] == \
            pytest.approx(spec.mass)
        # Resting on the table where the sampler put them.
        assert lo[2] == pytest.approx(cell.TABLE_Z, abs=2e-3)


def test_holed_cube_has_a_through_hole(cell_c):
    scene = cell_c.reset(1)
    w = cell_c.world
    i = scene.index('red_holed_cube')
    x, y, _ = scene.positions[i]
    # A ray down the hole axis reaches the table; one through a wall hits the cube.
    hit = pb.rayTest([x, y, 0.2], [x, y, -0.01], physicsClientId=w.client)[0]
    assert hit[0] == w.table
    wall = x + 0.5 * (0.05 + 0.036) / 2
    hit = pb.rayTest([wall, y, 0.2], [wall, y, -0.01], physicsClientId=w.client)[0]
    assert hit[0] == w.bodies['red_holed_cube']


def test_suction_needs_top_face_contact(cell_b):
    cell_b.reset(0)
    w = cell_b.world
    w.gripper.set_vacuum(True)  # at home, touching nothing
    w.step(24)
    assert w.held_object_id is None
    w.gripper.set_vacuum(False)


def test_the_suction_gripper_is_its_own_module(cell_b):
    from ocm_sim.gripper import _matrix_to_xyzw, SuctionGripper, SuctionParams

    assert isinstance(cell_b.world.gripper, SuctionGripper)
    assert isinstance(cell_b.world.gripper.params, SuctionParams)
    # The hold constraint's orientation: rotation matrix -> (x, y, z, w), all branches.
    rng = np.random.default_rng(0)
    quats = [*rng.normal(size=(50, 4)), [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    for q in quats:
        q = np.asarray(q, float) / np.linalg.norm(q)  # (w, x, y, z)
        back = np.asarray(_matrix_to_xyzw(quat_to_matrix_wxyz(q)))
        assert abs(float(np.dot(back, wxyz_to_xyzw(q)))) == pytest.approx(1.0, abs=1e-9)


def test_kinect_camera_intrinsics_and_depth(cell_b):
    cell_b.reset(0)
    assert (KINECT2_COLOR.width, KINECT2_COLOR.height) == (1920, 1080)
    fov = KINECT2_COLOR.fov_deg
    assert 80 < fov[0] < 88 and 50 < fov[1] < 56
    cam = overhead_kinect(scale=0.1)
    img = cam.render(cell_b.world.client)
    assert img.rgb.shape == (108, 192, 3) and img.rgb.dtype == np.uint8
    assert img.depth.shape == (108, 192)
    # Straight down at the table centre: depth ~ camera height.
    centre = float(np.median(img.depth[50:58, 92:100]))
    assert centre == pytest.approx(cam.eye[2] - cell.TABLE_Z, abs=0.06)


def _run_sequence(world_seed_pairs):
    from ocm_perception.scene_builder import scene_from_world
    from ocm_skills.ik import IKSolver
    from ocm_skills.sim_arm import SimArm
    from ocm_skills.skills import SkillExecutor

    task = load_task('b')
    out = []
    w = World(task)
    ex = SkillExecutor(SimArm(w), IKSolver())
    for seed in world_seed_pairs:
        w.reset(scene=task.sample_initial_scene(np.random.default_rng(seed)))
        for skill, oid in (('pick', 'yellow_cube'), ('place', 'red_cube')):
            ex.execute(skill, oid, scene_from_world(w, task))
        out.append(np.array([np.concatenate(p) for p in w.object_poses().values()]))
    w.close()
    ex.ik.close()
    return out


def test_determinism_same_seed_same_poses():
    a = _run_sequence([4, 5, 4])
    b = _run_sequence([4])
    assert np.array_equal(a[0], a[2])  # reset restores the state exactly
    assert np.array_equal(a[0], b[0])  # a fresh world gives the same bits
    assert not np.allclose(a[0], a[1])


def test_reset_with_seed_uses_the_task_sampler(cell_b):
    from ocm_learner.envs import ManipulationEnv

    placed = cell_b.world.reset(seed=9)
    obs, _ = ManipulationEnv('b').reset(seed=9)
    assert np.allclose(placed.positions.reshape(-1), np.concatenate(
        [obs[7 * i:7 * i + 3] for i in range(placed.n_objects)]), atol=1e-6)
    for i, oid in enumerate(placed.object_ids):
        assert np.allclose(cell_b.pos(oid), placed.positions[i], atol=1e-3)


def test_real_time_pacing_holds_physics_to_the_wall_clock():
    """real_time_factor 1: half a simulated second takes at least half a wall second, and
    a pause between skills is not spent afterwards as a burst of unpaced steps."""
    import time

    from ocm_core.task import load_task
    from ocm_sim.world import World

    world = World(load_task('b'))
    try:
        steps = int(round(0.5 / world.time_step))
        world.real_time_factor = 1.0
        for _ in range(2):  # the second round comes after an idle pause
            start = time.monotonic()
            world.step(steps)
            assert time.monotonic() - start >= 0.5 - world.time_step
            time.sleep(0.6)
        world.real_time_factor = 2.0
        start = time.monotonic()
        world.step(steps)
        assert time.monotonic() - start >= 0.25 - world.time_step
    finally:
        world.close()
