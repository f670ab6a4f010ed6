"""Regression tests of review fixes (commit cff9674) that need ROS.

- The learner node's exit code: a bad parameter at start exits 2 (the supervisor never
  restarts it); a failure of the work after start-up exits 1 (restartable), even when it
  is an error type that the start uses for bad parameters (here a FileNotFoundError).
- An ExecuteSkill result with status UNKNOWN (the server forgot the goal: it restarted,
  or the result expired) is an error of `SkillClient.execute`, not an empty answer.
"""
from __future__ import annotations

import subprocess

import pytest

from harness.processes import wait_for_service, wait_until

pytestmark = pytest.mark.ros


def _learner(launch, *params):
    args = ['--ros-args']
    for param in params:
        args += ['-p', param]
    return launch('ocm_learner', 'learner_node', *args)


def _wait_exit(proc, timeout_s: float) -> int:
    try:
        return proc.popen.wait(timeout_s)
    except subprocess.TimeoutExpired:
        pytest.fail(f'the learner node still runs after {timeout_s} s:\n'
                    f'{proc.output()[-4000:]}')


def _start_peers(launch, ros_session, reward: str = 'ocm') -> None:
    """The learner's peers on task b (abstract skill server, reward node), ready."""
    from ocm_interfaces.srv import ComputeReward, ResetWorld

    launch('ocm_skills', 'skill_server', '--ros-args', '-p', 'backend:=abstract',
           '-p', 'task:=b')
    launch('ocm_learner', 'reward_node', '--ros-args', '-p', 'task:=b', '-p',
           f'reward:={reward}')
    wait_for_service(ros_session, ResetWorld, '/ocm/reset_world', timeout_s=60.0)
    wait_for_service(ros_session, ComputeReward, '/ocm/compute_reward', timeout_s=60.0)


# -- learner exit codes -------------------------------------------------------------------
def test_a_bad_checkpoint_parameter_at_start_exits_2(launch, tmp_path):
    proc = _learner(launch, 'mode:=deploy', f'checkpoint:={tmp_path / "missing.pt"}')
    assert _wait_exit(proc, 60.0) == 2, proc.output()[-3000:]
    assert 'deploy mode needs parameter checkpoint' in proc.output()
    assert 'Traceback' not in proc.output()


def test_a_failure_after_start_up_exits_1_even_a_file_not_found(launch, ros_session,
                                                               tmp_path):
    """The checkpoint exists at start (accepted) and is gone when deploy loads it, once the
    peers are up: a failure of the work (restartable, 1), not a refused start (2)."""

    checkpoint = tmp_path / 'vanishing.pt'
    checkpoint.write_bytes(b'not read before it is gone')
    proc = _learner(launch, 'mode:=deploy', 'task:=b', f'checkpoint:={checkpoint}',
                    'peer_report_s:=0.5')
    # Past start-up: the node runs and waits for its peers.
    assert wait_until(lambda: 'waiting for skill_server' in proc.output()
                      or not proc.alive(), 60.0), proc.output()[-3000:]
    assert proc.alive(), proc.output()[-3000:]
    checkpoint.unlink()
    _start_peers(launch, ros_session)
    code = _wait_exit(proc, 60.0)
    log = proc.output()
    assert code == 1, log[-3000:]
    assert 'the graph failed' in log and 'no checkpoint at' in log, log[-3000:]
    assert 'Traceback' not in log, log[-3000:]


def test_a_reward_node_of_another_reward_exits_2_not_restarted(launch, ros_session, tmp_path):
    """Found after start-up, but a restart would only find it again: exit 2 (the
    supervisor gives up at once), not 1 (restarted up to max_restarts times)."""
    _start_peers(launch, ros_session, reward='linear')
    proc = _learner(launch, 'mode:=train', 'task:=b', 'reward:=ocm', 'episodes:=2',
                    f'run_dir:={tmp_path / "run"}')
    code = _wait_exit(proc, 120.0)
    log = proc.output()
    assert code == 2, log[-3000:]
    assert 'the graph does not fit together' in log, log[-3000:]
    assert "computes the 'linear' reward" in log, log[-3000:]
    assert 'Traceback' not in log, log[-3000:]


