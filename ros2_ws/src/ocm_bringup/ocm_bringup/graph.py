"""Launch-free graph runner: the whole ocm node graph as supervised processes, and the demo.

    ocm graph --task b --mode train --backend abstract --episodes 50   # train over ROS
    ocm graph --task b --mode deploy --checkpoint runs/x/... --backend physics
    ocm graph --task b --mode idle                                       # Ctrl-C stops it
    ocm demo                                                             # the main job

The graph (`graph_nodes`, the one table the runner and docker/launch/ocm_graph.launch.py
both build from), in start order:

- ``sim_node`` (ocm_sim): the PyBullet UR5 cell, camera detections, arm driver interfaces;
- ``perception_node`` (ocm_perception): detections -> latched ``ocm/perception/scene``;
- ``skill_server`` (ocm_skills): the skills; on the physics graph with
  ``GraphConfig.skill_backend`` (``graph``: over sim_node's trajectory and suction
  interfaces and perception's scene, once that backend is installed, else ``physics``);
- ``reward_node`` (ocm_learner): OCM over ``ocm/compute_reward``;
- ``learner_node`` (ocm_learner): trains (``mode train``) or deploys a checkpoint
  (``mode deploy``); absent in ``mode idle``.

On the abstract backend (the paper's virtual environment) ``GraphConfig.abstract_world``
says who owns the abstract world: ``skill_server`` (default; no sim_node and no
perception_node, the skill server's abstract backend owns it: the fewest round trips,
and transitions identical to in-process training) or ``sim_node`` (``sim_node
backend:=abstract`` owns it and publishes its detections and arm state, perception builds
the scene, and the skill server's ``graph_abstract`` backend asks the sim node for each
transition: the physics graph's shape at the abstract model's speed).

The runner waits until every node is ready (its services and action servers offered, the
first scene received), prints progress (a progress bar of the learner's episode reports
in training, one line per episode in deploy), and supervises the nodes
(`ocm_bringup.supervisor.Supervisor`): a node that dies is restarted with the same
parameters after a backoff, a bounded number of times; the learner, restarted, resumes
from its checkpoint. It exits when the learner is done (0), when a node fails for good
(1), or on Ctrl-C / SIGTERM (130), and stops every node first.

Node logs (each node's output, and ROS's own log files unless ROS_LOG_DIR is set) go to
``runs/graph/<YYYYmmdd-HHMMSS>/`` for ``ocm graph`` (or ``--log-dir``) and to
``<run folder>/node_logs/`` for ``ocm demo``. The nodes run loopback-only DDS
(`ocm_bringup.dds`) unless ``OCM_DDS=network``.

``demo`` is the project's main job, the paper's pipeline end to end: train a
manipulation-set PPO (MAPPO) policy in the fast abstract environment (in this process),
then bring the graph up on the PyBullet UR5 and deploy the policy through the learner node
for several seeded episodes, printing every skill call with its outcome, time and reward
and recording the episodes to MCAP.
"""
from __future__ import annotations

import argparse
import contextlib
from dataclasses import dataclass, field
import json
from pathlib import Path
import queue
import re
import sys
import time

MODES = ('train', 'deploy', 'idle')
#: The learner's ``skill_call`` values (`ocm_ros.ros_backend.SKILL_CALLS`, spelled out
#: here: that module's imports cost the launch file and ``--help`` about 0.4 s).
SKILL_CALLS = ('auto', 'action', 'service')
#: Seconds the runner's stop gives the learner to reach its next update boundary and
#: write its checkpoint (SIGINT), per backend: a physics rollout takes far longer.
LEARNER_STOP_GRACE_S = {'abstract': 20.0, 'physics': 120.0}
#: Times the runner begins its stop, when stop signals keep interrupting its start (before
#: the signals are held), before it gives up and raises.
STOP_ATTEMPTS = 3
#: Seconds the runner waits, after a deploying learner exited, for its summary report.
FINAL_REPORTS_WAIT_S = 3.0
GRAPH_BACKENDS = ('physics', 'abstract')
#: Owners of the abstract world on the abstract graph (`GraphConfig.abstract_world`).
ABSTRACT_WORLDS = ('skill_server', 'sim_node')


def default_skill_backend() -> str:
    """Skill-server backend of the physics graph: ``graph`` (skills over sim_node and
    perception) when that backend is installed, else ``physics`` (its own PyBullet)."""
    from ocm_core.backend import backend_factories

    return 'graph' if 'graph' in backend_factories() else 'physics'


