"""The ``ocm`` command line: ros2cli's run / service call / action send_goal shapes, plus
the learner's train / evaluate / experiment commands.

    ocm run ocm_learner reward_node --ros-args -p task:=b
    ocm service call /ocm/run_skill ocm_interfaces/srv/RunSkill \
        "{skill: pick, object_id: red_cube}"
    ocm action send_goal /ocm/execute_skill ocm_interfaces/action/ExecuteSkill \
        "{skill: move, object_id: blue_cube}" --feedback
    ocm train --task a --algo mappo --reward ocm --seed 0

A request value the message type cannot hold (a string for a number, an integer out of
its type's range, a float beyond float32) is refused with a one-line error and exit code
2; a call that gets no answer (no server, server died, timeout) exits with 1. Every ROS
command runs with loopback-only DDS (`ocm_bringup.dds`) unless ``OCM_DDS=network``.

With a full ROS install the same nodes run with ``ros2 run`` and the same calls work with
``ros2 service call`` / ``ros2 action send_goal``.
"""
from __future__ import annotations

import argparse
import math
import os
import sys

_LEARNER_COMMANDS = ('train', 'evaluate', 'config', 'experiment')
_GRAPH_COMMANDS = ('graph', 'demo')


def find_executable(package: str, executable: str) -> str:
    """Path of ``executable`` where ``ros2 run`` looks: ``<prefix>/lib/<package>/``."""
    from ament_index_python.packages import get_package_prefix, PackageNotFoundError

    try:
        prefix = get_package_prefix(package)
    except PackageNotFoundError:
        raise SystemExit(f"ocm run: package '{package}' not found (is ros2_ws/install "
                         'sourced? try: source scripts/env.sh)') from None
    folder = os.path.join(prefix, 'lib', package)
    path = os.path.join(folder, executable)
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        available = sorted(os.listdir(folder)) if os.path.isdir(folder) else []
        raise SystemExit(f"ocm run: no executable '{executable}' in package '{package}'; "
                         f"available: {', '.join(available) or 'none'}")
    return path


