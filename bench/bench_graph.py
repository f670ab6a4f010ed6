"""The node graph's call latencies and memory, side by side in one run (issue 10).

Starts a skill server (abstract backend, so only ROS is measured) and a reward node on a
free DDS domain with the loopback-only profile, and measures through
`ocm_ros.client.SkillClient` (the learner node's client):

- ``ComputeReward`` round trip, ``RunSkill`` round trip, ``ExecuteSkill`` action round
  trip (goal, acceptance, result) through an rclpy ActionClient and through the
  action's services (`RosSession.send_goal` ``via_services``, as the learner node sends
  them): ``--calls`` calls each, p50 / p99;
- one learner-style step over the graph (`RosManipulationEnv.step`: the skill as the
  learner node runs it on an abstract server, one RunSkill call (`RosBackend`
  ``skill_call`` 'auto'), with its ComputeReward sent as the answer comes in, then the
  env's own bookkeeping) against the same step of an in-process `ManipulationEnv` on the
  abstract backend, same episodes and actions; and the same step with the skill as an
  ExecuteSkill goal (``skill_call`` 'action'), in alternating blocks with the first;
- the RSS growth (/proc/<pid>/status VmRSS) of the reward node over ``--reward-calls``
  reward calls and of the skill server over ``--calls`` skill calls, each measured
  from after a warm-up.

It prints the issue's bars next to the numbers (round trips p50 <= 2 ms and p99 <= 5 ms;
graph step <= in-process step + 3 ms; RSS growth < 5 %) and exits 1 when one is missed.
``--executor`` chooses the client session's executor ('single', 'multi' or 'events':
rclpy's experimental EventsExecutor), to see what it costs; ``--server-param`` passes
skill-server parameters (e.g. ``result_timeout_s:=1.0``: every goal-status message lists
every goal whose result the server still keeps, and the client converts each such
message to Python, about 18 µs per goal listed). The client's CPU time per call is
printed next to the wall-clock times.

    source scripts/env.sh && python bench/bench_graph.py [--calls 1000] \\
        [--reward-calls 10000] [--executor events|single|multi] \\
        [--server-param NAME:=VALUE] [--without-reward]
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

TASK = 'b'
ROUND_TRIP_P50_MS = 2.0
ROUND_TRIP_P99_MS = 5.0
STEP_EXTRA_MS = 3.0
RSS_GROWTH = 0.05
#: Seconds until a finished goal's kept result has expired on the skill server (its
#: result_timeout_s, 2 s, and a margin).
KEPT_RESULT_S = 2.5


def rss_kb(pid: int) -> int:
    """VmRSS of a process (kB), from /proc."""
    with open(f'/proc/{pid}/status') as f:
        for line in f:
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    raise RuntimeError(f'no VmRSS for pid {pid}')


def percentiles_ms(samples: list[float]) -> tuple[float, float]:
    """(p50, p99) of durations in seconds, in ms."""
    values = np.asarray(samples) * 1e3
    return float(np.percentile(values, 50)), float(np.percentile(values, 99))


#: CPU seconds this process used per call, by row (less sensitive to the machine's load
#: than the wall clock: what the client itself costs).
CLIENT_CPU: dict[str, float] = {}


def timed(call, n: int, name: str | None = None) -> list[float]:
    out = []
    cpu0 = time.process_time()
    for i in range(n):
        t0 = time.perf_counter()
        call(i)
        out.append(time.perf_counter() - t0)
    if name is not None:
        CLIENT_CPU[name] = (time.process_time() - cpu0) / max(n, 1)
    return out


def choose(rng: np.random.Generator, mask: np.ndarray) -> np.ndarray:
    """A uniformly drawn valid (skill, object) action of a (4, N) mask."""
    valid = np.argwhere(np.asarray(mask, bool).reshape(4, -1))
    return valid[rng.integers(len(valid))].astype(np.int64)


def step_times(env, steps: int, first_seed: int = 1000) -> list[float]:
    """Wall time of ``steps`` env.step calls over seeded episodes (resets not timed)."""
    rng = np.random.default_rng(0)
    seed = first_seed
    _obs, info = env.reset(seed=seed)
    out = []
    while len(out) < steps:
        action = choose(rng, info['action_mask'])
        t0 = time.perf_counter()
        _obs, _r, term, trunc, info = env.step(action)
        out.append(time.perf_counter() - t0)
        if term or trunc:
            seed += 1
            _obs, info = env.reset(seed=seed)
    return out


def scene_costs(scene_msg, task, n: int) -> dict[str, float]:
    """Mean µs of what every answer carrying a SceneState costs in Python: serialise
    and deserialise it (the ExecuteSkill result that carries it), and turn it into the
    task-ordered `Scene` (`RosBackend._take`)."""
    from rclpy.serialization import deserialize_message, serialize_message

    from ocm_core.backend import scene_in_task_order
    from ocm_interfaces.action import ExecuteSkill
    from ocm_ros.msg_conversions import msg_to_scene

    result = ExecuteSkill.Result(success=True, scene=scene_msg)
    kind = type(result)
    data = serialize_message(result)

    def mean_us(call) -> float:
        t0 = time.perf_counter()
        for _ in range(n):
            call()
        return (time.perf_counter() - t0) / n * 1e6

    return {'serialise ExecuteSkill result': mean_us(lambda: serialize_message(result)),
            'deserialise ExecuteSkill result': mean_us(lambda: deserialize_message(data,
                                                                                   kind)),
            'SceneState -> Scene (task order)': mean_us(
                lambda: scene_in_task_order(task, msg_to_scene(scene_msg))),
            'result size (bytes)': float(len(data))}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--calls', type=int, default=1000)
    parser.add_argument('--reward-calls', type=int, default=10000)
    parser.add_argument('--executor', choices=('single', 'multi', 'events'), default='events')
    parser.add_argument('--abstract-world', choices=('skill_server', 'sim_node'),
                        default='skill_server',
                        help="who owns the abstract world: the skill server's abstract "
                        'backend, or sim_node backend:=abstract behind perception_node '
                        '(skill server backend graph_abstract)')
    parser.add_argument('--without-reward', action='store_true',
                        help='a bound, not the learner: the graph steps skip their '
                        "ComputeReward (the core's reward stands in), to see what the "
                        'skill call and the env cost alone')
    parser.add_argument('--server-param', action='append', default=[],
                        help='extra skill-server parameter, e.g. result_timeout_s:=1.0')
    args = parser.parse_args(argv)

    from harness.domains import lease_domain
    from ocm_bringup import dds
    from ocm_bringup.processes import node_command, NodeProcess
    from ocm_interfaces.srv import ComputeReward, ResetWorld
    from ocm_learner.envs import ManipulationEnv
    from ocm_learner.learner_node import RosManipulationEnv
    from ocm_ros.client import RosSession, SkillClient
    from ocm_ros.ros_backend import RosBackend

    profile = REPO / 'ros2_ws/src/ocm_bringup/config/fastdds_localhost.xml'
    dds.apply_loopback(os.environ, profile)
    load_before = os.getloadavg()
    with lease_domain() as lease, tempfile.TemporaryDirectory(prefix='ocm_bench_') as tmp:
        env = dds.loopback_env(os.environ, profile)
        env.update(ROS_DOMAIN_ID=str(lease.domain_id), ROS_LOG_DIR=tmp)

        def start(package, executable, *params):
            return NodeProcess(node_command(package, executable, params=params), env,
                               Path(tmp) / f'{executable}.log')

        devices = []
        if args.abstract_world == 'sim_node':
            devices = [start('ocm_sim', 'sim_node', 'backend:=abstract', f'task:={TASK}'),
                       start('ocm_perception', 'perception_node', f'task:={TASK}')]
        server = start('ocm_skills', 'skill_server',
                       'backend:=' + ('graph_abstract' if devices else 'abstract'),
                       f'task:={TASK}', *args.server_param)
        reward = start('ocm_learner', 'reward_node', f'task:={TASK}')
        sessions = []

        def new_session(name):
            sessions.append(RosSession(name, domain_id=lease.domain_id,
                                       executor=args.executor))
            return sessions[-1]

        try:
            session = new_session('bench_graph')
            for srv, name in ((ResetWorld, '/ocm/reset_world'),
                              (ComputeReward, '/ocm/compute_reward')):
                if not session._client('service', srv, name).wait_for_service(60.0):
                    raise SystemExit(f'{name} did not come up:\n{server.output()}\n'
                                     f'{reward.output()}')
            skills = SkillClient(session, timeout_s=30.0)
            deadline = time.monotonic() + 60.0
            while not (reply := skills.reset_world(seed=1)).success:
                if time.monotonic() > deadline:  # the graph backend waits for its peers
                    raise SystemExit(f'no reset: {reply.error_msg}\n{server.output()}')
                time.sleep(0.5)
            scene = reply.scene
            skills.set_task(task=TASK, initial_scene=scene)
            objects = ('red_cube', 'yellow_cube')

            # Warm-up: every client and server path, then memory baselines.
            for i in range(100):
                skills.compute_reward(scene)
                skills.run_skill('move', objects[i % 2])
                skills.execute('move', objects[i % 2])
            reward_rss0 = rss_kb(reward.pid)
            rows = {}
            rows['ComputeReward'] = timed(lambda i: skills.compute_reward(scene), args.calls,
                                          'ComputeReward')
            rest = args.reward_calls - args.calls
            timed(lambda i: skills.compute_reward(scene), max(0, rest))
            reward_rss1 = rss_kb(reward.pid)
            server_rss0 = rss_kb(server.pid)
            rows['RunSkill'] = timed(lambda i: skills.run_skill('move', objects[i % 2]),
                                     args.calls, 'RunSkill')
            rows['ExecuteSkill'] = timed(lambda i: skills.execute('move', objects[i % 2]),
                                         args.calls, 'ExecuteSkill')
            # The learner node's client, alone in this process: an ActionClient alive
            # anywhere in it would still take and convert every goal-status message.
            sessions.pop().close()
            lean = SkillClient(new_session('bench_graph_lean'), timeout_s=30.0,
                               goals_via_services=True)
            for i in range(100):
                lean.execute('move', objects[i % 2])
            rows['ExecuteSkill via services'] = timed(
                lambda i: lean.execute('move', objects[i % 2]), args.calls,
                'ExecuteSkill via services')
            server_rss1 = rss_kb(server.pid)

            env_class = RosManipulationEnv
            if args.without_reward:
                class env_class(RosManipulationEnv):  # noqa: N801 - a bench's stand-in
                    def _start_scoring(self, scene):
                        pass

                    def score(self, reward, info):
                        return float(info['base_reward']) + float(info['penalty'])
            graph_env = env_class(TASK, RosBackend(TASK, lean), lean)
            goal_env = env_class(TASK, RosBackend(TASK, lean, skill_call='action'), lean)
            local_env = ManipulationEnv(TASK, backend='abstract')
            step_times(graph_env, 20)  # warm-up
            step_times(goal_env, 20)
            # 'auto' resolved at the first reset: RunSkill on the skill server's abstract
            # world, goals on --abstract-world sim_node (its server's backend is
            # graph_abstract).
            graph_call = graph_env.backend.skill_call
            # Alternating blocks: this host's speed drifts within a run. Each RunSkill
            # block waits out the kept results of the goals before it: their expiry (one
            # timer callback and status message each) would run inside its steps, which a
            # learner on RunSkill calls never pays.
            graph_steps, goal_steps, local_steps = [], [], []
            block = max(1, args.calls // 4)
            for first in range(0, args.calls, block):
                n = min(block, args.calls - first)
                time.sleep(KEPT_RESULT_S)
                graph_steps += step_times(graph_env, n, first_seed=1000 + first)
                goal_steps += step_times(goal_env, n, first_seed=1000 + first)
                local_steps += step_times(local_env, n, first_seed=1000 + first)
            costs = scene_costs(scene, local_env.task, args.calls)
        finally:
            for session in sessions:
                session.close()
            server.stop()
            reward.stop()
            for device in devices:
                device.stop()
    load_after = os.getloadavg()

    if args.without_reward:
        print('--without-reward: the graph steps below make no ComputeReward call (a '
              "bound, not the learner node's step)")
    print(f'bench_graph: abstract backend (world: {args.abstract_world}), task {TASK}, '
          f'{args.calls} calls each, client '
          f'executor {args.executor}, skill server params {args.server_param or "default"}; '
          f'load average before {load_before[0]:.2f} '
          f'{load_before[1]:.2f} {load_before[2]:.2f}, after {load_after[0]:.2f} '
          f'{load_after[1]:.2f} {load_after[2]:.2f}; {os.cpu_count()} cores')
    ok = True
    print(f'{"call":<34}{"p50 ms":>9}{"p99 ms":>9}{"mean ms":>9}{"client CPU ms":>15}'
          '   bar')
    for name, samples in rows.items():
        p50, p99 = percentiles_ms(samples)
        met = p50 <= ROUND_TRIP_P50_MS and p99 <= ROUND_TRIP_P99_MS
        ok &= met
        mean = np.mean(samples) * 1e3
        print(f'{name:<34}{p50:>9.2f}{p99:>9.2f}{mean:>9.2f}'
              f'{CLIENT_CPU[name] * 1e3:>15.2f}   p50 <= {ROUND_TRIP_P50_MS:g}, '
              f'p99 <= {ROUND_TRIP_P99_MS:g}: {"met" if met else "MISSED"}')
    g50, g99 = percentiles_ms(graph_steps)
    l50, l99 = percentiles_ms(local_steps)
    g_mean, l_mean = np.mean(graph_steps) * 1e3, np.mean(local_steps) * 1e3
    met = g_mean <= l_mean + STEP_EXTRA_MS
    kind = 'RunSkill calls' if graph_call == 'service' else 'goals'
    if args.without_reward:  # not the learner's step: no verdict on the bar
        verdict = 'no ComputeReward: a bound, not judged'
        step_name, how = 'step over the graph, no reward', 'no ComputeReward'
    else:
        ok &= met
        verdict = f'bar +{STEP_EXTRA_MS:g} ms: {"met" if met else "MISSED"}'
        step_name, how = 'learner step over the graph', 'as the learner node sends them'
    print(f'{step_name:<34}{g50:>9.2f}{g99:>9.2f}{g_mean:>9.2f}'
          f'   skills as {kind} (skill_call auto, {how})')
    a50, a99 = percentiles_ms(goal_steps)
    a_mean = np.mean(goal_steps) * 1e3
    print(f'{"  the same, skills as goals":<34}{a50:>9.2f}{a99:>9.2f}{a_mean:>9.2f}'
          f'   graph mean {a_mean - l_mean:+.2f} ms (not a bar: skill_call:=action)')
    print(f'{"same step in-process (abstract)":<34}{l50:>9.3f}{l99:>9.3f}{l_mean:>9.3f}'
          f'   graph mean {g_mean - l_mean:+.2f} ms ({g_mean / l_mean:.0f}x), {verdict}')
    for name, calls, before, after in (
            ('reward node', args.reward_calls, reward_rss0, reward_rss1),
            ('skill server', 3 * args.calls, server_rss0, server_rss1)):
        growth = after / before - 1.0
        met = growth < RSS_GROWTH
        ok &= met
        print(f'RSS {name:<13} over {calls:>6} calls: {before / 1024:7.1f} MB -> '
              f'{after / 1024:7.1f} MB ({100 * growth:+.2f} %), bar < '
              f'{100 * RSS_GROWTH:g} %: {"met" if met else "MISSED"}')
    print('where the time goes (in this process, mean per call): ' + '; '.join(
        f'{name} {value:.0f}' + ('' if 'bytes' in name else ' µs')
        for name, value in costs.items()))
    print('all bars met' if ok else 'some bars MISSED')
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