@dataclass
class GraphConfig:
    """What the graph runs."""

    task: str = 'b'
    """Task of every node (a..d or a task file)."""
    mode: str = 'idle'
    """'train', 'deploy' (both with a learner node) or 'idle' (no learner)."""
    backend: str = 'physics'
    """'physics' (sim_node, perception, PyBullet UR5) or 'abstract' (the abstract model;
    ``abstract_world`` says which node owns it)."""
    seed: int = 0
    """Seed of the first object placement and of the learner."""
    reward: str = 'ocm'
    """Reward of the reward node and the learner: 'ocm' or 'linear'."""
    algo: str = 'mappo'
    """Learner of train mode: 'mappo' (the paper's, default), 'ppo' or 'ocppo'."""
    episodes: int = 0
    """Train: episode budget (0: the learner's default, the paper's for mappo and ppo);
    deploy: episodes to run (0: 10)."""
    run_dir: str = 'runs/learner_node'
    """Run folder of train mode (resumed when unfinished)."""
    checkpoint: str = ''
    """Checkpoint file or run folder of deploy mode."""
    overrides: str = ''
    """Learner config overrides, ``key=value`` separated by ';'."""
    skill_backend: str = field(default_factory=default_skill_backend)
    """Skill-server backend on the physics graph (see `default_skill_backend`)."""
    abstract_world: str = 'skill_server'
    """Abstract graph: who owns the abstract world, 'skill_server' or 'sim_node' (module
    docstring)."""
    skill_call: str = 'auto'
    """The learner node's ``skill_call``: 'auto' (RunSkill calls on an abstract skill
    server, goals otherwise), 'action' or 'service'. The demo takes 'action': its
    recording follows the goals."""
    log_dir: str = ''
    """Folder for the nodes' logs; empty: a new ``runs/graph/<timestamp>`` folder."""
    startup_timeout_s: float = 120.0
    """How long to wait for the whole graph to be ready."""
    max_restarts: int = 5
    """Restarts per node within the supervisor's window before the run fails."""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f'mode must be one of {", ".join(MODES)}, got {self.mode!r}')
        if self.backend not in GRAPH_BACKENDS:
            raise ValueError(f'backend must be one of {", ".join(GRAPH_BACKENDS)}, got '
                             f'{self.backend!r}')
        if self.abstract_world not in ABSTRACT_WORLDS:
            raise ValueError(f'abstract_world must be one of {", ".join(ABSTRACT_WORLDS)}, '
                             f'got {self.abstract_world!r}')
        if self.backend != 'abstract' and self.abstract_world != 'skill_server':
            raise ValueError('abstract_world applies to the abstract backend only (the '
                             'physics graph always has sim_node own the world)')
        if self.skill_call not in SKILL_CALLS:
            raise ValueError(f'skill_call must be one of {", ".join(SKILL_CALLS)}, got '
                             f'{self.skill_call!r}')
        if self.mode == 'deploy' and not self.checkpoint:
            raise ValueError('deploy mode needs a checkpoint (file or run folder)')


#: The graph's arguments as strings (``ros2 launch`` arguments of
#: docker/launch/ocm_graph.launch.py): name -> (default, description). Empty
#: ``skill_backend``: `default_skill_backend`.
GRAPH_ARGUMENTS = {
    'task': ('b', 'task of every node (a..d or a task file)'),
    'mode': ('idle', 'train, deploy or idle (no learner node)'),
    'backend': ('physics', 'physics (sim_node, perception_node) or abstract'),
    'skill_backend': ('', 'skill-server backend of the physics graph (empty: graph if '
                      'installed, else physics)'),
    'abstract_world': ('skill_server', 'abstract graph: owner of the abstract world, '
                       'skill_server or sim_node'),
    'seed': ('0', 'seed of the first placement and of the learner'),
    'reward': ('ocm', 'ocm or linear'),
    'algo': ('mappo', 'mappo, ppo or ocppo (train)'),
    'episodes': ('0', "train: budget (0: the learner's default); deploy: episodes (0: 10)"),
    'run_dir': ('runs/learner_node', 'run folder (train)'),
    'checkpoint': ('', 'checkpoint file or run folder (deploy)'),
    'overrides': ('', "learner config overrides, key=value separated by ';'"),
    'skill_call': ('auto', 'learner: auto (RunSkill on an abstract skill server), action or '
                   'service'),
}


def graph_config_from_strings(values: dict[str, str], **extra) -> 'GraphConfig':
    """A `GraphConfig` from `GRAPH_ARGUMENTS`-named strings (missing: their defaults)."""
    unknown = set(values) - set(GRAPH_ARGUMENTS)
    if unknown:
        raise ValueError(f'unknown graph arguments: {", ".join(sorted(unknown))}')
    text = {name: str(values.get(name, default)) for name, (default, _doc)
            in GRAPH_ARGUMENTS.items()}
    kwargs = {name: text[name] for name in ('task', 'mode', 'backend', 'reward', 'algo',
                                            'run_dir', 'checkpoint', 'overrides',
                                            'abstract_world', 'skill_call')}
    for name in ('seed', 'episodes'):
        try:
            kwargs[name] = int(text[name])
        except ValueError:
            raise ValueError(f'graph argument {name} must be an integer, got '
                             f'{text[name]!r}') from None
    if text['skill_backend']:
        kwargs['skill_backend'] = text['skill_backend']
    return GraphConfig(**kwargs, **extra)


@dataclass(frozen=True)
class NodeSpec:
    """One node of the graph: how to start it and how to tell it is ready.

    ``services`` / ``actions`` must be offered and ``scene_topic`` (latched SceneState)
    must have delivered a message before the node counts as ready. ``after``: nodes that
    must be ready before this one starts (the skill server's graph backend resets the
    world through sim_node as it starts).
    """

    name: str
    package: str
    executable: str
    params: dict
    services: tuple = ()
    actions: tuple = ()
    scene_topic: str = ''
    after: tuple = ()
    finishes: bool = False
    """Its exit with code 0 ends the run (the learner's work is done)."""

    def ros_args(self) -> list[str]:
        """``--ros-args -p k:=v ...`` as ``ros2 run`` takes them."""
        args = ['--ros-args']
        for key, value in self.params.items():
            text = str(value).lower() if isinstance(value, bool) else str(value)
            args += ['-p', f'{key}:={text}']
        return args