def _seconds(text: str) -> float:
    """argparse type of a timeout: a positive number of seconds (inf: wait for ever)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number of seconds: {text!r}') from None
    if math.isnan(value) or value <= 0.0:
        raise argparse.ArgumentTypeError(f'must be positive, got {text!r}')
    return value


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='ocm', description='Run ocm nodes, call their services and actions, train.')
    sub = parser.add_subparsers(dest='command', required=True)

    run = sub.add_parser('run', help='run a node: ocm run <package> <executable> [args]')
    run.add_argument('package')
    run.add_argument('executable')
    run.add_argument('args', nargs=argparse.REMAINDER)

    service = sub.add_parser('service', help='call a service')
    service_sub = service.add_subparsers(dest='verb', required=True)
    call = service_sub.add_parser('call', help='ocm service call <name> <type> [values]')
    call.add_argument('name')
    call.add_argument('type', help='e.g. ocm_interfaces/srv/RunSkill')
    call.add_argument('values', nargs='?', default='', help='request as YAML')
    call.add_argument('--timeout', type=_seconds, default=120.0,
                      help='seconds to wait for the answer (default 120; a server that '
                      'dies is noticed within a few seconds)')

    action = sub.add_parser('action', help='send an action goal')
    action_sub = action.add_subparsers(dest='verb', required=True)
    send = action_sub.add_parser('send_goal', help='ocm action send_goal <name> <type> [values]')
    send.add_argument('name')
    send.add_argument('type', help='e.g. ocm_interfaces/action/ExecuteSkill')
    send.add_argument('values', nargs='?', default='', help='goal as YAML')
    send.add_argument('-f', '--feedback', action='store_true',
                      help='print each feedback message on one line')
    send.add_argument('-v', '--verbose', action='store_true',
                      help='print the whole result, including the scene')
    send.add_argument('--timeout', type=_seconds, default=300.0,
                      help='seconds to wait for the result (default 300; a server that '
                      'dies is noticed within a few seconds)')

    for name in _LEARNER_COMMANDS:
        p = sub.add_parser(name, help=f'learner {name} (see: ocm {name} --help)',
                           add_help=False)
        p.add_argument('args', nargs=argparse.REMAINDER)
    for name in _GRAPH_COMMANDS:
        p = sub.add_parser(name, help=f'launch-free graph runner: {name}', add_help=False)
        p.add_argument('args', nargs=argparse.REMAINDER)
    return parser


def _typed_message(args: argparse.Namespace, part: str, prog: str):
    """(interface type, its ``part`` message filled from the YAML values), or (None, None)
    after printing a one-line error."""
    from ocm_bringup.message_yaml import build_message, MessageFieldError

    try:
        return build_message(args.type, part, args.values)
    except (MessageFieldError, TypeError, ValueError, AttributeError) as err:
        print(f'{prog}: {err}', file=sys.stderr)
        return None, None


def _clip_line(text: str, limit: int = 400) -> str:
    """A request echo cut to ``limit`` characters (a 1 MB string stays off the screen)."""
    return text if len(text) <= limit else f'{text[:limit]}... ({len(text)} characters)'


def _service_call(args: argparse.Namespace) -> int:
    from ocm_bringup.message_yaml import message_to_flow_yaml, message_to_yaml
    from ocm_ros.client import RosCallError, RosSession

    srv_type, request = _typed_message(args, 'Request', 'ocm service call')
    if request is None:
        return 2
    print('requester: making request:', _clip_line(message_to_flow_yaml(request)))
    with RosSession('ocm_cli_service_call') as session:
        try:
            response = session.call_service(srv_type, args.name, request,
                                            timeout_s=args.timeout)
        except RosCallError as err:
            print(f'ocm service call: {err}', file=sys.stderr)
            return 1
    print('response:')
    print(message_to_yaml(response), end='')
    return 0


def _action_send_goal(args: argparse.Namespace) -> int:
    from ocm_bringup.message_yaml import message_to_flow_yaml, message_to_yaml
    from ocm_ros.client import RosCallError, RosSession

    action_type, goal = _typed_message(args, 'Goal', 'ocm action send_goal')
    if goal is None:
        return 2
    print('Sending goal:', _clip_line(message_to_flow_yaml(goal)))

    def on_feedback(feedback: object) -> None:
        print('Feedback:', message_to_flow_yaml(feedback, brief=not args.verbose),
              flush=True)

    with RosSession('ocm_cli_send_goal') as session:
        try:
            status, result = session.send_goal(
                action_type, args.name, goal, timeout_s=args.timeout,
                feedback=on_feedback if args.feedback else None)
        except RosCallError as err:
            print(f'ocm action send_goal: {err}', file=sys.stderr)
            return 1
    from action_msgs.msg import GoalStatus
    names = {v: k[len('STATUS_'):] for k, v in vars(GoalStatus).items()
             if k.startswith('STATUS_') and isinstance(v, int)}
    print('Result:')
    print(message_to_yaml(result, brief=not args.verbose), end='')
    print(f'Goal finished with status: {names.get(status, status)}')
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ocm`` console script."""
    from ocm_bringup.dds import apply_loopback

    argv = list(sys.argv[1:] if argv is None else argv)
    # Before any rclpy context exists here or in a node started by `run` (execv keeps it).
    apply_loopback(os.environ)
    if argv and argv[0] == 'experiment':
        # The Table 1 grid is its own package with its own parser.
        from ocm_experiment.cli import experiment_main
        return experiment_main(argv[1:])
    if argv and argv[0] in _LEARNER_COMMANDS:
        from ocm_learner.cli import main as learner_main
        return learner_main(argv)
    if argv and argv[0] in _GRAPH_COMMANDS:
        from ocm_bringup.graph import main as graph_main
        return graph_main(argv)
    args = _parser().parse_args(argv)
    if args.command == 'run':
        path = find_executable(args.package, args.executable)
        os.execv(path, [path, *args.args])
    if args.command == 'service':
        return _service_call(args)
    if args.command == 'action':
        return _action_send_goal(args)
    return 2


def console_main() -> int:
    """`main`, and a reader that closed the pipe early (``./ocm config | head``) ends the
    command quietly with 141 (128 + SIGPIPE, as a shell tool would) instead of a
    traceback."""
    try:
        code = main()
        sys.stdout.flush()
        return code
    except BrokenPipeError:
        if not _stdout_closed():
            raise  # another pipe (a worker's, a subprocess's): a real error
        # Python would flush stdout again at exit and print the error once more.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


def _stdout_closed() -> bool:
    """True when the reader of this process's stdout is gone (a pipe with POLLERR)."""
    import select

    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & select.POLLERR for _fd, events in poller.poll(0))
    except (OSError, ValueError):
        return False


if __name__ == '__main__':
    sys.exit(console_main())
