"""ExecuteSkill latency and skill-server memory over many goals (issue 8, defect 2).

rclpy's ActionServer keeps every finished goal (its handle and result) for
``result_timeout`` seconds and walks all kept goals on every action event, so with
rclpy's default of 900 s each goal is slower than the one before and the server grows.
The skill server keeps results for ``result_timeout_s`` (default 2 s).

This starts a skill server (abstract backend, so only ROS is measured) on a free DDS
domain with the loopback-only profile, sends ``--goals`` ExecuteSkill goals one after the
other through a plain rclpy ActionClient (goal, then its result at once, as every
client does), and prints per
block of ``--block`` goals the median and p95 round trip and the server's RSS. It exits
with 1 when the last block's median is more than 1.5x the first block's, or when the
server's RSS grows by more than 10% from the end of the first block to the end.

    source scripts/env.sh && python bench/bench_action_retention.py [--goals 5000] \
        [--block 500] [--param result_timeout_s:=900.0]
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import statistics
import sys
import tempfile
import threading
import time

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'tests'))  # harness.domains: a DDS domain nobody else uses

MAX_LATENCY_RATIO = 1.5
MAX_RSS_GROWTH = 0.10


def rss_mb(pid: int) -> float:
    """Resident set size of a process (MB), from /proc."""
    with open(f'/proc/{pid}/status') as f:
        for line in f:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError(f'no VmRSS for pid {pid}')


def _locked_action_client():
    """rclpy's ActionClient, with requests recorded before their responses are handled.

    rclpy 7.1 sends a request and only then records its sequence number; a response the
    executor thread takes in between is dropped and its goal never finishes
    (ros2/rclpy#1123, fixed upstream by a lock in ros2/rclpy#1308). The same lock here.
    """
    from rclpy.action import ActionClient

    class LockedActionClient(ActionClient):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self._request_lock = threading.Lock()

        def send_goal_async(self, *args, **kwargs):
            with self._request_lock:
                return super().send_goal_async(*args, **kwargs)

        def _get_result_async(self, goal_handle):
            with self._request_lock:
                return super()._get_result_async(goal_handle)

        async def execute(self, taken_data):
            with self._request_lock:
                pass
            await super().execute(taken_data)

    return LockedActionClient


class GoalClient:
    """An rclpy action client, as any ROS client uses one: send the goal, ask for the
    result as soon as it is accepted, wait for it (on events, with a timeout)."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.node import Node

        from ocm_interfaces.action import ExecuteSkill

        self.goal_type = ExecuteSkill.Goal
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = Node('bench_action_retention', context=self.context)
        self.action = _locked_action_client()(self.node, ExecuteSkill, '/ocm/execute_skill')
        self.executor = MultiThreadedExecutor(num_threads=2, context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def run(self, skill: str, object_id: str, timeout_s: float = 30.0):
        done = threading.Event()
        answer = {}

        def on_result(future):
            answer['result'] = future.result().result
            done.set()

        def on_goal(future):
            handle = future.result()
            if not handle.accepted:
                done.set()
                return
            handle.get_result_async().add_done_callback(on_result)

        self.action.send_goal_async(self.goal_type(skill=skill, object_id=object_id)) \
            .add_done_callback(on_goal)
        if not done.wait(timeout_s) or 'result' not in answer:
            raise SystemExit(f'no result for {skill}({object_id}) within {timeout_s} s')
        return answer['result']

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=2.0)
        self.action.destroy()
        self.node.destroy_node()
        self.context.try_shutdown()
        self.thread.join(5.0)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--goals', type=int, default=5000)
    parser.add_argument('--block', type=int, default=500)
    parser.add_argument('--param', action='append', default=[],
                        help='extra skill-server parameter, e.g. result_timeout_s:=900.0')
    args = parser.parse_args(argv)

    from harness.domains import lease_domain
    from ocm_bringup.processes import NodeProcess

    profile = REPO / 'ros2_ws/src/ocm_bringup/config/fastdds_localhost.xml'
    with lease_domain() as lease, tempfile.TemporaryDirectory(prefix='ocm_bench_') as tmp:
        env = dict(os.environ, ROS_DOMAIN_ID=str(lease.domain_id),
                   ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                   FASTRTPS_DEFAULT_PROFILES_FILE=str(profile),
                   FASTDDS_DEFAULT_PROFILES_FILE=str(profile), ROS_LOG_DIR=tmp)
        os.environ.update({k: env[k] for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE',
                                                'FASTRTPS_DEFAULT_PROFILES_FILE',
                                                'FASTDDS_DEFAULT_PROFILES_FILE')})
        params = ['backend:=abstract', 'task:=b', *args.param]
        cmd = [sys.executable, '-m', 'ocm_bringup.cli', 'run', 'ocm_skills', 'skill_server',
               '--ros-args'] + [a for p in params for a in ('-p', p)]
        server = NodeProcess(cmd, env, Path(tmp) / 'skill_server.log')
        client = GoalClient(lease.domain_id)
        try:
            if not client.action.wait_for_server(timeout_sec=60.0):
                print(server.output(), file=sys.stderr)
                raise SystemExit('skill server did not come up')
            print(f'skill server pid {server.pid}, params {params}, {args.goals} goals')
            print(f'{"goals":>11} {"median ms":>10} {"p95 ms":>8} {"server RSS MB":>14}')
            medians, rss = [], []
            start = time.perf_counter()
            for first in range(0, args.goals, args.block):
                latencies = []
                for i in range(first, min(first + args.block, args.goals)):
                    t0 = time.perf_counter()
                    result = client.run('move', ('red_cube', 'yellow_cube')[i % 2])
                    latencies.append(time.perf_counter() - t0)
                    if not result.success:
                        raise SystemExit(f'goal {i} failed: {result.error_msg}')
                latencies.sort()
                medians.append(statistics.median(latencies) * 1e3)
                rss.append(rss_mb(server.pid))
                p95 = latencies[int(0.95 * (len(latencies) - 1))] * 1e3
                print(f'{first + 1:>5}-{first + len(latencies):<5} {medians[-1]:>10.2f} '
                      f'{p95:>8.2f} {rss[-1]:>14.1f}', flush=True)
            wall = time.perf_counter() - start
        finally:
            client.close()
            code = server.stop()
    ratio = medians[-1] / medians[0]
    growth = rss[-1] / rss[0] - 1.0
    print(f'{args.goals} goals in {wall:.1f} s; last/first block median latency '
          f'{ratio:.2f} (limit {MAX_LATENCY_RATIO}); server RSS growth after the first '
          f'block {100 * growth:+.1f}% (limit {100 * MAX_RSS_GROWTH:.0f}%); server exit '
          f'code {code}')
    flat = ratio <= MAX_LATENCY_RATIO and growth <= MAX_RSS_GROWTH
    print('flat' if flat else 'NOT flat')
    return 0 if flat else 1


if __name__ == '__main__':
    sys.exit(main())
