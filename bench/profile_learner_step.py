"""Where the client's time of one learner step over the graph goes (issue 10).

Starts a skill server (abstract backend, so only ROS is measured) and a reward node on a
free DDS domain with the loopback-only profile, as bench/bench_graph.py does, and builds
the learner node's client: a node with a `NodeSession`, spun by an executor in a
background thread (``--executor``: 'single', a SingleThreadedExecutor's ``spin()`` as
`ocm_learner.learner_node.main` did; 'events', rclpy's EventsExecutor turned by
``spin_once(timeout)``, as `RosSession` and now the learner node's `Spinner` do), and a
``SkillClient(goals_via_services=True)``; its `RosBackend` resolves ``skill_call`` 'auto'
to RunSkill calls on this abstract server, as the learner node's does.
Over it, ``RosManipulationEnv(TASK, RosBackend(TASK, lean), lean)`` runs:

1. ``--steps`` steps without a profiler, per executor: the wall time per step (mean,
   p50, p99), the process's CPU per step (all threads: the step's thread and the spin
   thread) and the step thread's own CPU per step;
2. ``--steps`` steps under cProfile (the step's thread only; the spin thread's callbacks
   are not in it): the top functions by cumulative and by own time, and the time per
   step of the step's parts (RunSkill or ExecuteSkill, ComputeReward, the scene conversion, the
   reward check, the env's bookkeeping), by the wall clock or (``--timer cpu``) by the
   step thread's CPU clock;
3. ``--steps`` steps with the main parts timed by wrappers instead (wall and the step
   thread's CPU per step, without the profiler's overhead).

    source scripts/env.sh && python bench/profile_learner_step.py [--steps 500] \\
        [--executor single|events|both] [--top 25] [--timer wall|cpu] [--no-profile]
"""
from __future__ import annotations

import argparse
import cProfile
import io
import os
from pathlib import Path
import pstats
import sys
import tempfile
import threading
import time

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'tests'))  # harness.domains: a DDS domain nobody else uses

TASK = 'b'

#: The parts of a step reported per step: (label, file suffix ('~': a built-in), function
#: name[:the function, to tell methods of one name apart]); the cumulative time of each
#: under cProfile, per step (parts nest: see the indents).
PARTS = (
    ('EpisodeSeededEnv.step (whole step)', 'ocm_learner/learner_node.py',
     'step:EpisodeSeededEnv.step'),
    ('  ManipulationEnv.step (goal, bookkeeping)', 'ocm_learner/envs/manipulation_env.py',
     'step'),
    ('    RosBackend.execute', 'ocm_ros/ros_backend.py', 'execute'),
    ('      SkillClient.execute (ExecuteSkill goal)', 'ocm_ros/client.py', 'execute'),
    ('      SkillClient.run_skill (RunSkill call)', 'ocm_ros/client.py', 'run_skill'),
    ('      RosBackend._take (SceneState -> Scene)', 'ocm_ros/ros_backend.py', '_take'),
    ('    markov.step_result (core reward, done)', 'ocm_core/markov.py', 'step_result'),
    ('    ManipulationEnv.action_mask', 'ocm_learner/envs/manipulation_env.py',
     'action_mask'),
    ('    ManipulationEnv.observe', 'ocm_learner/envs/manipulation_env.py', 'observe'),
    ('  RosManipulationEnv.score (reward node, checks)', 'ocm_learner/learner_node.py',
     'score'),
    ('    SkillClient.compute_reward', 'ocm_ros/client.py', 'compute_reward'),
    ('    SkillClient.start_compute_reward (sent early)', 'ocm_ros/client.py',
     'start_compute_reward'),
    ('wait_future (2 round trips a step: RunSkill, reward; 3 with goals)',
     'ocm_ros/client.py', 'wait_future'),
    ('  threading.Event.wait (blocked on the answer)', 'threading.py',
     'wait:threading.Event.wait'),
    ('ServerWatch (server still there?)', 'ocm_ros/client.py', '__call__'),
    ('rclpy Client.call_async', 'rclpy/client.py', 'call_async'),
    ('  rcl send_request (serialise, DDS write)', '~', 'send_request'),
)


