"""Fuzzing the nodes: 1,000 random or mutated requests to each service and action of the
skill server (abstract backend) and the reward node, then a check that both still run
and answer valid requests correctly.

Requests come from a seeded generator (``OCM_FUZZ_SEED`` overrides the seed): unicode
strings of every plane (NUL, control and bidi characters, a few of ~1 MB), known and
random ids, huge, negative, NaN and infinite numbers, task names and paths, mutated and
hostile task YAML, random scenes with random object counts, and mutations of a real
scene. The interfaces of one node are fuzzed concurrently, so BUSY answers may occur (on
the abstract backend every callback runs in the spin thread: none do); a BUSY or a
rejected goal is an answer. What may not happen: a call that gets no answer, a node
that dies, a success flag that disagrees with its error code, or an error message longer
than ``limits.MAX_ERROR_CHARS``.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
import math
import os
import random
import threading
import time

import pytest

from harness.processes import wait_for_service
from ocm_ros.client import RosCallError, ServerDiedError, SkillClient

pytestmark = [pytest.mark.ros, pytest.mark.slow]

REQUESTS_PER_INTERFACE = int(os.environ.get('OCM_FUZZ_REQUESTS', '1000'))
SEED = int(os.environ.get('OCM_FUZZ_SEED', '20261214'))
#: Per-call bound: every answer is expected in milliseconds; a node that needs more hangs.
CALL_TIMEOUT_S = 20.0
#: A stream stops after this many unanswered calls in a row (the node is stuck).
MAX_UNANSWERED_IN_A_ROW = 3

KNOWN_IDS = ['red_cube', 'yellow_cube', 'green_block', 'blue_block', 'ee', '', 'base_link']
SKILLS = ['arm_init', 'move', 'pick', 'place']
TASK_NAMES = ['a', 'b', 'c', 'd', 'task_b', 'e', '', '.', '..', '/', '/etc', '/etc/passwd',
              '/proc/self/environ', '/dev/zero', '/dev/stdin', '../../../../etc/shadow',
              '~/.ssh/id_rsa', 'b.yaml', 'tasks/task_b.yaml', '\0', 'b\0.yaml', 'B', ' b ']
TASK_B_YAML = """name: fuzz_b
objects:
  - {id: red_cube, shape: cube, color: red}
  - {id: yellow_cube, shape: cube, color: yellow}
placement: {x: [0.35, 0.65], y: [-0.25, 0.25], min_separation: 0.09}
target:
  reference: red_cube
  members:
    red_cube: {anchor: initial}
    yellow_cube: {relative_to: red_cube, offset: [0.0, 0.0, 0.05]}