def test_a_run_folder_of_another_task_exits_2_not_restarted(launch, ros_session, tmp_path):
    """Resuming a run folder whose checkpoint is of another task fails in run_training
    (ConfigError), after the start: a restart would fail the same way, so exit 2."""
    from ocm_learner.train import run_training

    run_dir = tmp_path / 'run'
    run_training('a', 'mappo', 'ocm', 0, run_dir, episodes=2, progress=False,
                 overrides={'num_steps': 8, 'num_minibatches': 1, 'update_epochs': 1,
                            'critic_epochs': 1, 'num_envs': 1})
    (run_dir / 'DONE').unlink(missing_ok=True)  # unfinished: the learner resumes it
    _start_peers(launch, ros_session)
    proc = _learner(launch, 'mode:=train', 'task:=b', 'algo:=mappo', 'episodes:=4',
                    f'run_dir:={run_dir}')
    code = _wait_exit(proc, 120.0)
    log = proc.output()
    assert code == 2, log[-3000:]
    assert 'the graph does not fit together' in log and 'was written for' in log, log[-3000:]


def test_a_feedback_callback_that_raises_is_logged_and_the_goal_goes_on(launch, ros_session,
                                                                       ros_env, tmp_path):
    """rclpy 7.1's EventsExecutor (RosSession's default) dies with SIGSEGV on a task that
    raises while it serves one node (ros2/rclpy#1641): a feedback callback that raises,
    e.g. a print into a closed pipe, must not reach it. In a child process: it crashed."""
    import sys

    from ocm_interfaces.srv import ResetWorld

    launch('ocm_skills', 'skill_server', '--ros-args', '-p', 'backend:=abstract',
           '-p', 'task:=b')
    wait_for_service(ros_session, ResetWorld, '/ocm/reset_world', timeout_s=60.0)
    script = (
        'from ocm_ros.client import RosSession, SkillClient\n'
        'def broken(_fb):\n'
        '    raise BrokenPipeError("the reader went away")\n'
        'with RosSession("feedback_client") as session:\n'
        '    skills = SkillClient(session, timeout_s=30.0)\n'
        '    skills.reset_world(seed=1)\n'
        '    result = skills.execute("move", "red_cube", feedback=broken)\n'
        '    print("result", result.success, result.error_code, flush=True)\n')
    run = subprocess.run([sys.executable, '-c', script], env=ros_env, capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 0, (run.returncode, run.stdout, run.stderr[-3000:])
    assert 'result True 0' in run.stdout, run.stdout + run.stderr[-3000:]
    assert 'feedback callback raised BrokenPipeError' in run.stderr, run.stderr[-3000:]


# -- STATUS_UNKNOWN -----------------------------------------------------------------------
@pytest.mark.parametrize('via_services', [False, True], ids=['action_client', 'services'])
def test_a_result_of_a_goal_the_server_forgot_is_an_error(ros_session, ros_domain,
                                                          via_services):
    """A real ExecuteSkill action server that accepts the goal and then forgets it (what
    rclpy does when a result expires, `ActionServer._execute_expire_goals`): rclpy answers
    the result request with STATUS_UNKNOWN and a default result."""
    from rclpy.action import ActionServer

    from ocm_interfaces.action import ExecuteSkill
    from ocm_ros.client import RosCallError, RosSession, SkillClient

    accepted = []

    def forget(goal_handle):
        # Runs right after the goal response, before this single-threaded server takes
        # the client's result request: the request finds no such goal.
        key = bytes(goal_handle.goal_id.uuid)
        server._goal_handles.pop(key).destroy()
        server.remove_future(server._result_futures.pop(key))
        accepted.append(key)

    with RosSession('forgetful_skill_server', domain_id=ros_domain,
                    executor='single') as server_session:
        server = ActionServer(server_session.node, ExecuteSkill, '/ocm/execute_skill',
                              execute_callback=lambda _handle: ExecuteSkill.Result(),
                              handle_accepted_callback=forget)
        try:
            skills = SkillClient(ros_session, timeout_s=20.0, goals_via_services=via_services)
            with pytest.raises(RosCallError, match='does not know the goal'):
                skills.execute('move', 'red_cube')
            assert len(accepted) == 1
        finally:
            server.destroy()