def choose(rng: np.random.Generator, mask: np.ndarray) -> np.ndarray:
    """A uniformly drawn valid (skill, object) action of a (4, N) mask."""
    valid = np.argwhere(np.asarray(mask, bool).reshape(4, -1))
    return valid[rng.integers(len(valid))].astype(np.int64)


def run_steps(env, steps: int, first_seed: int = 1000) -> np.ndarray:
    """(steps, 3): wall, process CPU and this thread's CPU (s) of ``steps`` env.step calls
    over seeded episodes (resets not timed)."""
    rng = np.random.default_rng(0)
    seed = first_seed
    _obs, info = env.reset(seed=seed)
    out = []
    while len(out) < steps:
        action = choose(rng, info['action_mask'])
        t0, c0, h0 = time.perf_counter(), time.process_time(), time.thread_time()
        _obs, _r, term, trunc, info = env.step(action)
        out.append((time.perf_counter() - t0, time.process_time() - c0,
                    time.thread_time() - h0))
        if term or trunc:
            seed += 1
            _obs, info = env.reset(seed=seed)
    return np.asarray(out)


class LearnerClient:
    """The learner node's client in this process: a node spun in a background thread by
    ``executor`` ('single': ``SingleThreadedExecutor.spin()``; 'events': EventsExecutor
    ``spin_once(0.1)`` in a loop), a `NodeSession` and a lean `SkillClient` on it."""

    def __init__(self, domain_id: int, executor: str, name: str) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        from ocm_ros.client import EXECUTORS, NodeSession, SkillClient

        self.kind = executor
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = Node(name, context=self.context)
        if executor == 'single':
            self.executor = SingleThreadedExecutor(context=self.context)
        else:
            self.executor = EXECUTORS[executor](self.context)
        self.executor.add_node(self.node)
        self.stopping = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        self.session = NodeSession(self.node)
        self.skills = SkillClient(self.session, timeout_s=30.0, goals_via_services=True)

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            if self.kind == 'single':
                self.executor.spin()
            else:
                while not self.stopping.is_set() and self.context.ok():
                    self.executor.spin_once(timeout_sec=0.1)
        except ExternalShutdownException:
            pass

    def close(self) -> None:
        self.session.close()
        self.stopping.set()
        if self.kind == 'single':
            self.executor.shutdown(timeout_sec=2.0)
            self.thread.join(timeout=5.0)
        else:  # the EventsExecutor: join the spin thread first (client.py's doc)
            self.thread.join(timeout=5.0)
            self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        self.context.try_shutdown()


def make_env(skills):
    from ocm_learner.learner_node import RosManipulationEnv
    from ocm_ros.ros_backend import RosBackend

    return RosManipulationEnv(TASK, RosBackend(TASK, skills), skills)


def measure(skills, steps: int) -> dict[str, float]:
    """Wall and CPU per step of ``steps`` steps, after a warm-up."""
    env = make_env(skills)
    run_steps(env, 50, first_seed=500)  # warm-up
    times = run_steps(env, steps) * 1e3
    walls = times[:, 0]
    return {'mean': float(walls.mean()), 'p50': float(np.percentile(walls, 50)),
            'p99': float(np.percentile(walls, 99)), 'cpu': float(times[:, 1].mean()),
            'thread cpu': float(times[:, 2].mean())}


def _first_line(dotted: str) -> str:
    """The first line of a function named ``module-level name.attr``, as a string."""
    from ocm_learner import learner_node

    scope = {'EpisodeSeededEnv': learner_node.EpisodeSeededEnv, 'threading': threading}
    head, *rest = dotted.split('.')
    obj = scope[head]
    for attr in rest:
        obj = getattr(obj, attr)
    return str(obj.__code__.co_firstlineno)


