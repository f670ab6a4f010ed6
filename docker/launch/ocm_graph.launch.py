"""The ocm node graph for a full ROS 2 Jazzy install (``ros2 launch``), e.g. in docker/.

    ros2 launch /ocm/docker/launch/ocm_graph.launch.py task:=b mode:=train backend:=abstract \
        episodes:=50 run_dir:=/tmp/run
    ros2 launch /ocm/docker/launch/ocm_graph.launch.py mode:=deploy checkpoint:=/tmp/run

It starts the same nodes with the same parameters as ``./ocm graph``: both build them from
one table, `ocm_bringup.graph.graph_nodes`. Dead nodes are handled by the same rule too,
`ocm_bringup.supervisor.Supervisor`: a node that dies is started again after the
policy's backoff, at most ``max_restarts`` times within its window; a node that exits
with a fatal code (2: refused parameters) or dies once too often ends the launch, and
so does the learner finishing its work (exit 0). A learner killed mid-training is
restarted and resumes from its last checkpoint, as under ``./ocm graph``.

What ``./ocm graph`` adds and this file does not: waiting for the first scene, the
progress bar, and a non-zero exit code on failure (``ros2 launch`` exits 0 after a
shutdown; the reason is in its log).

Untested in CI: the development machines have no ``ros2 launch`` (pip wheels only);
tests/ros/test_graph_runner.py compiles this file and checks its table.
"""
from launch import LaunchDescription
from launch.actions import (
    DeclareLaunchArgument,
    EmitEvent,
    LogInfo,
    OpaqueFunction,
    RegisterEventHandler,
    TimerAction,
)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from ocm_bringup.graph import GRAPH_ARGUMENTS, graph_config_from_strings, graph_nodes
from ocm_bringup.supervisor import Supervisor, Verdict


def _supervised(spec, supervisor):
    """The node of ``spec`` and the handler that acts on its exit (restart or end)."""
    node = Node(package=spec.package, executable=spec.executable, name=spec.name,
                parameters=[spec.params], output='screen')
    supervisor.started(spec.name)

    def on_exit(event, context):
        if context.is_shutdown:  # the launch stops (Ctrl-C, or another node ended it)
            return None
        decision = supervisor.exited(spec.name, event.returncode)
        if decision.verdict is Verdict.RESTART:
            return [LogInfo(msg=decision.reason), TimerAction(
                period=decision.delay_s,
                actions=[OpaqueFunction(function=lambda _context: _supervised(spec,
                                                                             supervisor))])]
        return [LogInfo(msg=decision.reason), EmitEvent(event=Shutdown(reason=decision.reason))]

    return [node, RegisterEventHandler(OnProcessExit(target_action=node, on_exit=on_exit))]


def _nodes(context):
    values = {name: LaunchConfiguration(name).perform(context) for name in GRAPH_ARGUMENTS}
    specs = graph_nodes(graph_config_from_strings(values))
    supervisor = Supervisor([spec.name for spec in specs],
                            finishing=[spec.name for spec in specs if spec.finishes])
    return [action for spec in specs for action in _supervised(spec, supervisor)]


def generate_launch_description():
    arguments = [DeclareLaunchArgument(name, default_value=default, description=doc)
                 for name, (default, doc) in GRAPH_ARGUMENTS.items()]
    return LaunchDescription([*arguments, OpaqueFunction(function=_nodes)])