max_steps: 20
"""
#: Code point ranges to draw characters from (no surrogates: they cannot be sent).
CHAR_RANGES = [(0x20, 0x7e), (0x00, 0x1f), (0x7f, 0xff), (0x300, 0x36f), (0x590, 0x6ff),
               (0x200b, 0x202e), (0x4e00, 0x9fff), (0xfeff, 0xfeff), (0xfff0, 0xffff),
               (0x1f600, 0x1f64f), (0x10000, 0x1ffff), (0xe0000, 0xe007f), (0x10fff0, 0x10ffff)]


_HUGE: list[str] = []
_POOLS: list[list[str]] = []


def _char_pools() -> list[list[str]]:
    """Characters of each range of CHAR_RANGES (up to 256 each), then all of them."""
    if not _POOLS:
        rng = random.Random(SEED)
        for low, high in CHAR_RANGES:
            span = range(low, high + 1)
            _POOLS.append([chr(c) for c in (span if len(span) <= 256
                                            else rng.sample(span, 256))])
        _POOLS.append([c for pool in _POOLS for c in pool])
    return _POOLS


def _huge_strings() -> list[str]:
    """Three strings of about 1 MB, made once for all fuzzers (from the same seed)."""
    if not _HUGE:
        rng = random.Random(SEED)
        _HUGE.extend(''.join(rng.choices(_char_pools()[-1], k=1_000_000 + rng.randrange(50_000)))
                     for _ in range(2))
        _HUGE.append('x' * 1_048_576)
    return _HUGE


class Fuzzer:
    """Seeded generator of request messages for the five ocm interfaces."""

    def __init__(self, seed: int, valid_scene) -> None:
        self.rng = random.Random(seed)
        self.valid_scene = valid_scene
        self.huge = _huge_strings()

    # -- scalars ----------------------------------------------------------------------
    def text(self, length: int | None = None) -> str:
        rng = self.rng
        if length is None:
            length = rng.choice([0, 1, 2, 5, 16, 64, 255, 256, 257, 1000, 5000, 70_000])
        # One plane, or all of them mixed.
        pool = rng.choice(_char_pools()) if rng.random() < 0.5 else _char_pools()[-1]
        return ''.join(rng.choices(pool, k=length))

    def string(self, known: list[str], huge_chance: float = 0.003) -> str:
        rng = self.rng
        roll = rng.random()
        if roll < huge_chance:
            return rng.choice(self.huge)
        if roll < 0.35:
            return rng.choice(known)
        if roll < 0.5:  # a known one, mangled
            base = rng.choice(known) or 'x'
            return rng.choice([base.upper(), f' {base}', f'{base}\0', f'{base}\0evil',
                               base * rng.randint(2, 300), base[::-1], f'{base}\n{base}',
                               f'../{base}', f'{base}\u202e'])
        return self.text()

    def name(self, known: list[str], short: bool) -> str:
        """A string for a field of a scene object; at most 16 characters when ``short``."""
        if short and self.rng.random() < 0.8:
            return self.rng.choice(known) if self.rng.random() < 0.5 else self.text(
                self.rng.randint(0, 16))
        return self.string(known)

    def real(self) -> float:
        rng = self.rng
        return rng.choice([
            0.0, -0.0, 1.0, -1.0, math.nan, math.inf, -math.inf, 1e-45, -1e-45, 1e-320,
            3.4e38, -3.4e38, 1e300, -1e300, 1.7976931348623157e308, 10.0, 10.0001, 1e6,
            rng.uniform(-2.0, 2.0), rng.uniform(-1e3, 1e3), rng.gauss(0.0, 1e10),
            rng.uniform(0.3, 0.7)])

    def timeout(self) -> float:
        return self.rng.choice([0.0, 0.0, 0.0, 1e-6, 0.001, 5.0, 3600.0, 3600.5, 1e9,
                                -1.0, -1e-9, self.real()])

    def int64(self) -> int:
        rng = self.rng
        return rng.choice([-2**63, -2**63 + 1, -2, -1, -1, 0, 1, 2, 2**31, 2**32, 2**53 + 1,
                           2**63 - 2, 2**63 - 1, rng.randint(-2**63, 2**63 - 1),
                           rng.randint(-10, 10**6)])

    def uint32(self) -> int:
        return self.rng.choice([0, 1, 2**31, 2**32 - 1, self.rng.randint(0, 2**32 - 1)])

    # -- scenes -----------------------------------------------------------------------
    def scene(self):
        """A random scene, or a real one with a few fields changed."""
        from ocm_interfaces.msg import ObjectState, SceneState

        rng = self.rng
        if rng.random() < 0.5:
            scene = _copy_scene(self.valid_scene)
            for _ in range(rng.randint(1, 4)):
                self._mutate_scene(scene)
            return scene
        scene = SceneState()
        count = rng.choice([0, 1, 2, 3, 4, 5, 10, 63, 64, 65, rng.randint(0, 300)])
        # Many objects get short strings, a few objects long ones (keeps the fuzzer fast).
        short = count > 10
        ids = [self.name(KNOWN_IDS, short) for _ in range(count)]
        for object_id in ids:
            obj = ObjectState(id=object_id,
                              shape=self.name(['cube', 'cylinder', 'holed_cube'], short),
                              color=self.name(['red', 'yellow', 'green', 'blue'], short))
            self._random_pose(obj.pose)
            obj.size.x, obj.size.y, obj.size.z = (rng.choice([0.05, self.real()])
                                                  for _ in range(3))
            obj.hole_side = rng.choice([0.0, 0.03, self.real()])
            scene.objects.append(obj)
        self._random_pose(scene.ee_pose)
        scene.gripper_closed = rng.random() < 0.5
        scene.held_object_id = self.string(KNOWN_IDS + ids[:3])
        scene.episode = self.uint32()
        scene.world_id = self.string(['', 'w', 'a' * 32])
        scene.header.frame_id = self.string(['base_link', 'world', ''])
        return scene

    def _random_pose(self, pose) -> None:
        rng = self.rng
        p, q = pose.position, pose.orientation
        p.x, p.y, p.z = (rng.choice([rng.uniform(-0.8, 0.8), self.real()]) for _ in range(3))
        q.w, q.x, q.y, q.z = rng.choice([(1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0),
                                         tuple(self.real() for _ in range(4))])

    def _mutate_scene(self, scene) -> None:
        rng = self.rng
        objects = scene.objects
        choice = rng.randrange(8)
        if choice == 0 and objects:
            objects[rng.randrange(len(objects))].id = self.string(KNOWN_IDS)
        elif choice == 1 and objects:
            obj = objects[rng.randrange(len(objects))]
            setattr(obj.pose.position, rng.choice('xyz'), self.real())
        elif choice == 2 and objects:
            obj = objects[rng.randrange(len(objects))]
            setattr(obj.size, rng.choice('xyz'), self.real())
        elif choice == 3:
            scene.held_object_id = self.string(KNOWN_IDS)
            scene.gripper_closed = rng.random() < 0.5
        elif choice == 4 and objects:
            objects.append(_copy_object(objects[rng.randrange(len(objects))]))  # duplicate
        elif choice == 5 and objects:
            del objects[rng.randrange(len(objects))]
        elif choice == 6:
            scene.episode = self.uint32()
            scene.world_id = self.string(['', 'w'])
        else:
            setattr(scene.ee_pose.orientation, rng.choice('wxyz'), self.real())

    # -- task YAML ----------------------------------------------------------------------
    def task_yaml(self) -> str:
        rng = self.rng
        roll = rng.random()
        if roll < 0.15:
            return ''
        if roll < 0.25:
            return TASK_B_YAML
        if roll < 0.6:  # mutated valid text
            text = list(TASK_B_YAML)
            for _ in range(rng.randint(1, 12)):
                where = rng.randrange(len(text) + 1)
                action = rng.randrange(3)
                if action == 0 and text:
                    del text[min(where, len(text) - 1)]
                elif action == 1:
                    text.insert(where, rng.choice(':[]{}-&*!|>%@`\'"#,\n\t \0'))
                else:
                    text.insert(where, str(self.real()))
            return ''.join(text)
        if roll < 0.7:  # nesting and alias bombs
            depth = rng.choice([40, 1000, 50_000])
            return rng.choice(['[' * depth + ']' * depth, '{a: ' * depth + '1' + '}' * depth,
                               _alias_bomb(rng.randint(3, 9))])
        if roll < 0.8:
            return rng.choice(['!!python/object/apply:os.system ["true"]', '--- !!binary AAAA',
                               'name: x\nobjects: ' + '[{id: a}, ' * 200 + ']',
                               'objects: [{id: ' + 'a' * 100_000 + '}]'])
        if roll < 0.82:
            return rng.choice(self.huge)
        return self.text()


def _alias_bomb(levels: int) -> str:
    """YAML whose aliases expand to 9**levels items (tiny text, huge if walked)."""
    lines = ['a0: &a0 [x, x, x, x, x, x, x, x, x]']
    for i in range(1, levels + 1):
        lines.append(f'a{i}: &a{i} [' + ', '.join([f'*a{i - 1}'] * 9) + ']')
    return '\n'.join(lines) + f'\nname: *a{levels}\n'


def _copy_object(obj):
    from rclpy.serialization import deserialize_message, serialize_message

    return deserialize_message(serialize_message(obj), type(obj))


def _copy_scene(scene):
    return _copy_object(scene)


def _strings(msg):
    """The top-level string fields of a request."""
    return [v for v in (getattr(msg, n) for n in msg.get_fields_and_field_types())
            if isinstance(v, str)]


def describe(msg) -> str:
    """A short description of a request: every field, long strings by length."""
    parts = []
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        if isinstance(value, str):
            shown = repr(value) if len(value) <= 40 else f'{value[:20]!r}...({len(value)} chars)'
        elif hasattr(value, 'objects'):
            shown = f'<scene: {len(value.objects)} objects>'
        elif hasattr(value, '__len__') and len(value) > 12:  # arrays (test_fuzz_graph)
            shown = f'<{len(value)} items: {repr(list(value[:3]))[:80]}...>'
        else:
            shown = repr(value)
        parts.append(f'{name}={shown}')
    return f'{type(msg).__name__}({", ".join(parts)})'


@dataclass
class Stream:
    """The record of one interface's fuzzing."""

    name: str
    counts: Counter = field(default_factory=Counter)
    codes: Counter = field(default_factory=Counter)  # answers by error_code (13: BUSY)
    problems: list = field(default_factory=list)
    in_flight: str = ''
    elapsed_s: float = 0.0
    previous: list = field(default_factory=list)  # the last requests before the current
    slowest: list = field(default_factory=list)  # (seconds, request) of the slowest calls

    def timed(self, seconds: float, request: str) -> None:
        self.slowest = sorted(self.slowest + [(seconds, request)], reverse=True)[:3]

    def problem(self, text: str) -> None:
        if len(self.problems) < 20:
            self.problems.append(text)


