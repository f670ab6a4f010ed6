"""Launch-free graph runner: start the ocm nodes from Python, and the end-to-end demo.

    ocm graph --task b --backend physics        # bring the graph up, Ctrl-C stops it
    ocm demo                                     # train, then run the policy over ROS

Node logs (each node's output, and ROS's own log files unless ROS_LOG_DIR is set) go to
``runs/graph/<YYYYmmdd-HHMMSS>/`` for ``ocm graph`` (or ``--log-dir``) and to
``<run folder>/node_logs/`` for ``ocm demo``. The nodes run loopback-only DDS
(`ocm_bringup.dds`) unless ``OCM_DDS=network``.

``demo`` is the project's main job and the paper's pipeline end to end: train a
manipulation-set PPO (MAPPO) policy in the fast abstract environment, then start the
node graph (skill server over the PyBullet UR5, reward node) and run the trained policy
through the same ROS interfaces a real UR5 cell would use: scene from ``SceneState``,
actions as ``ExecuteSkill`` goals, rewards from the reward node's OCM service.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
import sys
import time

_NODE_SERVICES = {
    # node: (package, executable, service that tells it is up)
    'skill_server': ('ocm_skills', 'skill_server', '/ocm/run_skill'),
    'reward_node': ('ocm_learner', 'reward_node', '/ocm/compute_reward'),
}


@dataclass
class GraphConfig:
    """What the graph runs."""

    task: str = 'b'
    """Task of the world and the reward (a..d or a task file)."""
    backend: str = 'physics'
    """Skill backend: 'physics' (PyBullet UR5) or 'abstract'."""
    seed: int = 0
    """Seed of the first object placement."""
    reward: str = 'ocm'
    """Reward of the reward node: 'ocm' or 'linear'."""
    log_dir: str = ''
    """Folder for the nodes' logs; empty: a new ``runs/graph/<timestamp>`` folder."""
    startup_timeout_s: float = 60.0
    """How long to wait for each node's services."""


def default_log_dir(root: Path = Path('runs') / 'graph') -> Path:
    """A new folder ``<root>/<YYYYmmdd-HHMMSS>`` (``_2``, ``_3``, ... if taken)."""
    stamp = time.strftime('%Y%m%d-%H%M%S')
    root.mkdir(parents=True, exist_ok=True)
    for n in range(1, 1000):
        folder = root / (stamp if n == 1 else f'{stamp}_{n}')
        try:
            folder.mkdir()
        except FileExistsError:
            continue
        return folder
    raise RuntimeError(f'no free log folder name under {root}')


