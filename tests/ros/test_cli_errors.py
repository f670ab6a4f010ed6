"""The ``ocm`` CLI turns every request value into the message type or refuses it with a
one-line error (exit code 2), never a traceback; and send_goal prints briefly by default.

Most tests call the parsing function the CLI uses (`message_yaml.build_message`), which
needs no node; the last ones run the CLI against a real skill server.
"""
from __future__ import annotations

import math
import subprocess
import sys

import pytest

from ocm_bringup.cli import main as cli_main
from ocm_bringup.message_yaml import build_message, MessageFieldError

pytestmark = pytest.mark.ros

RESET = 'ocm_interfaces/srv/ResetWorld'
RUN = 'ocm_interfaces/srv/RunSkill'
REWARD = 'ocm_interfaces/srv/ComputeReward'
EXECUTE = 'ocm_interfaces/action/ExecuteSkill'


def _request(type_name: str, text: str):
    return build_message(type_name, 'Request', text)[1]


def _refused(type_name: str, text: str, *words: str) -> str:
    with pytest.raises(MessageFieldError) as info:
        _request(type_name, text)
    message = str(info.value)
    assert '\n' not in message, message
    for word in words:
        assert word in message, message
    return message


@pytest.mark.parametrize('text, words', [
    ('{seed: 9223372036854775808}', ("'seed' (int64)", 'out of range')),
    ('{seed: -9223372036854775809}', ("'seed' (int64)", 'out of range')),
    ('{seed: 100000000000000000000000000000000000000000}', ('out of range',)),
    ('{seed: 1.5}', ('expected an integer',)),
    ('{seed: abc}', ('expected an integer',)),
    ('{seed: true}', ('expected an integer',)),
])
def test_integer_fields_refuse_values_their_type_cannot_hold(text, words):
    _refused(RESET, text, *words)


def test_integer_fields_take_their_whole_range():
    assert _request(RESET, '{seed: 9223372036854775807}').seed == 2**63 - 1
    assert _request(RESET, '{seed: -9223372036854775808}').seed == -2**63
    assert _request(RESET, '{seed: -1}').seed == -1
    assert _request(RESET, '{seed: 0x10}').seed == 16


def test_unsigned_fields_refuse_negative_and_too_big_values():
    _refused(REWARD, '{scene: {episode: -1}}', "'scene.episode' (uint32)", 'out of range')
    _refused(REWARD, '{scene: {episode: 4294967296}}', 'out of range')
    assert _request(REWARD, '{scene: {episode: 4294967295}}').scene.episode == 2**32 - 1
    _refused(REWARD, '{scene: {header: {stamp: {nanosec: -5}}}}',
             "'scene.header.stamp.nanosec' (uint32)")


@pytest.mark.parametrize('text, expected', [
    ('{timeout_s: 1e3}', 1000.0),       # YAML 1.1 reads 1e3 as a string
    ('{timeout_s: 2.5E-1}', 0.25),
    ('{timeout_s: 1.0e+3}', 1000.0),
    ('{timeout_s: 7}', 7.0),
    ('{timeout_s: "12.5"}', 12.5),
    ('{timeout_s: .inf}', math.inf),
    ('{timeout_s: -inf}', -math.inf),
    ('{timeout_s: Infinity}', math.inf),
])
def test_float_fields_take_numbers_written_any_usual_way(text, expected):
    assert _request(RUN, text).timeout_s == expected


def test_float_fields_take_nan_as_the_type_allows():
    assert math.isnan(_request(RUN, '{timeout_s: nan}').timeout_s)
    assert math.isnan(_request(RUN, '{timeout_s: .NaN}').timeout_s)


@pytest.mark.parametrize('text, words', [
    ('{timeout_s: 1e39}', ('out of range for float',)),     # float32: would become inf
    ('{timeout_s: 1e400}', ('out of range',)),
    ('{timeout_s: ' + '9' * 400 + '}', ('out of range',)),  # an int too big for a float
    ('{timeout_s: abc}', ('expected a number',)),
    ('{timeout_s: true}', ('expected a number',)),
    ('{timeout_s: [1]}', ('expected a number',)),
])
def test_float_fields_refuse_what_is_not_a_number_of_their_type(text, words):
    _refused(RUN, text, "'timeout_s' (float)", *words)


def test_double_fields_take_the_float64_range():
    scene = '{scene: {objects: [{id: a, pose: {position: {x: %s}}}]}}'
    assert _request(REWARD, scene % '1e308').scene.objects[0].pose.position.x == 1e308
    _refused(REWARD, scene % '1e309', "'scene.objects[0].pose.position.x' (double)",
             'out of range')