def graph_nodes(config: GraphConfig) -> list[NodeSpec]:
    """The graph's nodes in start order, with their parameters and readiness checks.

    The one table of the graph: the runner and docker/launch/ocm_graph.launch.py both
    build from it.
    """
    nodes = []
    physics = config.backend == 'physics'
    sim_world = physics or config.abstract_world == 'sim_node'
    if physics:
        nodes.append(NodeSpec(
            'sim_node', 'ocm_sim', 'sim_node', {'task': config.task, 'seed': config.seed},
            services=('/ocm/sim/reset_world', '/ocm/arm/set_suction'),
            actions=('/ocm/arm/follow_joint_trajectory',)))
    elif sim_world:
        nodes.append(NodeSpec(
            'sim_node', 'ocm_sim', 'sim_node',
            {'task': config.task, 'seed': config.seed, 'backend': 'abstract'},
            services=('/ocm/sim/reset_world', '/ocm/sim/run_skill')))
    if sim_world:
        nodes.append(NodeSpec(
            'perception_node', 'ocm_perception', 'perception_node',
            {'task': config.task, 'seed': config.seed},
            services=('/perception_node/get_parameters',),
            scene_topic='/ocm/perception/scene'))
    nodes.append(NodeSpec(
        'skill_server', 'ocm_skills', 'skill_server',
        {'task': config.task, 'seed': config.seed,
         'backend': (config.skill_backend if physics
                     else 'graph_abstract' if sim_world else 'abstract')},
        services=('/ocm/run_skill', '/ocm/reset_world'), actions=('/ocm/execute_skill',),
        scene_topic='/ocm/scene', after=('sim_node', 'perception_node') if sim_world else ()))
    nodes.append(NodeSpec(
        'reward_node', 'ocm_learner', 'reward_node',
        {'task': config.task, 'reward': config.reward},
        services=('/ocm/compute_reward', '/ocm/set_task')))
    if config.mode != 'idle':
        params = {'mode': config.mode, 'task': config.task, 'reward': config.reward,
                  'seed': config.seed, 'episodes': config.episodes,
                  'skill_call': config.skill_call}
        if config.mode == 'train':
            params['algo'] = config.algo  # deploy: the checkpoint says which learner
            params['run_dir'] = config.run_dir
            if config.overrides:
                params['overrides'] = config.overrides
        else:
            params['checkpoint'] = config.checkpoint
        nodes.append(NodeSpec('learner_node', 'ocm_learner', 'learner_node', params,
                              services=('/learner_node/get_parameters',), finishes=True))
    return nodes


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
    """The graph's nodes as supervised child processes; a context manager that always
    stops them (thin wrapper: the decisions are `ocm_bringup.supervisor.Supervisor`'s).

    Args:
        config: what to run; ``config.log_dir`` is where the node logs go.
        env: environment of the nodes (default: this process's), made loopback-only
            by `ocm_bringup.dds.loopback_env` unless it says ``OCM_DDS=network``.
        log: ``log(text)`` for supervision events (default: print to stdout).
        policy: the restart policy (default: `RestartPolicy` with ``config.max_restarts``).
    """

    def __init__(self, config: GraphConfig, env: dict | None = None, log=None,
                 policy=None) -> None:
        from ocm_bringup.dds import loopback_env
        from ocm_bringup.supervisor import RestartPolicy, Supervisor

        self.config = config
        self.nodes = {spec.name: spec for spec in graph_nodes(config)}
        self.log_dir = Path(config.log_dir) if config.log_dir else default_log_dir()
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = loopback_env(env)
        # ROS's own log files (rcl logging) beside the node output, not in ~/.ros/log.
        self.env.setdefault('ROS_LOG_DIR', str(self.log_dir / 'ros'))
        self.log = log or (lambda text: print(f'[graph] {text}', flush=True))
        self.supervisor = Supervisor(
            self.nodes, policy or RestartPolicy(max_restarts=config.max_restarts),
            finishing=[n for n, spec in self.nodes.items() if spec.finishes], log=self.log)
        self.processes = {}
        self.scenes_seen: set[str] = set()

    # -- start and readiness ------------------------------------------------------------
    def _spawn(self, name: str) -> None:
        """Start (or restart) node ``name``. A stop signal waits until the new process is
        recorded: raised between its start and ``self.processes``, no stop would reach it
        (it runs in its own session) and it would outlive the runner."""
        from ocm_bringup.processes import node_command, NodeProcess, stop_signals_deferred

        spec = self.nodes[name]
        old = self.processes.get(name)
        with stop_signals_deferred():
            if old is not None:
                self.processes[name] = old.restarted()
            else:
                cmd = node_command(spec.package, spec.executable, *spec.ros_args())
                self.processes[name] = NodeProcess(cmd, self.env,
                                                   self.log_dir / f'{name}.log')
            self.supervisor.started(name)
        if old is not None:
            self.log(f'{name} restarted (pid {self.processes[name].pid})')

    def start(self, session) -> None:
        """Start every node in table order, each once the nodes it comes ``after`` are
        ready, and wait until all are ready (or raise).

        Nodes without ``after`` start at once: they wait for missing peers themselves
        (the learner node reports it is waiting for the skill server and reward node).
        """
        from ocm_interfaces.msg import SceneState
        from ocm_ros.qos import LATCHED_STATE_QOS

        for spec in self.nodes.values():
            if spec.scene_topic:
                session.node.create_subscription(
                    SceneState, spec.scene_topic,
                    lambda _msg, topic=spec.scene_topic: self.scenes_seen.add(topic),
                    LATCHED_STATE_QOS, callback_group=session.callback_group)
        self.wait_ready(session)

    def not_ready(self, session) -> dict[str, list[str]]:
        """Per node, what it does not offer yet (services, actions, first scene)."""
        from rclpy.action import get_action_names_and_types

        services = set(dict(session.node.get_service_names_and_types()))
        actions = set(dict(get_action_names_and_types(session.node)))
        missing = {}
        for name, spec in self.nodes.items():
            lacking = [s for s in spec.services if s not in services]
            lacking += [a for a in spec.actions if a not in actions]
            if spec.scene_topic and spec.scene_topic not in self.scenes_seen:
                lacking.append(f'first scene on {spec.scene_topic}')
            if lacking:
                missing[name] = lacking
        return missing

    def wait_ready(self, session) -> None:
        """Start the nodes (each once the nodes it comes ``after`` are ready) and
        supervise until every node is ready; RuntimeError after the start-up timeout or
        when a node fails for good meanwhile."""
        deadline = time.monotonic() + self.config.startup_timeout_s
        while True:
            self.supervise()
            missing = self.not_ready(session)
            for name, spec in self.nodes.items():
                if name not in self.processes and not any(a in missing for a in spec.after):
                    self._spawn(name)
            if not missing:
                return
            if self.supervisor.failure:
                raise RuntimeError(self._failure_text())
            if self.supervisor.finished:
                return  # a learner that is already done (e.g. a finished run resumed)
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f'the graph was not ready within {self.config.startup_timeout_s:.0f} '
                    's; missing: ' + '; '.join(f'{n} ({", ".join(m)})'
                                              for n, m in missing.items())
                    + f'. Node logs: {self.log_dir}')
            time.sleep(0.1)

    # -- supervision ----------------------------------------------------------------------
    def supervise(self) -> None:
        """Report exited processes to the supervisor, start the restarts that are due."""
        for name, process in self.processes.items():
            record = self.supervisor.records[name]
            if record.running and not process.alive():
                self.supervisor.exited(name, process.popen.returncode)
        if self.supervisor.done:
            return
        for name in self.supervisor.due():
            self._spawn(name)

    def _failure_text(self) -> str:
        name = next((r.name for r in self.supervisor.records.values()
                     if r.exit_codes and not r.running and r.restart_at is None
                     and r.name != self.supervisor.finished), None)
        tail = ''
        if name is not None:
            tail = f'\n--- last lines of {self.processes[name].log_path} ---\n' + '\n'.join(
                self.processes[name].output().splitlines()[-15:])
        return f'{self.supervisor.failure}{tail}'

    def check_alive(self) -> None:
        """RuntimeError when a node process is not running now (for callers that want a
        dead peer to be an error at once, without supervision)."""
        for name, process in self.processes.items():
            if not process.alive():
                raise RuntimeError(f'node {name} died (exit {process.popen.returncode}); '
                                   f'log: {process.log_path}')

    def check(self) -> None:
        """Supervise once; RuntimeError when the run failed."""
        self.supervise()
        if self.supervisor.failure:
            raise RuntimeError(self._failure_text())

    def stop(self, signals=None) -> None:
        """Stop the learner first (SIGINT: it writes its checkpoint at its next update
        while its peers still answer), then every other node at once.

        A signal during the stop (a second Ctrl-C) no longer interrupts it: it makes it
        stop at once (the learner gets SIGTERM, its second signal: no checkpoint), and
        every node is still stopped (`StopSignals`; ``signals``: one the caller holds).
        """
        from ocm_bringup.processes import stop_all, StopSignals

        learner = self.processes.get('learner_node')
        others = [p for n, p in self.processes.items() if n != 'learner_node']
        with (contextlib.nullcontext(signals) if signals is not None
              else StopSignals()) as signals:
            if learner is not None and learner.alive():
                grace_s = LEARNER_STOP_GRACE_S[self.config.backend]
                self._log_in_stop(f'stopping the learner (it checkpoints at its next '
                                  f'update, up to {grace_s:.0f} s; Ctrl-C again stops at '
                                  'once)')
                learner.stop(grace_s=grace_s, hurry=signals.hurried)
                if signals.hurried():
                    self._log_in_stop('stopping at once: the learner keeps its last '
                                      'checkpoint')
            elif learner is not None:
                learner.stop(grace_s=0.0)
            stop_all(others, hurry=signals.hurried)

    def _log_in_stop(self, text: str) -> None:
        """Log, but never end a stop on the print: with stdout's reader gone (``| head``,
        a closed terminal), the OSError that may have started the stop comes again here
        and would leave the nodes running."""
        try:
            self.log(text)
        except OSError:
            pass

    def __enter__(self) -> 'Graph':
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