class Graph:
    """The ocm nodes as child processes; a context manager that always stops them.

    Args:
        config: what to run; ``config.log_dir`` is where the node logs go.
        env: environment of the nodes (default: this process's), made loopback-only
            by `ocm_bringup.dds.loopback_env` unless it says ``OCM_DDS=network``.
    """

    def __init__(self, config: GraphConfig, env: dict | None = None) -> None:
        from ocm_bringup.dds import loopback_env

        self.config = config
        self.log_dir = Path(config.log_dir) if config.log_dir else default_log_dir()
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = loopback_env(env)
        # ROS's own log files (rcl logging) beside the node output, not in ~/.ros/log.
        self.env.setdefault('ROS_LOG_DIR', str(self.log_dir / 'ros'))
        self.processes = {}

    def start(self, session) -> None:
        """Start every node and wait until its service answers (or raise)."""
        from ocm_bringup.processes import NodeProcess

        params = {
            'skill_server': [f'task:={self.config.task}', f'backend:={self.config.backend}',
                             f'seed:={self.config.seed}'],
            'reward_node': [f'task:={self.config.task}', f'reward:={self.config.reward}'],
        }
        for name, (package, executable, _service) in _NODE_SERVICES.items():
            args = ['--ros-args'] + [a for p in params[name] for a in ('-p', p)]
            cmd = [sys.executable, '-m', 'ocm_bringup.cli', 'run', package, executable, *args]
            self.processes[name] = NodeProcess(cmd, self.env, self.log_dir / f'{name}.log')
        for name, (_package, _executable, service) in _NODE_SERVICES.items():
            self._wait_up(session, name, service)

    def _wait_up(self, session, name: str, service: str) -> None:
        deadline = time.monotonic() + self.config.startup_timeout_s
        process = self.processes[name]
        while time.monotonic() < deadline:
            if not process.alive():
                raise RuntimeError(f'{name} exited during start-up:\n{process.output()}')
            if service in dict(session.node.get_service_names_and_types()):
                return
            time.sleep(0.2)
        raise RuntimeError(f'{name} did not offer {service} within '
                           f'{self.config.startup_timeout_s:.0f} s:\n{process.output()}')

    def check_alive(self) -> None:
        """Raise when a node died (a peer that dies is an error, not a hang)."""
        for name, process in self.processes.items():
            if not process.alive():
                raise RuntimeError(f'node {name} died (exit {process.popen.returncode}); '
                                   f'log: {process.log_path}')

    def stop(self) -> None:
        for process in self.processes.values():
            process.stop()

    def __enter__(self) -> 'Graph':
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def run_policy_over_ros(skills, actor, ckpt, task, seed: int, out=print,
                        recorder=None) -> dict:
    """One episode of a trained policy through the graph's services and action.

    The episode is `ocm_learner.envs.ManipulationEnv` over a `RosBackend`: the same step
    loop, action decoding (`ocm_learner.policy.Policy`) and reward
    (`ocm_core.markov.step_result`) as in the abstract and physics envs, on the scenes the
    skill server reports. The reward node's OCM value for the same scene is printed
    beside it and must agree. ``recorder``: an `ocm_ros.recorder.McapRecorder` that gets
    the episode's scenes, goals, results and rewards (Foxglove opens the file).
    """
    from ocm_core.markov import Outcome
    from ocm_interfaces.action import ExecuteSkill
    from ocm_learner.envs import ManipulationEnv
    from ocm_learner.policy import Policy
    from ocm_ros.ros_backend import RosBackend

    backend = RosBackend(task, skills)
    policy = Policy.from_checkpoint(actor, ckpt)
    env = ManipulationEnv(task, backend=backend, reward=ckpt['reward'])
    obs, info = env.reset(seed=seed)
    # The reward node anchors the target configuration to this episode's initial scene,
    # the one the env sampled and anchored its own target to.
    set_task = skills.set_task(task=str(task.source),
                               initial_scene=backend.initial_scene_msg())
    if not set_task.success:
        raise RuntimeError(f'set_task failed: {set_task.error_msg}')
    if recorder is not None:
        recorder.write('/ocm/scene', backend.scene_msg)
    total, steps, done = 0.0, 0, False
    last_line, repeats = '', 0
    while not done:
        action = policy.act(obs, info, True)
        obs, reward, terminated, truncated, info = env.step(action)
        scored = skills.compute_reward(backend.scene_msg)
        if not scored.success:
            raise RuntimeError(f'compute_reward failed: {scored.error_msg}')
        if abs(info['base_reward'] - scored.reward) > 1e-6:
            raise RuntimeError(f'reward node says {scored.reward}, the core '
                               f"{info['base_reward']}: the target configurations differ")
        total += reward
        steps = info['step']
        skill = info['skill'] or '?'
        object_id = '' if skill == 'arm_init' else task.object_ids[info['object']]
        outcome = info['outcome']
        if recorder is not None:
            recorder.write('/ocm/execute_skill/goal',
                           ExecuteSkill.Goal(skill=skill, object_id=object_id))
            recorder.write('/ocm/execute_skill/result', backend.result_msg)
            recorder.write('/ocm/scene', backend.scene_msg)
            recorder.write('/ocm/compute_reward/response', scored)
        line = (f'{skill:8s} {object_id:16s} '
                f'{"ok" if outcome == Outcome.SUCCESS else Outcome(outcome).name:18s} '
                f'{info["sim_time"]:5.2f} s sim  reward {scored.reward:+8.3f}'
                f'{"  task complete" if info["success"] else ""}')
        if line != last_line:
            if repeats:
                out(f'  ... the same for {repeats} more step(s)')
            out(f'  step {steps:2d}  {line}')
            last_line, repeats = line, 0
        else:
            repeats += 1
        done = terminated or truncated
    if repeats:
        out(f'  ... the same for {repeats} more step(s)')
    return {'seed': seed, 'success': bool(info['success']), 'reward': total, 'steps': steps}


def backend_names() -> list[str]:
    """The skill server's backends: the installed ``ocm.skill_backends`` entry points."""
    from ocm_core.backend import backend_factories

    return sorted(backend_factories())


def _graph_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog='ocm graph', description=__doc__.split('\n\n')[0])
    parser.add_argument('--task', default='b')
    parser.add_argument('--backend', default='physics', choices=backend_names())
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--reward', default='ocm', choices=('ocm', 'linear'))
    parser.add_argument('--log-dir', default='',
                        help='folder for the node logs (default: runs/graph/<timestamp>)')
    args = parser.parse_args(argv)
    from ocm_ros.client import RosSession

    config = GraphConfig(args.task, args.backend, args.seed, args.reward, args.log_dir)
    with RosSession('ocm_graph') as session, Graph(config) as graph:
        graph.start(session)
        print(f'ocm graph up (task {args.task}, {args.backend} backend); logs in '
              f'{graph.log_dir}. Ctrl-C stops it.', flush=True)
        try:
            while True:
                graph.check_alive()
                time.sleep(1.0)
        except KeyboardInterrupt:
            print('stopping the graph', flush=True)
    return 0