@pytest.mark.parametrize('text, words', [
    ('{skill: [pick]}', ("'skill' (string)", 'expected a string')),
    ('{skill: yes}', ('expected a string', 'quote it')),      # YAML 1.1 boolean
    ('{skill: {a: 1}}', ('expected a string',)),
    ('{nope: 1}', ("'nope' is not a field of RunSkill_Request", 'skill, object_id')),
    ('[1, 2]', ('must be a YAML mapping',)),
    ('{skill: [}', ('not valid YAML', 'line 1')),
])
def test_other_bad_values_get_one_line_errors(text, words):
    _refused(RUN, text, *words)


def test_nested_messages_and_lists_are_checked_with_their_path():
    _refused(REWARD, '{scene: 5}', "'scene' must be a mapping")
    _refused(REWARD, '{scene: {objects: 5}}', "'scene.objects'", 'expected a list')
    _refused(REWARD, '{scene: {objects: [{nope: 1}]}}',
             "'scene.objects[0].nope' is not a field of ObjectState")
    numbers = _request(REWARD, '{scene: {objects: [{id: a}, {id: "12"}, {id: 3}]}}')
    assert [o.id for o in numbers.scene.objects] == ['a', '12', '3']


def test_the_cli_prints_one_line_and_exits_2_without_a_node(capsys):
    code = cli_main(['service', 'call', '/ocm/reset_world', RESET,
                     '{seed: 9223372036854775808}'])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count('\n') == 1 and 'Traceback' not in err, err
    assert err.startswith("ocm service call: 'seed' (int64): 9223372036854775808 is out of "
                          'range'), err
    code = cli_main(['action', 'send_goal', '/ocm/execute_skill', EXECUTE,
                     '{timeout_s: 1e39}'])
    assert code == 2 and 'out of range' in capsys.readouterr().err
    assert cli_main(['service', 'call', '/x', 'ocm_interfaces/srv/Nope', '{}']) == 2
    assert cli_main(['action', 'send_goal', '/x', RUN, '{}']) == 2
    assert 'is not an action type' in capsys.readouterr().err


@pytest.mark.parametrize('value', ['nan', '-1', '0', 'soon'])
def test_the_cli_refuses_a_timeout_that_is_not_a_positive_number(value, capsys):
    with pytest.raises(SystemExit) as info:
        cli_main(['service', 'call', '/ocm/reset_world', RESET, '{}', '--timeout', value])
    assert info.value.code == 2
    assert '--timeout' in capsys.readouterr().err


def _cli(ros_env, *args, timeout=120):
    return subprocess.run([sys.executable, '-m', 'ocm_bringup.cli', *args], env=ros_env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def skill_server(launch, ros_session):
    from ocm_interfaces.srv import RunSkill

    proc = launch('ocm_skills', 'skill_server', '--ros-args', '-p', 'backend:=abstract',
                  '-p', 'task:=b')
    client = ros_session.node.create_client(RunSkill, '/ocm/run_skill')
    try:
        assert client.wait_for_service(timeout_sec=60.0)
    finally:
        ros_session.node.destroy_client(client)
    return proc


def test_end_to_end_huge_seed_is_refused_and_1e3_is_a_timeout(skill_server, ros_env):
    huge = _cli(ros_env, 'service', 'call', '/ocm/reset_world', RESET,
                '{seed: 9223372036854775808}')
    assert huge.returncode == 2, huge
    assert 'Traceback' not in huge.stderr and huge.stderr.count('\n') == 1, huge.stderr
    assert 'out of range' in huge.stderr
    ok = _cli(ros_env, 'service', 'call', '/ocm/run_skill', RUN,
              '{skill: arm_init, timeout_s: 1e3}')
    assert ok.returncode == 0, ok.stderr
    assert 'timeout_s: 1000.0' in ok.stdout and 'success: true' in ok.stdout
    assert skill_server.alive()


def test_send_goal_prints_briefly_and_the_scene_only_with_verbose(skill_server, ros_env):
    brief = _cli(ros_env, 'action', 'send_goal', '/ocm/execute_skill', EXECUTE,
                 '{skill: pick, object_id: yellow_cube}', '--feedback')
    assert brief.returncode == 0, brief.stderr
    assert 'Goal finished with status: SUCCEEDED' in brief.stdout
    assert 'scene: <ocm_interfaces/SceneState, --verbose prints it>' in brief.stdout
    assert 'held_object_id' not in brief.stdout and 'objects:' not in brief.stdout
    feedback = [line for line in brief.stdout.splitlines() if line.startswith('Feedback:')]
    assert feedback and all(len(line) < 200 for line in feedback), feedback
    assert len(brief.stdout.splitlines()) < 30, brief.stdout
    verbose = _cli(ros_env, 'action', 'send_goal', '/ocm/execute_skill', EXECUTE,
                   '{skill: place, object_id: red_cube}', '--verbose')
    assert verbose.returncode == 0, verbose.stderr
    assert 'held_object_id' in verbose.stdout and 'objects:' in verbose.stdout