def _check_answer(stream: Stream, request, response) -> None:
    from ocm_core import limits

    stream.counts['success' if response.success else 'failure'] += 1
    stream.codes[int(response.error_code)] += 1
    if bool(response.success) != (response.error_code == 0):
        stream.counts['inconsistent'] += 1
        stream.problem(f'success={response.success} but error_code={response.error_code}: '
                       f'{describe(request)}')
    if len(response.error_msg) > limits.MAX_ERROR_CHARS:
        stream.counts['long_error'] += 1
        stream.problem(f'error_msg of {len(response.error_msg)} chars '
                       f'({response.error_msg[:120]!r}...) for {describe(request)}')


def _run_stream(stream: Stream, make_request, call, process,
                requests: int | None = None) -> None:
    unanswered_in_a_row = 0
    for _ in range(REQUESTS_PER_INTERFACE if requests is None else requests):
        if not process.alive():
            stream.counts['not_sent_node_dead'] += 1
            continue
        request = make_request()
        stream.in_flight = describe(request)
        if max((len(v) for v in _strings(request)), default=0) >= 1_000_000:
            stream.counts['sent_1MB_string'] += 1
        start = time.monotonic()
        try:
            response = call(request)
        except ServerDiedError as err:
            stream.counts['unanswered'] += 1
            stream.problem(f'node died during {stream.in_flight} (after '
                           f'{" then ".join(stream.previous) or "nothing"}): {err}')
            continue
        except RosCallError as err:
            if 'was rejected' in str(err):
                stream.counts['rejected'] += 1
                unanswered_in_a_row = 0
                continue
            stream.counts['unanswered'] += 1
            stream.problem(f'no answer to {stream.in_flight}: {err}')
            unanswered_in_a_row += 1
            if unanswered_in_a_row >= MAX_UNANSWERED_IN_A_ROW:
                stream.problem('stream stopped: the node no longer answers')
                return
            continue
        except Exception as err:  # noqa: BLE001 - the client could not even send it
            stream.counts['unsendable'] += 1
            stream.problem(f'could not send {stream.in_flight}: {type(err).__name__}: {err}')
            continue
        finally:
            stream.elapsed_s += time.monotonic() - start
            stream.timed(time.monotonic() - start, stream.in_flight)
            stream.previous = (stream.previous + [stream.in_flight])[-2:]
            stream.in_flight = ''
        unanswered_in_a_row = 0
        _check_answer(stream, request, response)


