"""The main job end to end: train in the abstract env, run the policy over ROS in physics."""
from __future__ import annotations

import re
import signal
import subprocess
import sys

import pytest

from harness.processes import find_marked_processes, wait_until

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _run_demo(ros_env, args, timeout_s):
    """Run `ocm demo` and always stop it and its nodes (none may be left behind)."""
    proc = subprocess.Popen([sys.executable, '-m', 'ocm_bringup.cli', 'demo', *args],
                            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)  # the graph runner stops its nodes
            try:
                proc.communicate(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
        token = ros_env['OCM_TEST_PROCESS']
        assert wait_until(lambda: not find_marked_processes(token), 10.0), \
            f'demo left processes behind: {find_marked_processes(token)}'
    return proc.returncode, out


@pytest.mark.timeout(900)
def test_demo_trains_and_deploys_through_the_learner_node_on_the_simulated_ur5(ros_env,
                                                                              tmp_path):
    """The full design (issue 10's "done when"): train task b in-process in the test, then
    sim -> perception -> skills -> reward -> learner on the PyBullet UR5, the learner node
    deploying the checkpoint (mode deploy) for 10 seeded episodes: >= 90% solved."""
    code, out = _run_demo(ros_env, ['--task', 'b', '--run-dir', str(tmp_path / 'runs'),
                                    '--test-episodes', '10'], timeout_s=840)
    assert code == 0, out[-4000:]
    assert ('ocm graph up (sim_node, perception_node, skill_server, reward_node, '
            'learner_node; task task_b, physics backend, mode deploy)') in out, out[-3000:]
    assert '[3/3] deploying the policy through the learner node for 10 episodes' in out
    # Every skill call with its skill, object, outcome, time and reward.
    steps = re.findall(r'step\s+\d+\s+(arm_init|move|pick|place)\s.*\s(ok|[A-Z_]+)\s+'
                       r'\d+\.\d\d s\s+reward\s+[-+]\d', out)
    assert steps and ('pick', 'ok') in steps and ('place', 'ok') in steps, out[-3000:]
    assert re.search(r'episode 1 \(world seed 20000\)', out), out[-3000:]
    assert 'task complete' in out
    solved = re.search(r'done: (\d+)/10 episodes solved \(\d+%\) in physics over ROS', out)
    assert solved and int(solved.group(1)) >= 9, out[-3000:]
    logs = tmp_path / 'runs' / 'task_b_mappo_ocm_s0' / 'node_logs'
    assert f'node logs in {logs}' in out
    for node in ('sim_node', 'perception_node', 'skill_server', 'reward_node',
                 'learner_node'):
        assert (logs / f'{node}.log').stat().st_size > 0, node
    assert 'deployed 10 episodes' in (logs / 'learner_node.log').read_text()
    _check_recording(tmp_path / 'runs' / 'task_b_mappo_ocm_s0' / 'demo.mcap', out)


def _check_recording(path, out) -> None:
    """The demo's MCAP file holds every step of its episodes: the goal, the result with
    its scene, and the learner's step report with the reward node's reward; it decodes
    with Foxglove's ROS 2 library."""
    import json

    from mcap_ros2.reader import read_ros2_messages

    assert f'recording (open in Foxglove) {path}' in out
    messages = list(read_ros2_messages(str(path)))
    topics = [m.channel.topic for m in messages]
    assert topics[0] == '/ocm/scene'
    results = [m.ros_msg for m in messages if m.channel.topic == '/ocm/execute_skill/result']
    goals = [m.ros_msg for m in messages if m.channel.topic == '/ocm/execute_skill/goal']
    steps = [json.loads(m.ros_msg.data) for m in messages
             if m.channel.topic == '/ocm/learner/steps']
    episodes = [json.loads(m.ros_msg.data) for m in messages
                if m.channel.topic == '/ocm/learner/episodes']
    printed = re.findall(r'step\s+(\d+)', out)
    # One goal and one result per step (repeated steps are printed once).
    assert len(results) == len(goals) == len(steps) >= len(printed) > 0
    assert [(g.skill, g.object_id) for g in goals] == [(s['skill'], s['object_id'])
                                                        for s in steps]
    assert [r.success for r in results] == [s['outcome'] == 'SUCCESS' for s in steps]
    assert sum(s['success'] for s in steps) == sum(e.get('success', False) for e in episodes
                                                   if not e.get('summary'))
    for i, topic in enumerate(topics):
        if topic == '/ocm/execute_skill/result':
            assert topics[i + 1] == '/ocm/scene'



def test_demo_keeps_the_node_logs_in_its_run_folder(ros_env, tmp_path):
    """Not in a temporary folder that nobody removes (the old /tmp/ocm_graph_*)."""
    env = {k: v for k, v in ros_env.items() if k != 'ROS_LOG_DIR'}
    run_dir = tmp_path / 'runs'
    code, out = _run_demo(env, ['--task', 'a', '--backend', 'abstract', '--episodes', '10',
                                '--test-episodes', '1', '--run-dir', str(run_dir)], 300)
    assert code == 0, out[-3000:]
    logs = run_dir / 'task_a_mappo_ocm_s0' / 'node_logs'
    assert f'node logs in {logs}' in out, out[-2000:]
    for node in ('skill_server', 'reward_node'):
        assert 'ready' in (logs / f'{node}.log').read_text(), node
    # The abstract graph has no sim and no perception node.
    assert not (logs / 'sim_node.log').exists() and not (logs / 'perception_node.log').exists()
    # ROS's own log files go there too, not to ~/.ros/log.
    assert any((logs / 'ros').iterdir())


def test_demo_rejects_bad_arguments_with_a_clear_error(ros_env, tmp_path):
    code, out = _run_demo(ros_env, ['--task', 'zzz', '--run-dir', str(tmp_path)], 120)
    assert code == 2
    assert "ocm demo: unknown task 'zzz'" in out and 'Traceback' not in out
    code, out = _run_demo(ros_env, ['--task', 'a', '--run-dir', str(tmp_path),
                                    '--set', 'no_such_field=1'], 120)
    assert code == 2 and 'no_such_field' in out and 'Traceback' not in out


def test_graph_runner_writes_node_logs_to_runs_graph_by_default(ros_env, tmp_path):
    env = {k: v for k, v in ros_env.items() if k != 'ROS_LOG_DIR'}
    proc = subprocess.Popen([sys.executable, '-m', 'ocm_bringup.cli', 'graph', '--task', 'b',
                             '--backend', 'abstract'], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        line = ''
        while 'ocm graph up' not in line:
            line = proc.stdout.readline()
            assert line, 'graph runner exited before it was up'
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    folders = list((tmp_path / 'runs' / 'graph').iterdir())
    assert len(folders) == 1 and re.fullmatch(r'\d{8}-\d{6}', folders[0].name), folders
    assert f'logs in runs/graph/{folders[0].name}' in line, line
    for node in ('skill_server', 'reward_node'):
        assert 'ready' in (folders[0] / f'{node}.log').read_text(), node
    assert any((folders[0] / 'ros').iterdir())


def test_graph_runner_stops_its_nodes_on_sigterm(ros_env, tmp_path):
    proc = subprocess.Popen([sys.executable, '-m', 'ocm_bringup.cli', 'graph', '--task', 'b',
                             '--backend', 'abstract', '--log-dir', str(tmp_path)],
                            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    token = ros_env['OCM_TEST_PROCESS']
    try:
        line = ''
        while 'ocm graph up' not in line:
            line = proc.stdout.readline()
            assert line, 'graph runner exited before it was up'
        assert len(find_marked_processes(token)) >= 3  # runner + two nodes (idle graph)
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(30)
        assert code == 0, f'exit {code}: {proc.stdout.read()}'
    finally:
        if proc.poll() is None:
            proc.kill()
    assert wait_until(lambda: not find_marked_processes(token), 10.0), \
        f'graph left processes behind: {find_marked_processes(token)}'


# Runs the graph runner with a stdout whose write of a line named in OCM_SIGNAL_ON_LINES
# ('|'-separated) raises SIGTERM in the runner itself: the signal lands inside that print,
# as it can when a reader sends it the moment the line arrives (CI saw exit 130 so, once,
# in test_graph_runner_writes_node_logs_to_runs_graph_by_default).
_SIGTERM_INSIDE_THE_UP_LINE = """
import os
import signal
import sys

from ocm_bringup import graph

LINES = os.environ['OCM_SIGNAL_ON_LINES'].split('|')


class SignalOnUpLine:
    def __init__(self, inner):
        self.inner = inner

    def write(self, text):
        written = self.inner.write(text)
        if any(line in text for line in LINES):
            self.inner.flush()
            signal.raise_signal(signal.SIGTERM)  # its handler runs before this returns
        return written

    def __getattr__(self, name):
        return getattr(self.inner, name)


sys.stdout = SignalOnUpLine(sys.stdout)
sys.exit(graph.main(sys.argv[1:]))
"""


@pytest.mark.parametrize('lines', [
    # The idle graph printed its "up" line before it entered the loop whose
    # KeyboardInterrupt is its normal end: a SIGTERM sent as soon as the line was read
    # could land in between, and the runner exited 130 ("interrupted") instead of 0.
    'ocm graph up',
    # A second signal before the stop held the signals (here inside the print in the
    # except) raised a second KeyboardInterrupt there (exit 130; a little later, in the
    # stop's finally, it skipped the stop). Now it only hurries the stop.
    'ocm graph up|stopping the graph',
])
def test_sigterms_that_land_inside_the_runner_s_prints_still_stop_the_idle_graph_cleanly(
        ros_env, tmp_path, lines):
    proc = subprocess.run(
        [sys.executable, '-c', _SIGTERM_INSIDE_THE_UP_LINE, 'graph', '--task', 'b',
         '--backend', 'abstract', '--log-dir', str(tmp_path)],
        env={**ros_env, 'OCM_SIGNAL_ON_LINES': lines}, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, timeout=120, start_new_session=True)
    assert 'ocm graph up' in proc.stdout, proc.stdout[-3000:]
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert 'stopping the graph' in proc.stdout and 'interrupted' not in proc.stdout
    token = ros_env['OCM_TEST_PROCESS']
    assert wait_until(lambda: not find_marked_processes(token), 10.0), \
        f'graph left processes behind: {find_marked_processes(token)}'