# -- progress ---------------------------------------------------------------------------
class EpisodeReports:
    """The learner's ``ocm/learner/episodes`` JSON reports, queued for the main thread."""

    def __init__(self, session) -> None:
        from std_msgs.msg import String

        from ocm_ros.qos import EPISODE_REPORT_QOS

        self.queue: queue.Queue = queue.Queue()
        session.node.create_subscription(
            String, '/ocm/learner/episodes', lambda msg: self.queue.put(json.loads(msg.data)),
            EPISODE_REPORT_QOS, callback_group=session.callback_group)

    def drain(self) -> list[dict]:
        out = []
        while True:
            try:
                out.append(self.queue.get_nowait())
            except queue.Empty:
                return out


def progress_bar(done: int, total: int, successes: list[bool], width: int = 30) -> str:
    """``[#######.......]  12/50 episodes, success 40% (last 10)``."""
    filled = 0 if total <= 0 else min(width, round(width * done / total))
    recent = successes[-10:]
    rate = f', success {sum(recent) / len(recent):.0%} (last {len(recent)})' if recent else ''
    return f'[{"#" * filled}{"." * (width - filled)}] {done:4d}/{total} episodes{rate}'


class TrainingProgress:
    """A progress bar of the training episodes (a line every 10% when not a terminal)."""

    def __init__(self, total: int, out=sys.stdout) -> None:
        self.total = total
        self.out = out
        self.done = 0
        self.successes: list[bool] = []
        self.tty = hasattr(out, 'isatty') and out.isatty()
        self.step = max(1, total // 10)
        self._printed = 0

    def update(self, report: dict) -> None:
        episode = episode_number(report)
        if episode is None:
            # Not a finished episode (e.g. one ended by a peer's restart): say so.
            self.out.write(f'{chr(10) if self.tty else ""}[learner] {json.dumps(report)}\n')
            self.out.flush()
            return
        if episode <= self.done:
            return  # the restarted learner repeats nothing, but be safe
        self.done = episode
        self.successes.append(bool(report['success']))
        line = progress_bar(self.done, self.total, self.successes)
        if self.tty:
            self.out.write('\r' + line)
            if self.done >= self.total:
                self.out.write('\n')
        elif self.done >= self._printed + self.step or self.done >= self.total:
            self._printed = self.done
            self.out.write(line + '\n')
        self.out.flush()


def episode_number(report: dict) -> int | None:
    """The number of the finished episode a learner report is about, else None."""
    episode = report.get('episode')
    return episode if isinstance(episode, int) and not isinstance(episode, bool) else None


def print_deploy_report(report: dict, out=print) -> None:
    """One line per deployed episode, and the summary (other reports as they are)."""
    if not report.get('summary') and episode_number(report) is None:
        out(f'[learner] {json.dumps(report)}')
    elif report.get('summary'):
        out(f'deployed {report["episodes"]} episodes: success rate '
            f'{report["success_rate"]:.0%}, mean reward {report["mean_reward"]:.2f}')
    else:
        out(f' episode {report["episode"]} (world seed {report["seed"]}) '
            f'{"solved" if report["success"] else "not solved"} in {report["steps"]} steps, '
            f'reward {report["reward"]:+.3f}')


class SkillResultTap:
    """Watches the skill server's ExecuteSkill goals from outside (the learner node sends
    them): each finished goal's result, from the action's get_result service, asked as
    soon as the goal shows in the status topic.

    ``pop()`` gives the results in goal order, for the MCAP recording. It never calls the
    reward node: a ComputeReward of an earlier episode's scene would move the reward
    node's anchor under the learner. Rewards come from the learner's step reports.
    """

    def __init__(self, session, namespace: str = '/ocm') -> None:
        from action_msgs.msg import GoalStatusArray
        from rclpy.qos import qos_profile_action_status_default

        from ocm_interfaces.action import ExecuteSkill

        self.session = session
        self.namespace = namespace
        self.asked: set[bytes] = set()
        self.results: queue.Queue = queue.Queue()
        self.client = session.node.create_client(
            ExecuteSkill.Impl.GetResultService, f'{namespace}/execute_skill/_action/get_result',
            callback_group=session.callback_group)
        # The status topic's own profile, as rclpy's action clients subscribe to it.
        session.node.create_subscription(
            GoalStatusArray, f'{namespace}/execute_skill/_action/status', self._on_status,
            qos_profile_action_status_default, callback_group=session.callback_group)

    def _on_status(self, msg) -> None:
        from ocm_interfaces.action import ExecuteSkill

        for status in msg.status_list:
            key = bytes(status.goal_info.goal_id.uuid)
            if key in self.asked:
                continue
            self.asked.add(key)
            stamp = status.goal_info.stamp.sec * 10**9 + status.goal_info.stamp.nanosec
            request = ExecuteSkill.Impl.GetResultService.Request(
                goal_id=status.goal_info.goal_id)
            future = self.client.call_async(request)
            future.add_done_callback(
                lambda f, stamp=stamp: self.results.put((stamp, f.result())))

    def pop(self) -> list:
        """Finished goals' results, oldest goal first."""
        ready = []
        while True:
            try:
                stamp, response = self.results.get_nowait()
            except queue.Empty:
                break
            if response is None or response.status == 0:  # unknown: retention passed
                continue
            ready.append((stamp, response.result))
        return [result for _stamp, result in sorted(ready, key=lambda item: item[0])]


def format_step(number: int, step: dict) -> str:
    """``step  1  pick     yellow_cube      ok      3.97 s  reward   -0.529`` from one of
    the learner's step reports (``ocm/learner/steps``)."""
    outcome = 'ok' if step.get('outcome') == 'SUCCESS' else str(step.get('outcome', '?'))
    done = '  task complete' if step.get('success') else ''
    return (f'  step {number:2d}  {step.get("skill", "?"):8s} {step.get("object_id", ""):16s} '
            f'{outcome:18s} {float(step.get("duration_s", 0.0)):5.2f} s  reward '
            f'{float(step.get("reward", 0.0)):+8.3f}{done}')


# -- commands ---------------------------------------------------------------------------
def training_budget(config: GraphConfig) -> int:
    """Episodes the learner node will train (its resolved config)."""
    from ocm_learner.learner_node import parse_overrides
    from ocm_learner.train import resolve_config

    return int(resolve_config(config.task, config.algo, config.reward,
                              config.episodes or None,
                              parse_overrides(config.overrides, config.algo)).total_episodes)


@contextlib.contextmanager
def graph_session(config: GraphConfig):
    """(RosSession, Graph) of ``config``; on the way out the graph stops and the session
    closes with the stop signals held (`StopSignals`): a Ctrl-C there hurries the stop and
    never interrupts it half-way, nor the session's close."""
    from ocm_bringup.processes import hurry_the_next_stop, StopSignals
    from ocm_ros.client import RosSession

    session = RosSession('ocm_graph')
    graph = None
    try:
        graph = Graph(config)
        yield session, graph
    finally:
        # A stop signal can still land before StopSignals holds the signals (when no
        # signal started this stop, nothing defers it): its KeyboardInterrupt must not
        # skip the stop, so the stop begins again, hurried as by a signal during it. One
        # from after the stop began (outside the runner: while StopSignals gives the
        # handlers back) is raised. No call before the ``try``: a call is where a
        # pending signal's handler runs.
        attempts, began = 0, False
        while True:
            try:
                with StopSignals() as signals:
                    began = True
                    try:
                        if graph is not None:
                            graph.stop(signals)
                    finally:
                        session.close()
                break
            except KeyboardInterrupt:
                attempts += 1
                if began or attempts >= STOP_ATTEMPTS:
                    raise
                hurry_the_next_stop()


def run_graph(config: GraphConfig, out=print, on_up=None, on_tick=None) -> int:
    """Bring the graph up, follow the learner to its end, stop everything.

    Returns the exit code: 0 when the learner finished (train / deploy) or the idle graph
    was stopped by SIGTERM; RuntimeError when a node failed for good. ``on_up(graph,
    session)`` runs once the graph is ready; ``on_tick(graph, session, reports, final)``
    every loop with the learner's new episode reports (the demo prints and records there).
    """
    budget = training_budget(config) if config.mode == 'train' else 0
    with graph_session(config) as (session, graph):
        reports = EpisodeReports(session) if config.mode != 'idle' else None
        graph.start(session)
        out(f'ocm graph up ({", ".join(graph.nodes)}; task {config.task}, '
            f'{config.backend} backend, mode {config.mode}); logs in {graph.log_dir}. '
            'Ctrl-C stops it.')
        if on_up is not None:
            on_up(graph, session)
        progress = TrainingProgress(budget) if config.mode == 'train' else None
        summaries = []

        def follow_reports(final: bool = False) -> None:
            """Hand the learner's new episode reports on: to the progress bar (train), the
            deploy lines (deploy without on_tick), and on_tick."""
            new = reports.drain() if reports is not None else []
            summaries.extend(r for r in new if r.get('summary'))
            for report in new:
                if progress is not None:
                    progress.update(report)
                elif config.mode == 'deploy' and on_tick is None:
                    print_deploy_report(report, out)
            if on_tick is not None:
                on_tick(graph, session, new, final=final)

        while not graph.supervisor.finished:
            graph.check()
            follow_reports()
            time.sleep(0.1)
        # The learner's last reports may still be in flight: a deploy run's end with its
        # summary (the last report it sends), a training run's for a short while.
        start = time.monotonic()
        deadline = start + (FINAL_REPORTS_WAIT_S if config.mode == 'deploy' else 0.3)
        # At least 0.3 s even after the summary: step reports and skill results of the
        # last step may still be on their way to the recording.
        while time.monotonic() < deadline and (not summaries
                                               or time.monotonic() < start + 0.3):
            time.sleep(0.05)
            follow_reports()
        follow_reports(final=True)
        out(f'learner finished; {graph.supervisor.summary()}')
    if config.mode == 'train' and not (Path(config.run_dir) / 'DONE').exists():
        raise RuntimeError(f'the learner exited without finishing {config.run_dir}')
    return 0


def _graph_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog='ocm graph', description=__doc__.split('\n\n')[0])
    parser.add_argument('--task', default='b')
    parser.add_argument('--mode', default='idle', choices=MODES)
    parser.add_argument('--backend', default='physics', choices=GRAPH_BACKENDS)
    parser.add_argument('--skill-backend', default=None,
                        help='skill-server backend of the physics graph (default: graph if '
                        'installed, else physics)')
    parser.add_argument('--abstract-world', default='skill_server', choices=ABSTRACT_WORLDS,
                        help='abstract backend: who owns the abstract world (skill_server: '
                        'no sim and perception nodes; sim_node: sim_node backend:=abstract '
                        'and perception_node as on the physics graph)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--reward', default='ocm', choices=('ocm', 'linear'))
    parser.add_argument('--algo', default='mappo', choices=('mappo', 'ppo', 'ocppo'),
                        help="train: the paper's manipulation-set PPO (mappo, default), "
                        'plain ppo, or ocppo (the default learner of ./ocm train)')
    parser.add_argument('--episodes', type=int, default=0,
                        help="train: budget (0: the learner's default); deploy: episodes "
                        '(0: 10)')
    parser.add_argument('--run-dir', default='runs/learner_node', help='train: run folder')
    parser.add_argument('--checkpoint', default='', help='deploy: checkpoint or run folder')
    parser.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                        help='learner config override (repeatable)')
    parser.add_argument('--skill-call', default='auto', choices=SKILL_CALLS,
                        help="train, deploy: the learner's skill calls: auto (RunSkill on "
                        'an abstract skill server, goals otherwise), action or service')
    parser.add_argument('--max-restarts', type=int, default=5)
    parser.add_argument('--log-dir', default='',
                        help='folder for the node logs (default: runs/graph/<timestamp>)')
    args = parser.parse_args(argv)
    from ocm_learner.algos.config import parse_assignments

    parse_assignments(args.set)  # a malformed or repeated --set fails here, not in a node
    if any(';' in item for item in args.set):
        raise ValueError("--set: the learner node's overrides are separated by ';', so a "
                         'value cannot hold one')
    config = GraphConfig(
        task=args.task, mode=args.mode, backend=args.backend, seed=args.seed,
        abstract_world=args.abstract_world,
        reward=args.reward, algo=args.algo, episodes=args.episodes, run_dir=args.run_dir,
        checkpoint=args.checkpoint, overrides=';'.join(args.set),
        log_dir=args.log_dir, max_restarts=args.max_restarts, skill_call=args.skill_call,
        **({'skill_backend': args.skill_backend} if args.skill_backend else {}))
    if config.mode == 'idle':
        return _idle(config)
    return run_graph(config, out=lambda text: print(text, flush=True))


