"""Where a skill round trip's time goes on the skill server (issue 10).

Starts a skill server (abstract backend) on a free DDS domain with the loopback-only
profile and drives ``--calls`` RunSkill calls, then ``--calls`` ExecuteSkill goals through
the action's services (the learner node's path), from a single-threaded client session.
Prints, per call kind, the client's wall-clock p50 / mean and the skill server's own CPU
time per call (utime + stime of its process from /proc/<pid>/stat: less sensitive to the
load of other processes than the wall clock). With ``--py-spy PATH`` py-spy records the
server (``record --threads``: every thread, the executor's workers included) while the
calls run, as collapsed stacks for a .txt, else a flame graph (py-spy must be installed
outside the project's venv, e.g. ``pip install --target /tmp/pyspy py-spy``;
``--py-spy-bin``). For A/B runs, ``--server-file`` runs another copy of
skill_server_node.py and ``--executor events|single`` puts rclpy's EventsExecutor or a
SingleThreadedExecutor in place of the node's own (what the executor costs).

    source scripts/env.sh && python bench/profile_skill_server.py [--calls 1000] \\
        [--server-param NAME:=VALUE] [--only run|goal|both] [--server-file PATH] \\
        [--executor node|events|single] \\
        [--py-spy /tmp/skill.txt --py-spy-bin /tmp/pyspy/bin/py-spy]
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import sys
import tempfile
import time

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'tests'))  # harness.domains: a DDS domain nobody else uses


def cpu_s(pid: int) -> float:
    """utime + stime of a process (s), from /proc (children not included)."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--calls', type=int, default=1000)
    parser.add_argument('--server-param', action='append', default=[])
    parser.add_argument('--py-spy', default='', help='flame graph output (svg)')
    parser.add_argument('--py-spy-bin', default='py-spy')
    parser.add_argument('--executor', choices=('node', 'events', 'single'), default='node',
                        help="the server's executor: its own (node) or, to compare, "
                        "rclpy's EventsExecutor or a SingleThreadedExecutor in its place")
    parser.add_argument('--server-file', default='',
                        help='run this copy of skill_server_node.py instead (A/B runs)')
    parser.add_argument('--only', choices=('run', 'goal', 'both'), default='both')
    args = parser.parse_args(argv)

    from harness.domains import lease_domain
    from ocm_bringup import dds
    from ocm_bringup.processes import NodeProcess
    from ocm_interfaces.srv import ResetWorld
    from ocm_ros.client import RosSession, SkillClient

    profile = REPO / 'ros2_ws/src/ocm_bringup/config/fastdds_localhost.xml'
    dds.apply_loopback(os.environ, profile)
    load = os.getloadavg()
    with lease_domain() as lease, tempfile.TemporaryDirectory(prefix='ocm_prof_') as tmp:
        env = dds.loopback_env(os.environ, profile)
        env.update(ROS_DOMAIN_ID=str(lease.domain_id), ROS_LOG_DIR=tmp)
        cmd = [sys.executable, '-m', 'ocm_skills.skill_server_node']
        if args.server_file:
            cmd = [sys.executable, args.server_file]
        if args.executor != 'node':
            factory = {'events': 'from rclpy.experimental import EventsExecutor as B',
                       'single': 'from rclpy.executors import SingleThreadedExecutor as B'}
            # run_node builds its executor with node_runtime.quick_inline_executor (a
            # MultiThreadedExecutor subclass, so rclpy's class itself must stay) and sets
            # its ``inline`` attribute, which the pybind EventsExecutor has no room for
            # (rclpy's EventsExecutor is a function returning it): a proxy holds it.
            cmd = [sys.executable, '-c', 'import ocm_ros.node_runtime as x\n'
                   f'{factory[args.executor]}\n'
                   'class E:\n'
                   '    def __init__(self):\n        self._executor = B()\n'
                   '    def __getattr__(self, name):\n'
                   '        return getattr(self._executor, name)\n'
                   'x.quick_inline_executor = lambda num_threads=0, context=None: E()\n'
                   'from ocm_skills.skill_server_node import main\nmain()']
        cmd += ['--ros-args',
               '-p', 'backend:=abstract', '-p', 'task:=b']
        cmd += [a for p in args.server_param for a in ('-p', p)]
        server = NodeProcess(cmd, env, Path(tmp) / 'skill_server.log')
        spy = None
        session = RosSession('prof_skill_server', domain_id=lease.domain_id,
                             executor='single')
        try:
            if not session._client('service', ResetWorld,
                                   '/ocm/reset_world').wait_for_service(60.0):
                raise SystemExit(f'no skill server:\n{server.output()}')
            skills = SkillClient(session, timeout_s=30.0, goals_via_services=True)
            skills.reset_world(seed=1)
            objects = ('red_cube', 'yellow_cube')
            kinds = {'RunSkill': lambda i: skills.run_skill('move', objects[i % 2]),
                     'ExecuteSkill via services':
                         lambda i: skills.execute('move', objects[i % 2])}
            if args.only == 'run':
                kinds.pop('ExecuteSkill via services')
            elif args.only == 'goal':
                kinds.pop('RunSkill')
            for call in kinds.values():
                for i in range(100):
                    call(i)
            if args.py_spy:
                spy = NodeProcess([args.py_spy_bin, 'record', '--threads',
                                   '--rate', '500', '-o', args.py_spy,
                                   *(('--format', 'raw') if args.py_spy.endswith('.txt')
                                     else ()),
                                   '--pid', str(server.pid)], os.environ.copy(),
                                  Path(tmp) / 'py_spy.log')
                time.sleep(2.0)
            rows = []
            for name, call in kinds.items():
                times = []
                server0, client0 = cpu_s(server.pid), time.process_time()
                for i in range(args.calls):
                    t0 = time.perf_counter()
                    call(i)
                    times.append(time.perf_counter() - t0)
                server_cpu = (cpu_s(server.pid) - server0) / args.calls
                client_cpu = (time.process_time() - client0) / args.calls
                ms = np.asarray(times) * 1e3
                rows.append((name, np.percentile(ms, 50), np.percentile(ms, 99), ms.mean(),
                             server_cpu * 1e3, client_cpu * 1e3))
        finally:
            if spy is not None:
                spy.stop()
                print(spy.output()[-400:])
            session.close()
            server.stop()
        callback_cpu = None
        if args.only != 'goal' and not args.server_file:  # on the domain still leased
            callback_cpu = run_skill_callback_cpu(lease.domain_id, args.calls)
    after = os.getloadavg()
    print(f'profile_skill_server: domain {lease.domain_id}, {args.calls} calls each, '
          f'executor {args.executor}, server {args.server_file or "installed"}, params '
          f'{args.server_param or "default"}; load {load[0]:.2f} {load[1]:.2f}, after '
          f'{after[0]:.2f} {after[1]:.2f}; {os.cpu_count()} cores')
    print(f'{"call":<28}{"p50 ms":>8}{"p99 ms":>8}{"mean ms":>9}{"server CPU ms":>15}'
          f'{"client CPU ms":>15}')
    for name, p50, p99, mean, scpu, ccpu in rows:
        print(f'{name:<28}{p50:>8.2f}{p99:>8.2f}{mean:>9.2f}{scpu:>15.2f}{ccpu:>15.2f}')
    if callback_cpu is not None:
        print(f'the RunSkill callback alone, called in this process (no executor, no '
              f'request or response on the wire; its ocm/scene publish included, its log '
              f'line off): {callback_cpu * 1e3:.2f} ms CPU per call; the rest of the server '
              'CPU above is rclpy (wait set, take, response)')
    return 0


def run_skill_callback_cpu(domain_id: int, calls: int) -> float:
    """CPU seconds per call of the skill server's RunSkill callback, on a node built in
    this process (its own context on the leased domain, same parameters) and called
    directly: what a call costs before any executor, take or response (the scene it
    publishes on ocm/scene is counted)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.logging import LoggingSeverity
    from rclpy.parameter import Parameter

    from ocm_interfaces.srv import RunSkill
    from ocm_skills.skill_server_node import SkillServerNode

    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = SkillServerNode(context=context, parameter_overrides=[
        Parameter('task', value='b'), Parameter('backend', value='abstract')])
    # Its INFO line per skill would flood this output (warnings still print).
    node.get_logger().set_level(LoggingSeverity.WARN)
    objects = ('red_cube', 'yellow_cube')

    def call(i):
        node._on_run_skill(RunSkill.Request(skill='move', object_id=objects[i % 2]),
                           RunSkill.Response())
    try:
        for i in range(100):
            call(i)
        cpu0 = time.process_time()
        for i in range(calls):
            call(i)
        return (time.process_time() - cpu0) / calls
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


if __name__ == '__main__':
    sys.exit(main())
