"""The ocm node graph for a full ROS 2 Jazzy install (``ros2 launch``), e.g. in docker/.

    ros2 launch /ocm/docker/launch/ocm_graph.launch.py task:=b mode:=train backend:=abstract \
        episodes:=50 run_dir:=/tmp/run
    ros2 launch /ocm/docker/launch/ocm_graph.launch.py mode:=deploy checkpoint:=/tmp/run

It starts the same nodes with the same parameters as ``./ocm graph``: both build them from
one table, `ocm_bringup.graph.graph_nodes`. What ``./ocm graph`` adds and this file does
not: waiting for the first scene, the progress bar, and the supervisor's bounded
restarts with backoff (here ``respawn`` restarts a node that dies, with a fixed delay,
and the learner's exit, whether it finished or crashed, ends the launch: launch cannot
tell the two apart, so a killed learner is not restarted here as ``./ocm graph`` does).

Untested on the development machines: they have no ``ros2 launch`` (pip wheels only);
tests/ros/test_graph_runner.py only compiles this file and checks its table.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from ocm_bringup.graph import GRAPH_ARGUMENTS, graph_config_from_strings, graph_nodes
from ocm_bringup.supervisor import RestartPolicy

#: Seconds before ``respawn`` starts a node that died again: the supervisor's first delay,
#: which outlasts the DDS participant lease of ocm's Fast DDS profile (2 s), so the dead
#: node has left the graph before its successor joins under the same names. With Fast
#: DDS's default lease (20 s) use the profile (FASTRTPS_DEFAULT_PROFILES_FILE) or a
#: longer delay, or clients of the dead node wait out their whole timeout.
RESPAWN_DELAY_S = RestartPolicy().backoff_initial_s


def _nodes(context):
    values = {name: LaunchConfiguration(name).perform(context) for name in GRAPH_ARGUMENTS}
    actions = []
    for spec in graph_nodes(graph_config_from_strings(values)):
        node = Node(package=spec.package, executable=spec.executable, name=spec.name,
                    parameters=[spec.params], output='screen',
                    respawn=not spec.finishes, respawn_delay=RESPAWN_DELAY_S)
        actions.append(node)
        if spec.finishes:
            # The learner finishing (train or deploy done) ends the whole launch.
            actions.append(RegisterEventHandler(OnProcessExit(
                target_action=node, on_exit=[EmitEvent(event=Shutdown(
                    reason=f'{spec.name} finished'))])))
    return actions


def generate_launch_description():
    arguments = [DeclareLaunchArgument(name, default_value=default, description=doc)
                 for name, (default, doc) in GRAPH_ARGUMENTS.items()]
    return LaunchDescription([*arguments, OpaqueFunction(function=_nodes)])