def _idle(config: GraphConfig) -> int:
    with graph_session(config) as (session, graph):
        graph.start(session)
        # The announcement is inside the try: a stop signal sent the moment its line is
        # read can land before print returns, and is still the idle graph's normal end.
        try:
            print(f'ocm graph up ({", ".join(graph.nodes)}; task {config.task}, '
                  f'{config.backend} backend, mode idle); logs in {graph.log_dir}. '
                  'Ctrl-C stops it.', flush=True)
            while True:
                graph.check()
                time.sleep(0.2)
        except KeyboardInterrupt:
            print('stopping the graph', flush=True)
    return 0


class DemoDeployment:
    """The demo's view of the deployment: prints every skill call (outcome, time, reward)
    and every episode from the learner node's step and episode reports, and records the
    episodes' scenes, goals, results and rewards to MCAP.

    Printing and recording take the learner's reports as they are: nothing is paired by
    arrival order, and the demo never calls the reward node itself (see SkillResultTap).
    """

    def __init__(self, recorder, first_seed: int) -> None:
        self.recorder = recorder
        self.first_seed = first_seed
        self.tap = None
        self.steps_queue: queue.Queue = queue.Queue()
        self.scene_queue: queue.Queue = queue.Queue()
        self.pending_reports: list[dict] = []
        self.steps_printed: dict[int, int] = {}  # episode seed -> steps printed
        self.current_seed: int | None = None
        self.last_line, self.repeats = '', 0
        self.resets_recorded: set = set()
        self.episodes: dict[int, dict] = {}
        self.summary: dict | None = None

    def _print_step(self, line: str) -> None:
        """Print a step line; the same line again (but its number) is counted instead."""
        body = re.sub(r'^\s*step\s+\d+\s+', '', line)
        if body == self.last_line:
            self.repeats += 1
            return
        self._flush_repeats()
        self.last_line = body
        print(line, flush=True)

    def _flush_repeats(self) -> None:
        if self.repeats:
            print(f'  ... the same for {self.repeats} more step(s)', flush=True)
        self.repeats, self.last_line = 0, ''

    def on_up(self, graph, session) -> None:
        from std_msgs.msg import String

        from ocm_interfaces.msg import SceneState
        from ocm_ros.qos import EPISODE_REPORT_QOS, LATCHED_STATE_QOS

        self.tap = SkillResultTap(session)
        session.node.create_subscription(SceneState, '/ocm/scene', self.scene_queue.put,
                                         LATCHED_STATE_QOS,
                                         callback_group=session.callback_group)
        session.node.create_subscription(String, '/ocm/learner/steps', self.steps_queue.put,
                                         EPISODE_REPORT_QOS,
                                         callback_group=session.callback_group)

    def on_tick(self, graph, session, reports: list[dict], final: bool = False) -> None:
        """Print and record what happened since the last tick; ``final``: flush all."""
        from ocm_interfaces.action import ExecuteSkill

        while not self.scene_queue.empty():
            scene = self.scene_queue.get_nowait()
            key = (scene.world_id, scene.episode)
            if key not in self.resets_recorded:  # a reset: the episode's first scene
                self.resets_recorded.add(key)
                self.recorder.write('/ocm/scene', scene)
        for result in self.tap.pop():
            self.recorder.write('/ocm/execute_skill/result', result)
            self.recorder.write('/ocm/scene', result.scene)
        while not self.steps_queue.empty():
            msg = self.steps_queue.get_nowait()
            step = json.loads(msg.data)
            self.recorder.write('/ocm/execute_skill/goal', ExecuteSkill.Goal(
                skill=str(step.get('skill', '')), object_id=str(step.get('object_id', ''))))
            self.recorder.write('/ocm/learner/steps', msg)  # the reward node's reward
            self._show_step(step)
        self.pending_reports.extend(reports)
        while self.pending_reports and (final or self._episode_shown(self.pending_reports[0])):
            self._show_report(self.pending_reports.pop(0))

    def _show_step(self, step: dict) -> None:
        seed = int(step.get('seed', -1))
        if seed != self.current_seed:
            self.current_seed = seed
            self._flush_repeats()
            print(f' episode {seed - self.first_seed + 1} (world seed {seed})', flush=True)
        self.steps_printed[seed] = self.steps_printed.get(seed, 0) + 1
        self._print_step(format_step(self.steps_printed[seed], step))

    def _episode_shown(self, report: dict) -> bool:
        """Every step of the report's episode has been printed."""
        if report.get('summary') or 'seed' not in report:
            return True
        return self.steps_printed.get(int(report['seed']), 0) >= int(report.get('steps', 0))

    def _show_report(self, report: dict) -> None:
        from std_msgs.msg import String

        self._flush_repeats()
        self.recorder.write('/ocm/learner/episodes', String(data=json.dumps(report)))
        episode = episode_number(report)
        if report.get('summary') or episode is None:
            print_deploy_report(report, lambda text: print(text, flush=True))
        else:
            print(f'  -> {"solved" if report["success"] else "not solved"} in '
                  f'{report["steps"]} steps, reward {report["reward"]:+.3f}', flush=True)
        if report.get('summary'):
            self.summary = report
        elif episode is not None:
            self.episodes[episode] = report
        if report.get('lost') and 'seed' in report:  # the episode runs again, from step 1
            self.steps_printed[int(report['seed'])] = 0
            self.current_seed = None