#: The parts timed without the profiler (`timed_parts`): (label, module:class, attribute);
#: they nest as the indents say.
TIMED_PARTS = (
    ('EpisodeSeededEnv.step (whole step)', 'ocm_learner.learner_node:EpisodeSeededEnv',
     'step'),
    ('  SkillClient.execute (ExecuteSkill goal)', 'ocm_ros.client:SkillClient', 'execute'),
    ('  SkillClient.run_skill (RunSkill call)', 'ocm_ros.client:SkillClient', 'run_skill'),
    ('  RosBackend._take (SceneState -> Scene)', 'ocm_ros.ros_backend:RosBackend', '_take'),
    ('  markov.step_result (core reward, done)', 'ocm_core.markov:', 'step_result'),
    ('  ManipulationEnv.action_mask', 'ocm_learner.envs.manipulation_env:ManipulationEnv',
     'action_mask'),
    ('  ManipulationEnv.observe', 'ocm_learner.envs.manipulation_env:ManipulationEnv',
     'observe'),
    ('  SkillClient.compute_reward', 'ocm_ros.client:SkillClient', 'compute_reward'),
    ('  SkillClient.start_compute_reward (sent early)', 'ocm_ros.client:SkillClient',
     'start_compute_reward'),
    ('rclpy Client.call_async (all requests)', 'rclpy.client:Client', 'call_async'),
)


def timed_parts(skills, steps: int) -> str:
    """Wall and step-thread CPU per step of each of `TIMED_PARTS`, by wrappers around
    them (about 1 µs each) instead of a profiler."""
    import functools
    import importlib

    env = make_env(skills)
    run_steps(env, 50, first_seed=500)
    totals = {label: [0.0, 0.0, 0] for label, _owner, _attr in TIMED_PARTS}
    patched = []

    def wrap(label, func):
        @functools.wraps(func)
        def timed(*args, **kwargs):
            t0, c0 = time.perf_counter(), time.thread_time()
            try:
                return func(*args, **kwargs)
            finally:
                row = totals[label]
                row[0] += time.perf_counter() - t0
                row[1] += time.thread_time() - c0
                row[2] += 1
        return timed

    for label, owner, attr in TIMED_PARTS:
        module, _, cls = owner.partition(':')
        target = importlib.import_module(module)
        if cls:
            target = getattr(target, cls)
        original = target.__dict__[attr]
        patched.append((target, attr, original))
        setattr(target, attr, wrap(label, original))
    try:
        rng = np.random.default_rng(0)
        seed = 1000
        _obs, info = env.reset(seed=seed)
        done = 0
        while done < steps:
            action = choose(rng, info['action_mask'])
            _obs, _r, term, trunc, info = env.step(action)
            done += 1
            if term or trunc:
                seed += 1
                before = {k: list(v) for k, v in totals.items()}
                _obs, info = env.reset(seed=seed)
                totals.update(before)  # the reset's calls do not count
    finally:
        for target, attr, original in reversed(patched):
            setattr(target, attr, original)
    lines = [f'per step, timed by wrappers, no profiler ({steps} steps, resets left out):',
             f'  {"part":<50}{"wall ms":>9}{"CPU ms":>9}{"calls":>7}']
    for label, (wall, cpu, calls) in totals.items():
        lines.append(f'  {label:<50}{wall / steps * 1e3:>9.3f}{cpu / steps * 1e3:>9.3f}'
                     f'{calls / steps:>7.1f}')
    return '\n'.join(lines)


