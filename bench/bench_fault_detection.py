"""Benchmark: how long a client waits before it notices that its server was killed.

Each trial starts an abstract-backend skill server, freezes it (SIGSTOP: from then on it
neither answers nor announces itself), sends a RunSkill call, and kills the server with
SIGKILL once the request is out. It prints the time from the freeze to the client's
error, per trial and as median and max, for two ways of noticing:

- ``graph``: the client knows only the ROS graph (SkillClient without processes); the
  server is noticed gone when Fast DDS drops its participant (the profile's lease).
- ``process``: the client started the server (SkillClient(processes=...), as ``ocm demo``
  does) and also watches its process.

    source scripts/env.sh
    python bench/bench_fault_detection.py [--trials 5] [--profile other_profile.xml] [--json]

``--profile`` measures another Fast DDS profile (e.g. one without the lease settings, to
see Fast DDS's 20 s default).
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import signal
import statistics
import sys
import tempfile
import threading
import time

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'tests'))


def _trial(session, env: dict, log_dir: Path, mode: str, index: int) -> dict:
    from harness.processes import wait_until
    from ocm_bringup.processes import NodeProcess
    from ocm_interfaces.srv import RunSkill
    from ocm_ros.client import RosCallError, SkillClient

    cmd = [sys.executable, '-m', 'ocm_bringup.cli', 'run', 'ocm_skills', 'skill_server',
           '--ros-args', '-p', 'backend:=abstract', '-p', 'task:=b']
    proc = NodeProcess(cmd, env, log_dir / f'{mode}_{index}.log')
    try:
        client = session._client('service', RunSkill, '/ocm/run_skill')
        if not client.wait_for_service(timeout_sec=60.0):
            raise RuntimeError(f'the skill server did not come up:\n{proc.output()}')
        skills = SkillClient(session, timeout_s=120.0,
                             processes={'skill_server': proc} if mode == 'process' else None)
        outcome: dict = {}

        def call() -> None:
            try:
                skills.run_skill('arm_init')
                outcome['error'] = 'answered'
            except RosCallError as err:
                outcome['error'] = str(err)
            outcome['at'] = time.monotonic()

        proc.signal(signal.SIGSTOP)
        frozen_at = time.monotonic()
        worker = threading.Thread(target=call, daemon=True)
        worker.start()
        wait_until(lambda: client._pending_requests or outcome, 10.0, period_s=0.005)
        proc.signal(signal.SIGKILL)
        worker.join(130.0)
        return {'mode': mode, 'notice_s': outcome['at'] - frozen_at,
                'error': outcome['error']}
    finally:
        proc.stop()
        # Let the graph forget this server before the next trial starts a new one.
        wait_until(lambda: not session._client('service', RunSkill,
                                                '/ocm/run_skill').service_is_ready(),
                   60.0, period_s=0.1)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--trials', type=int, default=5, help='trials per mode')
    parser.add_argument('--modes', default='graph,process')
    parser.add_argument('--profile', default='', help='Fast DDS profile to measure')
    parser.add_argument('--json', action='store_true', help='print one JSON line at the end')
    args = parser.parse_args()

    from harness.domains import lease_domain
    from ocm_bringup import dds

    profile = Path(args.profile).resolve() if args.profile else None
    dds.apply_loopback(os.environ, profile)
    if profile is not None:
        # `ocm run` would put the default profile back; keep this one for the nodes too.
        os.environ[dds.OPT_OUT_VARIABLE] = dds.OPT_OUT_VALUE
    modes = [m for m in args.modes.split(',') if m]
    rows = []
    with lease_domain() as lease, tempfile.TemporaryDirectory(prefix='bench_fault_') as tmp:
        os.environ['ROS_DOMAIN_ID'] = str(lease.domain_id)
        env = dict(os.environ, ROS_LOG_DIR=str(Path(tmp) / 'ros'))
        from ocm_ros.client import RosSession

        with RosSession('bench_fault_detection') as session:
            for mode in modes:
                for i in range(args.trials):
                    row = _trial(session, env, Path(tmp), mode, i)
                    rows.append(row)
                    print(f'{mode:8s} trial {i + 1}: noticed after {row["notice_s"]:5.2f} s: '
                          f'{row["error"]}', flush=True)
    print(f'profile: {os.environ["FASTDDS_DEFAULT_PROFILES_FILE"]}')
    summary = {}
    for mode in modes:
        times = [r['notice_s'] for r in rows if r['mode'] == mode]
        summary[mode] = {'trials': len(times), 'median_s': statistics.median(times),
                         'max_s': max(times)}
        print(f'{mode:8s} time to notice a killed server: median {statistics.median(times):.2f}'
              f' s, max {max(times):.2f} s over {len(times)} trials')
    if args.json:
        print(json.dumps(summary))
    return 0


if __name__ == '__main__':
    sys.exit(main())