@pytest.mark.timeout(1200)
def test_fuzzed_requests_get_answers_and_the_nodes_keep_serving(launch, ros_session):
    from ocm_interfaces.action import ExecuteSkill
    from ocm_interfaces.srv import ComputeReward, ResetWorld, RunSkill, SetTask

    skill_server = launch('ocm_skills', 'skill_server', '--ros-args', '-p',
                          'backend:=abstract', '-p', 'task:=b')
    reward_node = launch('ocm_learner', 'reward_node', '--ros-args', '-p', 'task:=b')
    wait_for_service(ros_session, RunSkill, '/ocm/run_skill')
    wait_for_service(ros_session, ComputeReward, '/ocm/compute_reward')
    skills = SkillClient(ros_session, timeout_s=CALL_TIMEOUT_S,
                         processes={'skill_server': skill_server,
                                    'reward_node': reward_node})
    valid = skills.reset_world(seed=1)
    assert valid.success, valid.error_msg
    session = ros_session

    def service(srv, name, process):
        return lambda request: session.call_service(srv, name, request,
                                                    timeout_s=CALL_TIMEOUT_S,
                                                    process_alive=process.alive)

    def action(request):
        _status, result = session.send_goal(ExecuteSkill, '/ocm/execute_skill', request,
                                            timeout_s=CALL_TIMEOUT_S,
                                            process_alive=skill_server.alive)
        return result

    def reset_request(f):
        return ResetWorld.Request(seed=f.int64())

    def run_request(f):
        return RunSkill.Request(skill=f.string(SKILLS), object_id=f.string(KNOWN_IDS),
                                timeout_s=f.timeout())

    def goal_request(f):
        return ExecuteSkill.Goal(skill=f.string(SKILLS), object_id=f.string(KNOWN_IDS),
                                 timeout_s=f.timeout())

    def task_request(f):
        request = SetTask.Request(task=f.string(TASK_NAMES), task_yaml=f.task_yaml())
        if f.rng.random() < 0.3:
            request.initial_scene = f.scene()
        return request

    def reward_request(f):
        return ComputeReward.Request(scene=f.scene())

    plans = [
        ('ResetWorld', reset_request, service(ResetWorld, '/ocm/reset_world', skill_server),
         skill_server),
        ('RunSkill', run_request, service(RunSkill, '/ocm/run_skill', skill_server),
         skill_server),
        ('ExecuteSkill', goal_request, action, skill_server),
        ('SetTask', task_request, service(SetTask, '/ocm/set_task', reward_node),
         reward_node),
        ('ComputeReward', reward_request,
         service(ComputeReward, '/ocm/compute_reward', reward_node), reward_node),
    ]
    streams, workers = [], []
    started = time.monotonic()
    for index, (name, make, call, process) in enumerate(plans):
        fuzzer = Fuzzer(SEED + index, valid.scene)
        stream = Stream(name)
        streams.append(stream)
        workers.append(threading.Thread(target=_run_stream, name=f'fuzz_{name}',
                                        args=(stream, lambda f=fuzzer, m=make: m(f), call,
                                              process), daemon=True))
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join(1000.0)
    elapsed = time.monotonic() - started
    report = '\n'.join(
        [f'fuzz seed {SEED}, {elapsed:.0f} s; skill server alive: {skill_server.alive()}, '
         f'reward node alive: {reward_node.alive()}']
        + [f'  {s.name:14s} {dict(s.counts)}, error codes {dict(sorted(s.codes.items()))}, '
           f'{s.elapsed_s:.0f} s in calls, slowest: '
           + '; '.join(f'{sec:.2f} s {req}' for sec, req in s.slowest) for s in streams]
        + [f'  {s.name}: {p}' for s in streams for p in s.problems])
    print(report)
    assert not any(w.is_alive() for w in workers), f'a fuzz stream hung:\n{report}'

    # Both nodes run and answer valid requests correctly.
    assert skill_server.alive() and reward_node.alive(), \
        f'{report}\n--- skill server log tail:\n{skill_server.output()[-3000:]}\n' \
        f'--- reward node log tail:\n{reward_node.output()[-3000:]}'
    reset = skills.reset_world(seed=7)
    assert reset.success and reset.seed == 7, reset.error_msg
    assert [o.id for o in reset.scene.objects] == ['red_cube', 'yellow_cube', 'green_block',
                                                   'blue_block']
    picked = skills.run_skill('pick', 'yellow_cube')
    assert picked.success and picked.scene.held_object_id == 'yellow_cube', picked.error_msg
    placed = skills.execute('place', 'red_cube')
    assert placed.success, placed.error_msg
    task = skills.set_task(task='b', initial_scene=reset.scene)
    assert task.success, task.error_msg
    before = skills.compute_reward(reset.scene)
    assert before.success and math.isfinite(before.reward), before.error_msg
    assert list(before.member_ids) == ['yellow_cube'] and not before.task_complete
    after = skills.compute_reward(placed.scene)
    assert after.success and after.task_complete and after.reward == pytest.approx(10.0), \
        after.error_msg

    for stream in streams:
        answered = sum(stream.counts[k] for k in ('success', 'failure', 'rejected'))
        assert answered == REQUESTS_PER_INTERFACE, f'{stream.name}:\n{report}'
        assert not stream.counts['inconsistent'], f'{stream.name}:\n{report}'
        assert not stream.counts['long_error'], f'{stream.name}:\n{report}'
        assert stream.counts['failure'] > 0, f'{stream.name}: the fuzzer found no bad ' \
                                             f'request at all:\n{report}'
