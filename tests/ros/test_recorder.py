"""MCAP recording (issue 10): what McapRecorder writes, mcap_ros2 (Foxglove's decoder
library) reads back field for field, with complete message definitions."""
import pytest

pytestmark = pytest.mark.ros


def _scene():
    import numpy as np

    from ocm_core.task import load_task
    from ocm_ros.msg_conversions import scene_to_msg

    task = load_task('b')
    scene = task.sample_initial_scene(np.random.default_rng(3))
    return scene, scene_to_msg(scene, episode=7, world_id='w1')


def test_recorded_messages_decode_to_what_was_written(tmp_path):
    from mcap_ros2.reader import read_ros2_messages

    from ocm_interfaces.action import ExecuteSkill
    from ocm_interfaces.srv import ComputeReward
    from ocm_ros.recorder import McapRecorder

    scene, msg = _scene()
    goal = ExecuteSkill.Goal(skill='pick', object_id='red_cube', timeout_s=5.0)
    result = ExecuteSkill.Result(success=True, error_code=0, error_msg='', scene=msg)
    reply = ComputeReward.Response(success=True, reward=-1.25, task_complete=False)
    path = tmp_path / 'run.mcap'
    with McapRecorder(path) as rec:
        rec.write('/ocm/scene', msg, 1_000)
        rec.write('/ocm/execute_skill/goal', goal, 2_000)
        rec.write('/ocm/execute_skill/result', result, 3_000)
        rec.write('/ocm/compute_reward/response', reply, 4_000)
    out = list(read_ros2_messages(str(path)))
    assert [m.channel.topic for m in out] == ['/ocm/scene', '/ocm/execute_skill/goal',
                                              '/ocm/execute_skill/result',
                                              '/ocm/compute_reward/response']
    assert [m.log_time_ns for m in out] == [1_000, 2_000, 3_000, 4_000]
    decoded = out[0].ros_msg
    assert decoded.episode == 7 and decoded.world_id == 'w1'
    assert [o.id for o in decoded.objects] == list(scene.object_ids)
    for obj, position in zip(decoded.objects, scene.positions):
        assert (obj.pose.position.x, obj.pose.position.y, obj.pose.position.z) == \
            pytest.approx(tuple(position), abs=1e-12)
    assert out[1].ros_msg.skill == 'pick' and out[1].ros_msg.timeout_s == 5.0
    assert out[2].ros_msg.scene.objects[0].id == scene.object_ids[0]
    assert out[3].ros_msg.reward == -1.25
    assert out[0].schema.name == 'ocm_interfaces/msg/SceneState'
    text = out[0].schema.data.decode()
    for dep in ('std_msgs/msg/Header', 'ocm_interfaces/msg/ObjectState',
                'geometry_msgs/msg/Pose', 'builtin_interfaces/msg/Time'):
        assert f'MSG: {dep}' in text
