"""The perception node's ROS-free core: ocm_perception.detections.SceneTracker."""
from __future__ import annotations

import numpy as np
import pytest

from ocm_core import cell
from ocm_core.frames import invert, kinect_in_base, pose_matrix, transform_poses
from ocm_core.task import load_task
from ocm_core.transforms import quat_to_matrix_wxyz
from ocm_perception.detections import (
    ArmReading,
    calibration_values,
    check_calibration,
    Detections,
    find_held,
    SceneTracker,
)

WORLD = 'world-1'


def random_quaternions(rng, n):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q * np.sign(q[:, :1])


def same_rotation(a, b, tol=1e-9):
    """Quaternions equal up to sign."""
    return min(np.abs(np.asarray(a) - b).max(), np.abs(np.asarray(a) + b).max()) < tol


def camera_detections(base_from_camera, scene, ids=None, stamp_s=1.0, episode=0,
                      commands_done=0, world_id=WORLD):
    """Detections that a camera at base_from_camera makes of a base-frame scene."""
    ids = list(scene.object_ids if ids is None else ids)
    rows = [scene.object_ids.index(i) for i in ids]
    p, q = transform_poses(invert(base_from_camera), scene.positions[rows],
                           scene.quaternions[rows])
    return Detections(stamp_s, world_id, episode, commands_done, tuple(ids), p, q)


def arm(scene, stamp_s=1.0, suction=False, seal=False, world_id=WORLD, commands_done=0):
    return ArmReading(stamp_s, world_id, 0, commands_done, scene.ee_position.copy(),
                      scene.ee_quaternion.copy(), suction, seal)


@pytest.fixture
def task():
    return load_task('b')


@pytest.fixture
def initial(task):
    return task.sample_initial_scene(np.random.default_rng(4))


def test_the_default_calibration_is_the_simulated_kinect():
    matrix, reason = check_calibration(calibration_values(kinect_in_base()))
    assert reason is None
    np.testing.assert_allclose(matrix, kinect_in_base(), atol=1e-12)


@pytest.mark.parametrize('values,phrase', [
    ([0.0] * 6, '7 numbers'),
    ([0, 0, 1, float('nan'), 0, 0, 0], 'finite'),
    ([0, 0, 1, 0.9, 0, 0, 0], 'has norm 0.9'),
    ([0, 0, 1, 0, 0, 0, 0], 'has norm 0'),
    ([50, 0, 1, 1, 0, 0, 0], 'from the base'),
])
def test_a_bad_calibration_is_refused_with_the_reason(values, phrase):
    matrix, reason = check_calibration(values)
    assert matrix is None and phrase in reason


def test_a_nearly_unit_calibration_quaternion_is_normalised():
    matrix, reason = check_calibration([0, 0, 1, 1.0005, 0, 0, 0])
    assert reason is None
    np.testing.assert_allclose(matrix[:3, :3], np.eye(3), atol=1e-12)


