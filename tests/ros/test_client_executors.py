"""Every executor a RosSession offers (`ocm_ros.client.EXECUTORS`) carries what the
session is for: service calls, ExecuteSkill goals with feedback (an rclpy ActionClient)
and through the action's services. Real skill server and reward node processes.
"""
from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from harness.processes import wait_for_service
from ocm_ros.client import EXECUTORS, RosSession, SkillClient

pytestmark = pytest.mark.ros


@pytest.mark.parametrize('executor', sorted(EXECUTORS))
def test_every_executor_serves_services_and_actions(launch, ros_session, ros_domain,
                                                    executor):
    from ocm_interfaces.srv import ComputeReward, RunSkill

    launch('ocm_skills', 'skill_server', '--ros-args', '-p', 'backend:=abstract',
           '-p', 'task:=b')
    launch('ocm_learner', 'reward_node', '--ros-args', '-p', 'task:=b')
    wait_for_service(ros_session, RunSkill, '/ocm/run_skill')
    wait_for_service(ros_session, ComputeReward, '/ocm/compute_reward')
    with RosSession(f'executor_{executor}', domain_id=ros_domain,
                    executor=executor) as session:
        skills = SkillClient(session, timeout_s=30.0)
        scene = skills.reset_world(seed=1).scene
        assert skills.set_task(task='b', initial_scene=scene).success
        answer = skills.compute_reward(scene)
        assert answer.success, answer.error_msg
        assert len(answer.distances) == len(answer.member_ids) > 0
        feedback = []
        for object_id in ('red_cube', 'yellow_cube'):
            result = skills.execute('move', object_id, feedback=feedback.append)
            assert result.success, result.error_msg
            assert skills.run_skill('move', object_id).success
        assert feedback, 'no ExecuteSkill feedback reached the session'
        lean = SkillClient(session, timeout_s=30.0, goals_via_services=True)
        result = lean.execute('move', 'red_cube')
        assert result.success, result.error_msg
        assert skills.compute_reward(result.scene).success


@pytest.mark.parametrize('executor', sorted(EXECUTORS))
def test_a_process_that_never_closes_its_session_exits_cleanly(ros_env, executor):
    # A spin thread still inside the (C++) EventsExecutor at interpreter exit aborted the
    # process ("terminate called without an active exception", exit code -6).
    code = textwrap.dedent(f"""
        import time
        from ocm_ros.client import RosSession
        from std_srvs.srv import Trigger
        session = RosSession('never_closed', executor={executor!r})
        session.node.create_client(Trigger, 'nobody_serves_this').wait_for_service(0.3)
        time.sleep(0.3)
        print('leaving')
    """)
    done = subprocess.run([sys.executable, '-c', code], env=ros_env, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr[-2000:]
    assert 'leaving' in done.stdout
    assert 'terminate called' not in done.stderr
