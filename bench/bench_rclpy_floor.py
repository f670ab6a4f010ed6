"""The floor of one rclpy service round trip on this machine, none of ocm's code in it.

Issue 10's bars ask for p50 <= 2 ms per round trip and for a learner step over the
abstract graph (three serial round trips: goal, result, reward) within 3 ms of the same
step in-process. This script measures what a round trip costs before any of ocm's code
runs: a `std_srvs/srv/Trigger` server in its own process (an empty request, a reply with
a bool and a short string), called from this process on a free DDS domain with the
loopback-only Fast DDS profile, ``--calls`` calls per combination of

- the server's executor: rclpy's experimental EventsExecutor or the
  SingleThreadedExecutor (the reward and perception nodes' executor; the skill server
  and the sim node spin a MultiThreadedExecutor subclass, not measured here);
- the client's executor (the same two), turned by ``spin_once`` in a spin thread while
  the caller waits on the future, as `ocm_ros.client.RosSession` does (on the
  EventsExecutor).

It prints p50 / p99 / mean in ms and the client's CPU per call. Three such round trips in
a row are what a learner step over the graph cannot go below.

    source scripts/env.sh && python bench/bench_rclpy_floor.py [--calls 2000]
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import subprocess
import sys
import threading
import time

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'tests'))  # harness.domains: a DDS domain nobody else uses

SERVICE = '/floor/trigger'


def make_executor(kind: str):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    return EventsExecutor() if kind == 'events' else SingleThreadedExecutor()


def serve(executor_kind: str) -> None:
    """Serve Trigger until killed (the server process)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from std_srvs.srv import Trigger

    rclpy.init()
    node = rclpy.create_node('floor_server')

    def answer(_request, response):
        response.success = True
        response.message = 'ok'
        return response

    node.create_service(Trigger, SERVICE, answer)
    executor = make_executor(executor_kind)
    executor.add_node(node)
    print('ready', flush=True)
    try:
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # SIGTERM from the measuring process
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def measure(calls: int, client_executor: str) -> tuple[list[float], float]:
    """Round-trip wall times (s) and client CPU s per call for one client executor."""
    import rclpy
    from std_srvs.srv import Trigger

    node = rclpy.create_node(f'floor_client_{client_executor}')
    executor = make_executor(client_executor)
    executor.add_node(node)
    client = node.create_client(Trigger, SERVICE)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    try:
        if not client.wait_for_service(30.0):
            raise SystemExit('the Trigger server did not come up')
        request = Trigger.Request()

        def call():
            future = client.call_async(request)
            done = threading.Event()
            future.add_done_callback(lambda _f: done.set())
            if not done.wait(5.0):
                raise SystemExit('no reply within 5 s')
            return future.result()

        for _ in range(200):  # warm-up: discovery settled, caches filled
            call()
        out = []
        cpu0 = time.process_time()
        for _ in range(calls):
            t0 = time.perf_counter()
            call()
            out.append(time.perf_counter() - t0)
        cpu = (time.process_time() - cpu0) / calls
    finally:
        stop.set()
        spinner.join()
        executor.shutdown()
        node.destroy_node()
    return out, cpu


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--calls', type=int, default=2000)
    parser.add_argument('--serve', choices=('events', 'single'), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.serve:
        serve(args.serve)
        return 0

    import rclpy

    from harness.domains import lease_domain
    from ocm_bringup import dds

    profile = REPO / 'ros2_ws/src/ocm_bringup/config/fastdds_localhost.xml'
    dds.apply_loopback(os.environ, profile)
    load_before = os.getloadavg()
    rows = []
    with lease_domain() as lease:
        env = dds.loopback_env(os.environ, profile)
        env['ROS_DOMAIN_ID'] = str(lease.domain_id)
        os.environ['ROS_DOMAIN_ID'] = str(lease.domain_id)
        rclpy.init()
        try:
            for server_kind in ('events', 'single'):
                server = subprocess.Popen(
                    [sys.executable, __file__, '--serve', server_kind], env=env,
                    stdout=subprocess.PIPE, text=True)
                try:
                    if server.stdout.readline().strip() != 'ready':
                        raise SystemExit('the server process did not start')
                    for client_kind in ('events', 'single'):
                        samples, cpu = measure(args.calls, client_kind)
                        rows.append((server_kind, client_kind, samples, cpu))
                finally:
                    server.terminate()
                    server.wait(10)
        finally:
            rclpy.try_shutdown()
    load_after = os.getloadavg()
    print(f'bench_rclpy_floor: std_srvs/Trigger, {args.calls} calls each; load average '
          f'before {load_before[0]:.2f}, after {load_after[0]:.2f}; {os.cpu_count()} cores')
    print(f'{"server executor":<17}{"client executor":<17}'
          f'{"p50 ms":>8}{"p99 ms":>8}{"mean ms":>9}{"client CPU ms":>15}')
    for server_kind, client_kind, samples, cpu in rows:
        values = np.asarray(samples) * 1e3
        print(f'{server_kind:<17}{client_kind:<17}'
              f'{np.percentile(values, 50):>8.3f}{np.percentile(values, 99):>8.3f}'
              f'{values.mean():>9.3f}{cpu * 1e3:>15.3f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