def _demo_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog='ocm demo', description='Train in the abstract env, then run the policy on the '
        'simulated UR5 through the ROS graph.')
    parser.add_argument('--task', default='b', help='task a..d (default b: stack yellow on red)')
    parser.add_argument('--algo', default='mappo', choices=('mappo', 'ppo', 'a3c'))
    parser.add_argument('--reward', default='ocm', choices=('ocm', 'linear'))
    parser.add_argument('--seed', type=int, default=0, help='training seed')
    parser.add_argument('--episodes', type=int, default=None,
                        help="training budget in episodes (default: the task's paper budget)")
    parser.add_argument('--run-dir', default='runs/demo',
                        help='run folder; an existing finished run is reused')
    parser.add_argument('--backend', default='physics', choices=backend_names())
    parser.add_argument('--test-episodes', type=int, default=3,
                        help='episodes run over ROS after training')
    parser.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                        help='learner config override (repeatable)')
    args = parser.parse_args(argv)

    from ocm_core.task import load_task
    from ocm_learner.train import evaluate_checkpoint, load_policy, run_training
    from ocm_ros.client import RosSession, SkillClient
    from ocm_ros.recorder import McapRecorder

    overrides = {}
    for item in args.set:
        key, _, value = item.partition('=')
        overrides[key] = value
    task = load_task(args.task)
    run_dir = Path(args.run_dir) / f'{task.name}_{args.algo}_{args.reward}_s{args.seed}'
    print(f'[1/3] training {args.algo} with the {args.reward} reward on {task.name} in the '
          f'abstract environment -> {run_dir}', flush=True)
    run_training(task.name, args.algo, args.reward, args.seed, run_dir,
                 episodes=args.episodes, overrides=_parse_overrides(overrides))
    abstract = evaluate_checkpoint(run_dir, episodes=100, seed=10_000)
    print(f'      abstract env, 100 episodes: success {abstract.success_rate:.0%}, mean '
          f'reward {abstract.mean_reward:.2f}, mean steps {abstract.mean_steps:.1f}',
          flush=True)
    actor, ckpt = load_policy(run_dir)
    print(f'[2/3] starting the ROS graph (skill server with the {args.backend} backend, '
          'reward node)', flush=True)
    results = []
    log_dir = run_dir / 'node_logs'  # the latest ROS run's logs, replaced by the next
    recording = run_dir / 'demo.mcap'  # the deployed episodes, for Foxglove
    with RosSession('ocm_demo') as session, McapRecorder(recording) as recorder, \
            Graph(GraphConfig(task.name, args.backend, 0, args.reward,
                              str(log_dir))) as graph:
        graph.start(session)
        skills = SkillClient(session, processes=graph.processes)
        print(f'[3/3] running the policy over ROS for {args.test_episodes} episodes',
              flush=True)
        for k in range(args.test_episodes):
            seed = 20_000 + k
            print(f' episode {k + 1} (world seed {seed})', flush=True)
            graph.check_alive()
            results.append(run_policy_over_ros(skills, actor, ckpt, task, seed,
                                               out=lambda s: print(s, flush=True),
                                               recorder=recorder))
    wins = sum(r['success'] for r in results)
    print(f'done: {wins}/{len(results)} episodes solved in {args.backend} over ROS; '
          f'node logs in {graph.log_dir}; recording (open in Foxglove) {recording}',
          flush=True)
    return 0 if results else 1


def _parse_overrides(raw: dict) -> dict:
    import yaml

    return {k: yaml.safe_load(v) for k, v in raw.items()}


def _raise_keyboard_interrupt(signum, _frame) -> None:
    # SIGTERM / SIGHUP stop the graph like Ctrl-C does, so the nodes are stopped too.
    raise KeyboardInterrupt(f'signal {signum}')


def main(argv: list[str] | None = None) -> int:
    """``ocm graph ...`` or ``ocm demo ...``."""
    import signal

    from ocm_learner.train import ConfigError

    argv = list(sys.argv[1:] if argv is None else argv)
    command, rest = (argv[0], argv[1:]) if argv else ('graph', [])
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _raise_keyboard_interrupt)
    # Started from a background shell, SIGINT arrives ignored; Ctrl-C must still work.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        if command == 'demo':
            return _demo_main(rest)
        return _graph_main(rest)
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130
    except (ConfigError, FileNotFoundError, ValueError) as err:
        print(f'ocm {command}: {err}', file=sys.stderr)
        return 2
    except RuntimeError as err:
        print(f'ocm {command}: {err}', file=sys.stderr)
        return 1
