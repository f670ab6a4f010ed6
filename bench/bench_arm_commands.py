"""What one arm command costs over the graph: the sim node's driver interfaces (issue 10).

The physics graph's skills are sequences of arm commands (about 2.6 per learner step on
task b): joint trajectories to ``ocm/arm/follow_joint_trajectory``, suction switches to
``ocm/arm/set_suction``. This brings up the sim node alone (physics, task b) on a free DDS
domain with the loopback-only profile and drives it with the skill server's client,
`ocm_skills.ros_arm.RosArm`; then it runs the same commands on the in-process arm,
`ocm_skills.sim_arm.SimArm`, which steps the same `World` in this process.

Per kind of command it prints the mean wall time of both, the difference (the fixed cost of
a command over the graph) and, for the trajectories, the client-side phases of each goal:
the goal round trip (sent -> accepted) and accepted -> result (the motion and the
result's way back). Hold trajectories keep the
arm still, so every command does the same work: 1 physics step, 0.1 s and 0.5 s of sim
time (24 and 120 steps).

    source scripts/env.sh && python bench/bench_arm_commands.py [--commands 40]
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

#: Hold durations (sim s) of the trajectory commands; 1/240 s is one physics step.
HOLDS_S = (1.0 / 240.0, 0.1, 0.5)
#: Untimed commands of each kind first (discovery settle, first-call costs).
WARMUP = 3


def hold(q: np.ndarray, seconds: float):
    from ocm_skills.trajectory import JointTrajectory

    return JointTrajectory(np.array([0.0, seconds]), np.vstack([q, q]), np.zeros((2, 6)))


def time_commands(arm, commands: int, phases: dict | None = None) -> dict[str, np.ndarray]:
    """Wall seconds of ``commands`` commands of each kind on ``arm`` (after `WARMUP`);
    a command that does not end DONE stops the bench (``set_gripper`` raises itself)."""
    from ocm_skills.arm_interface import ExecutionStatus

    out = {}
    for seconds in HOLDS_S:
        times = []
        for k in range(WARMUP + commands):
            if phases is not None:
                phases['active'] = f'hold {seconds:.3f} s' if k >= WARMUP else None
            trajectory = hold(arm.joint_positions(), seconds)
            t0 = time.perf_counter()
            result = arm.execute_trajectory(trajectory)
            times.append(time.perf_counter() - t0)
            if result.status is not ExecutionStatus.DONE:  # a refused goal is no command
                raise RuntimeError(f'hold of {seconds} s ended {result.status.value}')
        out[f'hold {seconds:.3f} s'] = np.array(times[WARMUP:])
    if phases is not None:
        phases['active'] = None
    times = []
    for k in range(WARMUP + commands):
        t0 = time.perf_counter()
        arm.set_gripper(k % 2 == 0)
        times.append(time.perf_counter() - t0)
    out['suction switch'] = np.array(times[WARMUP:])
    return out


def record_phases(arm, phases: dict) -> None:
    """Time each goal of ``arm``'s trajectory client: sent -> accepted -> result, from the
    futures `RosArm` itself waits on (no request of its own: one result request per goal,
    as without the bench)."""
    client = arm._trajectory
    send = client.send_goal_async

    def timed_send(goal, **kwargs):
        sent = time.perf_counter()
        future = send(goal, **kwargs)

        def accepted(done):  # runs before RosArm sees the handle (added first)
            handle, kind = done.result(), phases.get('active')
            if kind is None or handle is None or not handle.accepted:
                return
            at = time.perf_counter()
            phases.setdefault(kind, {'goal': [], 'result': []})['goal'].append(at - sent)
            get_result = handle.get_result_async

            def timed_get_result():
                result = get_result()
                result.add_done_callback(
                    lambda _r: phases[kind]['result'].append(time.perf_counter() - at))
                return result
            handle.get_result_async = timed_get_result
        future.add_done_callback(accepted)
        return future
    client.send_goal_async = timed_send


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--commands', type=int, default=40, help='timed commands per kind')
    args = parser.parse_args(argv)

    from harness.domains import lease_domain
    from harness.processes import wait_for_service
    from ocm_bringup import dds
    from ocm_bringup.processes import node_command, NodeProcess
    from ocm_interfaces.srv import ResetWorld
    from ocm_ros.client import RosSession
    from ocm_skills.backends import PhysicsBackend
    from ocm_skills.ros_arm import RosArm

    profile = REPO / 'ros2_ws/src/ocm_bringup/config/fastdds_localhost.xml'
    dds.apply_loopback(os.environ, profile)
    load_before = os.getloadavg()
    phases: dict = {'active': None}  # per kind of command: the goal phases (s)
    with lease_domain() as lease, tempfile.TemporaryDirectory(prefix='ocm_bench_') as tmp:
        os.environ['ROS_DOMAIN_ID'] = str(lease.domain_id)
        sim = NodeProcess(node_command('ocm_sim', 'sim_node', params=('task:=b',)),
                          dict(os.environ), Path(tmp) / 'sim_node.log')
        try:
            with RosSession('bench_arm_commands', domain_id=lease.domain_id) as session:
                wait_for_service(session, ResetWorld, '/ocm/sim/reset_world')
                arm = RosArm(session.context, node_name='bench_arm')
                try:
                    arm.reset_world(3)
                    record_phases(arm, phases)
                    graph_times = time_commands(arm, args.commands, phases)
                finally:
                    arm.close()
            if not sim.alive():
                raise RuntimeError(f'the sim node died:\n{sim.output()[-2000:]}')
        finally:
            sim.stop()
    local = PhysicsBackend('b')
    local.world.reset(seed=3)
    local_times = time_commands(local.arm, args.commands)
    local.world.close()
    load_after = os.getloadavg()

    print(f'bench_arm_commands: sim node (physics, task b) and RosArm against SimArm '
          f'in-process, {args.commands} commands each after {WARMUP}; load average before '
          f'{load_before[0]:.2f}, after {load_after[0]:.2f}; {os.cpu_count()} cores')
    print(f'{"command":<20}{"graph ms":>10}{"in-process ms":>15}{"difference ms":>15}')
    for name, samples in graph_times.items():
        g, c = samples.mean() * 1e3, local_times[name].mean() * 1e3
        print(f'{name:<20}{g:>10.2f}{c:>15.2f}{g - c:>15.2f}')
    print('trajectory goals over the graph, p50 of the client-side phases:')
    for kind in graph_times:
        if kind in phases:
            goal, result = (np.median(phases[kind][k]) * 1e3 for k in ('goal', 'result'))
            print(f'  {kind:<18}sent -> accepted {goal:6.2f} ms, accepted -> result '
                  f'{result:6.2f} ms')
    return 0


if __name__ == '__main__':
    sys.exit(main())