def profile(skills, steps: int, top: int, timer: str) -> str:
    """The cProfile report of ``steps`` steps (the step thread only), timed by the wall
    clock or by the thread's CPU clock (``timer`` 'wall' / 'cpu': no blocked time)."""
    env = make_env(skills)
    run_steps(env, 50, first_seed=500)
    profiler = cProfile.Profile(time.thread_time if timer == 'cpu' else time.perf_counter)
    profiler.enable()
    run_steps(env, steps)
    profiler.disable()
    stats = pstats.Stats(profiler)
    lines = [f'per step, under cProfile ({timer} time; {steps} steps; resets are in the '
             'totals but not in these parts):']
    for label, suffix, func in PARTS:
        func, _, owner = func.partition(':')
        line = _first_line(owner) if owner else ''
        rows = [value for (path, first, name), value in stats.stats.items()
                if (func in name if suffix == '~' else name == func
                    and path.endswith(suffix) and line in ('', str(first)))]
        total, calls = sum(r[3] for r in rows), sum(r[1] for r in rows)
        lines.append(f'  {label:<52}{total / steps * 1e3:8.3f} ms  ({calls / steps:.1f} '
                     'calls/step)')
    for key in ('cumulative', 'tottime'):
        out = io.StringIO()
        pstats.Stats(profiler, stream=out).strip_dirs().sort_stats(key).print_stats(top)
        text = out.getvalue()
        lines.append(f'--- top {top} by {key} ---')
        lines.append(text[text.find('   ncalls'):].rstrip())
    return '\n'.join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--steps', type=int, default=500)
    parser.add_argument('--executor', choices=('single', 'events', 'both'), default='both')
    parser.add_argument('--top', type=int, default=25)
    parser.add_argument('--timer', choices=('wall', 'cpu'), default='wall',
                        help="cProfile's clock: wall time, or the step thread's CPU time")
    parser.add_argument('--no-profile', action='store_true', help='timings only')
    args = parser.parse_args(argv)
    kinds = ('single', 'events') if args.executor == 'both' else (args.executor,)

    from harness.domains import lease_domain
    from ocm_bringup import dds
    from ocm_bringup.processes import node_command, NodeProcess
    from ocm_interfaces.srv import ComputeReward, ResetWorld

    profile_file = REPO / 'ros2_ws/src/ocm_bringup/config/fastdds_localhost.xml'
    dds.apply_loopback(os.environ, profile_file)
    load_before = os.getloadavg()
    timings, parts, reports = {}, {}, {}
    with lease_domain() as lease, tempfile.TemporaryDirectory(prefix='ocm_prof_') as tmp:
        env = dds.loopback_env(os.environ, profile_file)
        env.update(ROS_DOMAIN_ID=str(lease.domain_id), ROS_LOG_DIR=tmp)

        def start(package, executable, *params):
            return NodeProcess(node_command(package, executable, params=params), env,
                               Path(tmp) / f'{executable}.log')

        server = start('ocm_skills', 'skill_server', 'backend:=abstract', f'task:={TASK}')
        reward = start('ocm_learner', 'reward_node', f'task:={TASK}')
        try:
            for kind in kinds:
                client = LearnerClient(lease.domain_id, kind, f'profile_{kind}')
                try:
                    for srv, name in ((ResetWorld, '/ocm/reset_world'),
                                      (ComputeReward, '/ocm/compute_reward')):
                        if not client.session._client('service', srv,
                                                      name).wait_for_service(60.0):
                            raise SystemExit(f'{name} did not come up:\n{server.output()}\n'
                                             f'{reward.output()}')
                    timings[kind] = measure(client.skills, args.steps)
                    parts[kind] = timed_parts(client.skills, args.steps)
                    if not args.no_profile:
                        reports[kind] = profile(client.skills, args.steps, args.top,
                                                args.timer)
                finally:
                    client.close()
        finally:
            server.stop()
            reward.stop()
    load_after = os.getloadavg()
    print(f'profile_learner_step: abstract backend, task {TASK}, {args.steps} steps; load '
          f'average before {load_before[0]:.2f} {load_before[1]:.2f}, after '
          f'{load_after[0]:.2f} {load_after[1]:.2f}; {os.cpu_count()} cores')
    for kind in timings:
        print(f'===== executor {kind} =====')
        if kind in reports:
            print(reports[kind])
        print(parts[kind])
    print(f'{"executor":<10}{"wall mean":>11}{"p50":>8}{"p99":>8}{"process CPU":>13}'
          f'{"step-thread CPU":>17}   (ms per step, no profiler)')
    for kind, t in timings.items():
        print(f'{kind:<10}{t["mean"]:>11.2f}{t["p50"]:>8.2f}{t["p99"]:>8.2f}{t["cpu"]:>13.2f}'
              f'{t["thread cpu"]:>17.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