def demo_graph_config(task: str, backend: str, reward: str, algo: str, episodes: int,
                      run_dir: Path, log_dir: Path) -> GraphConfig:
    """The graph the demo deploys ``run_dir``'s checkpoint on. Its learner sends goals
    on every backend: the recording takes the results from the action's status topic
    (`SkillResultTap`), which RunSkill calls would bypass."""
    return GraphConfig(task=task, mode='deploy', backend=backend, seed=20_000,
                       reward=reward, algo=algo, episodes=episodes, checkpoint=str(run_dir),
                       log_dir=str(log_dir), skill_call='action')


def _demo_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog='ocm demo', description='Train in the abstract env, then deploy the policy '
        'on the simulated UR5 through the whole ROS graph (sim, perception, skills, '
        'reward, learner node).')
    parser.add_argument('--task', default='b', help='task a..d (default b: stack yellow on red)')
    parser.add_argument('--algo', default='mappo', choices=('mappo', 'ppo', 'ocppo'),
                        help="learner trained in-process: the paper's manipulation-set PPO "
                        "(mappo, default), plain ppo, or ocppo (the object-centric learner)")
    parser.add_argument('--reward', default='ocm', choices=('ocm', 'linear'))
    parser.add_argument('--seed', type=int, default=0, help='training seed')
    parser.add_argument('--episodes', type=int, default=None,
                        help="training budget in episodes (default: the task's paper budget)")
    parser.add_argument('--run-dir', default='runs/demo',
                        help='run folder; an existing finished run is reused')
    parser.add_argument('--backend', default='physics', choices=GRAPH_BACKENDS)
    parser.add_argument('--test-episodes', type=int, default=3,
                        help='episodes deployed over ROS after training')
    parser.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                        help='learner config override (repeatable)')
    args = parser.parse_args(argv)
    if args.test_episodes < 1:
        raise ValueError('--test-episodes must be at least 1')

    from ocm_core.task import load_task
    from ocm_learner.algos.config import parse_assignments
    from ocm_learner.train import evaluate_checkpoint, run_training
    from ocm_ros.recorder import McapRecorder

    overrides = parse_assignments(args.set)
    task = load_task(args.task)
    run_dir = Path(args.run_dir) / f'{task.name}_{args.algo}_{args.reward}_s{args.seed}'
    print(f'[1/3] training {args.algo} with the {args.reward} reward on {task.name} in the '
          f'abstract environment -> {run_dir}', flush=True)
    run_training(task.name, args.algo, args.reward, args.seed, run_dir,
                 episodes=args.episodes, overrides=overrides)
    abstract = evaluate_checkpoint(run_dir, episodes=100, seed=10_000)
    print(f'      abstract env, 100 episodes: success {abstract.success_rate:.0%}, mean '
          f'reward {abstract.mean_reward:.2f}, mean steps {abstract.mean_steps:.1f}',
          flush=True)
    log_dir = run_dir / 'node_logs'  # the latest ROS run's logs, replaced by the next
    recording = run_dir / 'demo.mcap'  # the deployed episodes, for Foxglove
    config = demo_graph_config(task.name, args.backend, args.reward, args.algo,
                               args.test_episodes, run_dir, log_dir)
    names = ', '.join(spec.name for spec in graph_nodes(config))
    print(f'[2/3] starting the ROS graph on the {args.backend} backend: {names}', flush=True)
    with McapRecorder(recording) as recorder:
        deployment = DemoDeployment(recorder, config.seed)

        def on_up(graph, session):
            print(f'[3/3] deploying the policy through the learner node for '
                  f'{args.test_episodes} episodes', flush=True)
            deployment.on_up(graph, session)

        run_graph(config, out=lambda text: print(text, flush=True), on_up=on_up,
                  on_tick=deployment.on_tick)
    summary = deployment.summary
    if summary is None or not deployment.episodes:
        raise RuntimeError('the learner node reported no deployed episodes')
    wins = sum(r['success'] for r in deployment.episodes.values())
    print(f'done: {wins}/{len(deployment.episodes)} episodes solved '
          f'({summary["success_rate"]:.0%}) in {args.backend} over ROS; node logs in '
          f'{log_dir}; recording (open in Foxglove) {recording}', flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``ocm graph ...`` or ``ocm demo ...``."""
    from ocm_bringup.processes import install_runner_signals
    from ocm_learner.train import ConfigError

    argv = list(sys.argv[1:] if argv is None else argv)
    command, rest = (argv[0], argv[1:]) if argv else ('graph', [])
    # SIGTERM / SIGHUP stop the graph as Ctrl-C does, so the nodes are stopped too; and
    # started from a background shell, SIGINT arrives ignored: Ctrl-C must still work.
    install_runner_signals()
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


if __name__ == '__main__':
    sys.exit(main())

