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


@pytest.mark.parametrize('executor', sorted(EXECUTORS))
def test_a_spin_thread_stuck_in_a_callback_is_reported_by_stop(ros_env, executor):
    """`SpinThread.stop` used to return as if the thread had ended when its join timed
    out; now it says so (False, and a warning in the node's log), and the process still
    exits cleanly once the callback ends."""
    code = textwrap.dedent(f"""
        import threading
        import time
        import rclpy
        from rclpy.context import Context
        from ocm_ros.client import EXECUTORS, SpinThread
        context = Context()
        rclpy.init(context=context)
        node = rclpy.create_node('stuck_callback', context=context)
        entered = threading.Event()
        def slow():
            entered.set()
            time.sleep(2.0)
        timer = node.create_timer(0.05, slow)
        executor = EXECUTORS[{executor!r}](context)
        executor.add_node(node)
        spinner = SpinThread(executor, node, 'stuck_spin')
        spinner.start()
        assert entered.wait(20.0)
        timer.cancel()
        print('joined', spinner.stop(join_timeout_s=0.2), flush=True)
        time.sleep(2.5)
        print('joined later', spinner.stop(join_timeout_s=5.0), flush=True)
        node.destroy_node()
        context.try_shutdown()
    """)
    done = subprocess.run([sys.executable, '-c', code], env=ros_env, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr[-2000:]
    if executor != 'multi':  # the multi-threaded one runs callbacks in its own pool
        assert 'joined False' in done.stdout, done.stdout + done.stderr[-2000:]
        assert 'still runs a callback' in done.stderr
    assert 'joined later True' in done.stdout, done.stdout
    assert 'terminate called' not in done.stderr