def test_random_poses_come_out_in_the_base_frame(task):
    """Against ocm_core.frames with a random calibration and random object poses."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        base_from_camera = pose_matrix(rng.uniform(-1, 1, 3), random_quaternions(rng, 1)[0])
        n = task.n_objects
        positions = rng.uniform(-0.5, 0.5, (n, 3))
        quaternions = random_quaternions(rng, n)
        camera_from_base = invert(base_from_camera)
        cam_p, cam_q = transform_poses(camera_from_base, positions, quaternions)
        tracker = SceneTracker(task, base_from_camera)
        tracker.add_detections(Detections(1.0, WORLD, 0, 0, task.object_ids, cam_p, cam_q), 0.0)
        tracker.add_arm(ArmReading(1.0, WORLD, 0, 0, np.array([0.3, 0.0, 0.4]),
                                   np.array(cell.EE_DOWN_QUATERNION), False, False), 0.0)
        out = tracker.poll(0.0)
        np.testing.assert_allclose(out.scene.positions, positions, atol=1e-9)
        for got, want in zip(out.scene.quaternions, quaternions):
            assert same_rotation(got, want)
            np.testing.assert_allclose(quat_to_matrix_wxyz(got), quat_to_matrix_wxyz(want),
                                       atol=1e-9)


def test_the_scene_equals_the_base_frame_scene_and_carries_the_episode(task, initial):
    tracker = SceneTracker(task, kinect_in_base())
    assert tracker.poll(0.0) is None and tracker.waiting_for() == 'no detections yet'
    tracker.add_detections(camera_detections(kinect_in_base(), initial, episode=3), 0.0)
    assert tracker.poll(0.0) is None and tracker.waiting_for() == 'no arm state yet'
    tracker.add_arm(arm(initial), 0.0)
    out = tracker.poll(0.0)
    assert (out.seq, out.world_id, out.episode, out.stale) == (1, WORLD, 3, False)
    assert out.missing_object_ids == ()
    assert out.scene.object_ids == task.object_ids
    np.testing.assert_allclose(out.scene.positions, initial.positions, atol=1e-9)
    np.testing.assert_allclose(out.scene.sizes, task.sizes)
    assert out.scene.held is None and not out.scene.gripper_closed
    out.scene.validate()


def test_a_scene_goes_out_on_changed_content_and_keep_alive_only(task, initial):
    tracker = SceneTracker(task, kinect_in_base(), keepalive_s=1.0, stale_after_s=10.0)
    tracker.add_arm(arm(initial), 0.0)
    tracker.add_detections(camera_detections(kinect_in_base(), initial), 0.0)
    first = tracker.poll(0.0)
    assert first.seq == 1
    # The same content again (a later stamp): nothing new until the keep-alive.
    tracker.add_detections(camera_detections(kinect_in_base(), initial, stamp_s=1.1), 0.1)
    assert tracker.poll(0.1) is None
    again = tracker.poll(1.05)
    assert again.seq == 2
    np.testing.assert_array_equal(again.scene.positions, first.scene.positions)
    moved = initial.copy()
    moved.positions[0, 0] += 0.01
    tracker.add_detections(camera_detections(kinect_in_base(), moved, stamp_s=1.2), 1.1)
    out = tracker.poll(1.1)
    assert out.seq == 3
    assert out.scene.positions[0, 0] == pytest.approx(moved.positions[0, 0], abs=1e-9)


def test_a_missing_object_keeps_its_last_pose_and_is_listed(task, initial):
    tracker = SceneTracker(task, kinect_in_base(), position_noise_std=0.005, seed=1)
    tracker.add_arm(arm(initial), 0.0)
    tracker.add_detections(camera_detections(kinect_in_base(), initial), 0.0)
    first = tracker.poll(0.0)
    moved = initial.copy()
    moved.positions += 0.02
    lost = task.object_ids[0]
    tracker.add_detections(camera_detections(kinect_in_base(), moved,
                                             ids=task.object_ids[1:], stamp_s=1.1), 0.1)
    out = tracker.poll(0.1)
    assert out.missing_object_ids == (lost,)
    # The last pose published for it, without new noise; the others moved.
    np.testing.assert_array_equal(out.scene.positions[0], first.scene.positions[0])
    assert np.all(np.abs(out.scene.positions[1:] - moved.positions[1:]) < 0.05)
    assert tracker.status(0.1)['missing'] == (lost,)
    tracker.add_detections(camera_detections(kinect_in_base(), moved, stamp_s=1.2), 0.2)
    assert tracker.poll(0.2).missing_object_ids == ()


def test_no_scene_until_every_object_was_seen_in_the_episode(task, initial):
    tracker = SceneTracker(task, kinect_in_base())
    tracker.add_arm(arm(initial), 0.0)
    tracker.add_detections(camera_detections(kinect_in_base(), initial,
                                             ids=task.object_ids[:1]), 0.0)
    assert tracker.poll(0.0) is None
    assert 'never detected' in tracker.waiting_for()
    tracker.add_detections(camera_detections(kinect_in_base(), initial), 0.1)
    assert tracker.poll(0.1) is not None
    # A new episode forgets the poses of the old one.
    tracker.add_detections(camera_detections(kinect_in_base(), initial, episode=1,
                                             ids=task.object_ids[:1]), 0.2)
    assert tracker.poll(0.2) is None


def test_the_object_under_the_cup_is_held_while_the_vacuum_seals(task, initial):
    held_id = task.object_ids[1]
    k = task.object_ids.index(held_id)
    lifted = initial.copy()
    lifted.ee_position = np.array([0.4, 0.1, 0.3])
    # As the abstract model has it: centre = ee - (0, 0, height / 2).
    lifted.positions[k] = lifted.ee_position - [0.0, 0.0, 0.5 * task.sizes[k, 2]]
    tracker = SceneTracker(task, kinect_in_base(), position_noise_std=0.01, seed=3)
    tracker.add_arm(arm(lifted, suction=True, seal=True), 0.0)
    tracker.add_detections(camera_detections(kinect_in_base(), lifted), 0.0)
    out = tracker.poll(0.0)
    assert out.scene.held == k and out.scene.gripper_closed
    # The held object gets no noise (it hangs on the known TCP); the others do.
    np.testing.assert_allclose(out.scene.positions[k], lifted.positions[k], atol=1e-9)
    assert np.abs(out.scene.positions[:k] - lifted.positions[:k]).max() > 1e-4
    out.scene.validate()
    # Suction on without a seal, or a seal with nothing under the cup: nothing held.
    tracker.add_arm(arm(lifted, suction=True, seal=False), 0.1)
    tracker.add_detections(camera_detections(kinect_in_base(), lifted, stamp_s=1.1), 0.1)
    out = tracker.poll(0.1)
    assert out.scene.held is None and out.scene.gripper_closed
    assert find_held(task.object_ids, initial.positions, initial.quaternions, task.sizes,
                     lifted.ee_position, lifted.ee_quaternion) is None


def test_a_held_object_the_camera_loses_stays_held_while_the_seal_holds(task, initial):
    k = 1
    lifted = initial.copy()
    lifted.ee_position = np.array([0.4, 0.1, 0.3])
    lifted.positions[k] = lifted.ee_position - [0.0, 0.0, 0.5 * task.sizes[k, 2]]
    tracker = SceneTracker(task, kinect_in_base())
    tracker.add_arm(arm(lifted, suction=True, seal=True), 0.0)
    tracker.add_detections(camera_detections(kinect_in_base(), lifted), 0.0)
    assert tracker.poll(0.0).scene.held == k
    moved = lifted.copy()
    moved.ee_position = lifted.ee_position + [0.1, 0.0, 0.0]
    others = [i for i in task.object_ids if i != task.object_ids[k]]
    tracker.add_arm(arm(moved, suction=True, seal=True), 0.1)
    tracker.add_detections(camera_detections(kinect_in_base(), moved, ids=others,
                                             stamp_s=1.1), 0.1)
    out = tracker.poll(0.1)
    assert out.scene.held == k and out.missing_object_ids == (task.object_ids[k],)


def test_the_noise_is_seeded_reproducibly_and_per_episode(task, initial):
    def run(seed, episode=0):
        tracker = SceneTracker(task, kinect_in_base(), position_noise_std=0.005,
                               yaw_noise_std=0.05, seed=seed)
        tracker.add_arm(arm(initial), 0.0)
        scenes = []
        for step in range(3):
            moved = initial.copy()
            moved.positions[:, 0] += 0.01 * step
            tracker.add_detections(camera_detections(kinect_in_base(), moved,
                                                     episode=episode, stamp_s=1 + step),
                                   0.1 * step)
            scenes.append(tracker.poll(0.1 * step).scene)
        return np.concatenate([np.hstack([s.positions, s.quaternions]) for s in scenes])

    a, b = run(7), run(7)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, run(8))
    assert not np.array_equal(a, run(7, episode=1))
    exact = np.hstack([initial.positions, initial.quaternions])
    assert 1e-4 < np.abs(a[:len(exact), :3] - exact[:, :3]).max() < 0.05


def test_staleness_in_sim_time_and_in_wall_time(task, initial):
    tracker = SceneTracker(task, kinect_in_base(), stale_after_s=0.5, keepalive_s=100.0)
    tracker.add_arm(arm(initial, stamp_s=10.0), 0.0)
    tracker.add_detections(camera_detections(kinect_in_base(), initial, stamp_s=10.0), 0.0)
    assert tracker.poll(0.0).stale is False
    # The sim goes on (arm states at sim time 10.6) but no detection comes: stale by the
    # stamps, although hardly any wall time passed.
    tracker.add_arm(arm(initial, stamp_s=10.6), 0.05)
    assert tracker.is_stale(0.05)
    out = tracker.poll(0.05)
    assert out.stale and out.seq == 2
    assert tracker.poll(0.06) is None   # reported once, not per poll
    # Fresh data clears it.
    tracker.add_detections(camera_detections(kinect_in_base(), initial, stamp_s=10.6), 0.1)
    assert tracker.poll(0.1).stale is False
    # Nothing at all comes for longer than the limit (the sim stopped): stale by wall time.
    assert not tracker.is_stale(0.55)
    assert tracker.poll(0.7).stale
    # Stamps without time (0): wall time since the last detection decides.
    tracker = SceneTracker(task, kinect_in_base(), stale_after_s=0.5)
    tracker.add_detections(camera_detections(kinect_in_base(), initial, stamp_s=0.0), 0.0)
    for wall in (0.2, 0.4, 0.6):
        tracker.add_arm(arm(initial, stamp_s=0.0), wall)
    assert tracker.is_stale(0.6) and not tracker.is_stale(0.0)


def test_bad_inputs_are_reported_and_ignored(task, initial):
    tracker = SceneTracker(task, kinect_in_base())
    tracker.add_arm(arm(initial), 0.0)
    det = camera_detections(kinect_in_base(), initial)
    p = det.positions.copy()
    p[0, 0] = np.nan
    ids = det.ids + ('purple_unicorn',)
    tracker.add_detections(Detections(1.0, WORLD, 0, 0, ids, np.vstack([p, [0, 0, 1]]),
                                      np.vstack([det.quaternions, [1, 0, 0, 0]])), 0.0)
    assert 'purple_unicorn' in tracker.problems['content']
    assert 'NaN' in tracker.problems['content']
    assert task.object_ids[0] in tracker.unseen()
    tracker.add_detections(Detections(1.0, WORLD, 0, 0, det.ids, det.positions[:1],
                                      det.quaternions[:1]), 0.1)
    assert 'ids but' in tracker.problems['malformed']
    tracker.add_arm(ArmReading(1.0, WORLD, 0, 0, np.array([np.inf, 0, 0]),
                               np.array([1.0, 0, 0, 0]), False, False), 0.2)
    assert 'arm' in tracker.problems
    tracker.add_detections(det, 0.3)
    tracker.add_arm(arm(initial), 0.3)
    assert tracker.problems == {} and tracker.poll(0.3) is not None
