"""Tasks as data: the YAML task files of ``ocm_core/tasks`` and their loader.

A task names its objects and distractor blocks, how they are placed at random on the
table, the Objects Target Configuration (OTC, equation (2) of Liu et al. 2020), the
reward constants, the success tolerances and the episode length. The schema is the
pydantic model :class:`TaskFile` (fields, types, bounds and every default, once);
:func:`task_json_schema` (``python -m ocm_core.task --schema``) exports it as JSON Schema.
A file looks like this (task b)::

    name: task_b
    description: pick the yellow cube and place it on the red cube
    objects:                          # scene order: objects, then distractors
      - {id: red_cube, shape: cube, color: red}
      - {id: yellow_cube, shape: cube, color: yellow}
    distractors:
      - {id: green_block, shape: cube, color: green}
    placement: {x: [0.35, 0.65], y: [-0.25, 0.25], min_separation: 0.09}
    target:
      on_top_of: {yellow_cube: red_cube}    # or, as offsets (the file's form):
      # reference: red_cube
      # members:
      #   red_cube: {anchor: initial}
      #   yellow_cube: {relative_to: red_cube, offset: [0.0, 0.0, 0.05]}
    reward:
      r_final: 10.0
      invalid_action_penalty: -1.0
      execution_failure_penalty: -5.0
      linear: {step: -1.0, success: 1.0}
    success: {position_tolerance: 0.015, orientation_tolerance: 0.1}
    max_steps: 20

Relations (``on_top_of``, ``inside``, ``towers``, ``ee_over``) compile to the offsets the
skills produce (:meth:`TaskFile._member_spec`), so both forms give the same
:class:`Task`. Loading validates everything, including that the skills can produce the
target (:func:`check_producible`, ``planner.plan_steps``); a problem raises
:class:`TaskValidationError` naming the file, the field (dotted path) and the reason, in
one line. docs/tasks.md explains the fields at length, what matching compares, and how
to write a task of your own.
"""

from dataclasses import dataclass
from functools import cached_property
import importlib.resources
import math
import os
from pathlib import Path
import re
import reprlib
import stat
from typing import Annotated, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    field_validator,
    model_validator,
    PrivateAttr,
    Strict,
    Tag,
    ValidationError,
)
import yaml

from . import cell
from .limits import (
    check_name,
    MAX_ECHO_CHARS,
    MAX_ERROR_CHARS,
    MAX_NAME_CHARS,
    MAX_OBJECTS,
    MAX_TASK_YAML_BYTES,
    MAX_YAML_DEPTH,
)
from .scene import Scene

SHAPES = ('cube', 'cylinder', 'holed_cube')

#: ``source`` of a task not read from a file.
MEMORY_SOURCE = '<memory>'

#: Colour names usable in task files, RGBA in [0, 1].
COLORS = {
    'red': (0.85, 0.10, 0.10, 1.0),
    'green': (0.10, 0.65, 0.20, 1.0),
    'blue': (0.10, 0.30, 0.90, 1.0),
    'yellow': (0.95, 0.85, 0.10, 1.0),
    'orange': (0.95, 0.50, 0.05, 1.0),
    'purple': (0.55, 0.15, 0.70, 1.0),
    'white': (0.95, 0.95, 0.95, 1.0),
    'gray': (0.50, 0.50, 0.50, 1.0),
    'black': (0.10, 0.10, 0.10, 1.0),
    'brown': (0.55, 0.35, 0.15, 1.0),
}

#: Default dimensions (m) per shape (5 cm blocks as in the paper).
DEFAULT_DIMENSIONS = {
    'cube': {'edge': 0.05},
    'cylinder': {'radius': 0.015, 'height': 0.05},
    'holed_cube': {'edge': 0.05, 'hole_side': 0.036},
}

#: Radial clearance (m) a cylinder needs to go into a hole.
HOLE_CLEARANCE = 0.001

#: Reserved member id of the end effector.
EE_ID = 'ee'

_QUAT_TOL = 1e-3


#: Upper bound of ``placement.max_attempts`` (rejection-sampling tries per object).
MAX_PLACEMENT_ATTEMPTS = 100_000
#: Candidate positions drawn for one initial scene, over all objects and restarts, before
#: giving up. Bounds the work of an infeasible placement (the load-time feasibility check
#: runs inside the reward node's SetTask): 1 KB of YAML must not stall a node.
MAX_PLACEMENT_CANDIDATES = 20_000


class TaskValidationError(ValueError):
    """A task file is malformed. ``file``, ``field`` (dotted path) and ``problem``."""

    def __init__(self, file, field, problem):
        # Bounded: field paths and problems quote task content, which may be huge.
        self.file = _clip(str(file), MAX_NAME_CHARS)
        self.field = _clip(str(field), MAX_NAME_CHARS)
        self.problem = _clip(str(problem), MAX_ERROR_CHARS)
        super().__init__(f'{self.file}: {self.field}: {self.problem}')


class TaskPathError(FileNotFoundError):
    """A task name or path that cannot be used: unknown, not allowed, or not a task file."""


#: File name endings of task files.
YAML_SUFFIXES = ('.yaml', '.yml')

# A built-in task name (as opposed to a path): 'b', 'task_b', 'B'.
_TASK_NAME = re.compile(r'[A-Za-z0-9_-]+')


def _clip(text: str, limit: int) -> str:
    """``text`` cut to ``limit`` characters, saying how long it was."""
    return text if len(text) <= limit else f'{text[:limit]}... ({len(text)} chars)'


# Short, bounded reprs of values quoted in validation errors (a huge string or list from a
# request must not come back whole, nor take long to format).
_REPR = reprlib.Repr()
_REPR.maxstring = _REPR.maxother = MAX_ECHO_CHARS
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 8
_REPR.maxlevel = 3


def _show(value) -> str:
    """repr of ``value``, shortened for an error message."""
    return _REPR.repr(value)


def _readonly(a: np.ndarray) -> np.ndarray:
    # Cached task arrays are shared: make accidental in-place edits fail loudly.
    a.flags.writeable = False
    return a


@dataclass(frozen=True, kw_only=True)
class ObjectSpec:
    """One object of a task. Dimensions in m; upright with the hole (if any) vertical.

    Built by :meth:`ObjectModel.spec` (the defaults live in the schema).
    """

    id: str
    shape: str
    color: str
    rgba: tuple
    edge: float
    radius: float
    cylinder_height: float
    hole_side: float
    mass: float

    @property
    def height(self) -> float:
        return self.cylinder_height if self.shape == 'cylinder' else self.edge

    @property
    def half_extent_xy(self) -> float:
        """Half of the xy extent (cube half edge, cylinder radius)."""
        return self.radius if self.shape == 'cylinder' else 0.5 * self.edge

    @property
    def footprint_radius(self) -> float:
        """Radius of the xy circle enclosing the footprint at any yaw."""
        return self.radius if self.shape == 'cylinder' else 0.5 * math.sqrt(2.0) * self.edge

    @property
    def size(self) -> tuple:
        """Full extents (x, y, z) of the upright object."""
        w = 2.0 * self.half_extent_xy
        return (w, w, self.height)


@dataclass(frozen=True, kw_only=True)
class PlacementSpec:
    """Initial placement randomisation: xy uniform in the rectangle ``x`` x ``y``."""

    x: tuple
    y: tuple
    min_separation: float
    yaw_range: float
    max_attempts: int


@dataclass(frozen=True, kw_only=True)
class MemberSpec:
    """One member of the OTC. Exactly one of anchor / relative_to / position is set.

    ``quaternion`` is None (default by kind), 'initial' or a unit (w, x, y, z) tuple.
    """

    id: str
    anchor: str | None
    relative_to: str | None
    offset: tuple
    position: tuple | None
    quaternion: object


@dataclass(frozen=True)
class TargetConfiguration:
    """An instantiated OTC: absolute member poses, reference first.

    ``poses`` is (K, 7) ``[x, y, z, qw, qx, qy, qz]``.
    """

    member_ids: tuple
    poses: np.ndarray

    @property
    def reference(self) -> str:
        return self.member_ids[0]

    def as_dict(self) -> dict:
        """Equation (2): ``{id: (x, y, z, (qw, qx, qy, qz))}``."""
        return {m: (*p[:3].tolist(), tuple(p[3:].tolist()))
                for m, p in zip(self.member_ids, self.poses)}


@dataclass(frozen=True, kw_only=True)
class Task:
    """A validated task. Build it with :func:`load_task` (keywords only, no defaults:
    the defaults of task files live in the schema, :class:`TaskFile`)."""

    name: str
    description: str
    objects: tuple
    distractors: tuple
    placement: PlacementSpec
    reference: str
    members: tuple            # MemberSpec, reference first
    r_final: float
    invalid_action_penalty: float
    execution_failure_penalty: float
    linear_step_reward: float
    linear_success_reward: float
    position_tolerance: float
    orientation_tolerance: float
    max_steps: int
    terminate_on_success: bool
    source: str

    # -- objects --------------------------------------------------------------------------
    @cached_property
    def all_objects(self) -> tuple:
        """Task objects then distractors: the scene order."""
        return self.objects + self.distractors

    @cached_property
    def object_ids(self) -> tuple:
        return tuple(o.id for o in self.all_objects)

    @property
    def n_objects(self) -> int:
        return len(self.objects) + len(self.distractors)

    def index(self, object_id: str) -> int:
        """Scene index of an object; ``ee`` maps to N (the EE row of member poses)."""
        if object_id == EE_ID:
            return self.n_objects
        return self.object_ids.index(object_id)

    def spec(self, object_id: str) -> ObjectSpec:
        return self.all_objects[self.object_ids.index(object_id)]

    @cached_property
    def sizes(self) -> np.ndarray:
        """(N, 3) full extents of the objects, scene order (cached, read-only)."""
        return _readonly(np.array([o.size for o in self.all_objects], dtype=np.float64))

    @cached_property
    def heights(self) -> np.ndarray:
        return _readonly(self.sizes[:, 2].copy())

    @cached_property
    def hole_sides(self) -> np.ndarray:
        return _readonly(np.array([o.hole_side for o in self.all_objects], dtype=np.float64))

    # -- target ---------------------------------------------------------------------------
    @cached_property
    def member_ids(self) -> tuple:
        """OTC member ids, reference first (K of them)."""
        return tuple(m.id for m in self.members)

    @cached_property
    def member_indices(self) -> np.ndarray:
        """(K,) row of each member in ``Scene.member_poses()`` (objects, then EE = N)."""
        return _readonly(np.array([self.index(m) for m in self.member_ids], dtype=np.intp))

    def current_configuration(self, scene: Scene) -> np.ndarray:
        """The OCC of a scene: (K, 7) member poses, reference first."""
        return scene.member_poses()[self.member_indices]

    def instantiate_target(self, initial_scene: Scene) -> TargetConfiguration:
        """Resolve anchors and relative members against the initial scene: (K, 7) poses."""
        specs = {m.id: m for m in self.members}
        init = initial_scene.member_poses()
        resolved = {}

        def initial_pose(mid):
            return init[self.index(mid)]

        def resolve(mid):
            if mid in resolved:
                return resolved[mid]
            if mid not in specs:       # relative_to a non-member: its initial pose
                return initial_pose(mid).copy()
            m = specs[mid]
            pose = np.empty(7)
            if m.anchor is not None:
                pose[:] = initial_pose(mid)
            elif m.relative_to is not None:
                pose[:3] = resolve(m.relative_to)[:3] + np.asarray(m.offset)
            else:
                pose[:3] = m.position
            if m.anchor is None:
                if isinstance(m.quaternion, tuple):
                    pose[3:] = m.quaternion
                elif m.quaternion == 'initial' or m.relative_to is not None:
                    pose[3:] = initial_pose(mid)[3:]
                elif mid == EE_ID:
                    pose[3:] = cell.EE_DOWN_QUATERNION
                else:
                    pose[3:] = cell.IDENTITY_QUATERNION
            resolved[mid] = pose
            return pose

        poses = np.stack([resolve(m.id) for m in self.members])
        return TargetConfiguration(self.member_ids, poses)

    # -- initial scenes -------------------------------------------------------------------
    def sample_initial_scene(self, np_random: np.random.Generator) -> Scene:
        """A random initial scene: objects resting upright on the table, non-overlapping
        (centres >= min_separation apart), inside the placement rectangle and the UR5
        reach, yaw in [-yaw_range, yaw_range]; EE at home pointing down, gripper open.

        Uses only ``np_random``, so a seed gives the same scene in every environment.
        """
        p = self.placement
        n = self.n_objects
        lo = np.array([p.x[0], p.y[0]])
        hi = np.array([p.x[1], p.y[1]])
        min_sep2 = p.min_separation ** 2
        heights = self.heights
        budget = MAX_PLACEMENT_CANDIDATES
        for _restart in range(20):
            xy = np.empty((n, 2))
            ok = True
            for i in range(n):
                for _attempt in range(min(p.max_attempts, budget)):
                    budget -= 1
                    cand = np_random.uniform(lo, hi)
                    if not cell.table_hover_reachable(cand, heights[i]):
                        continue
                    gap = xy[:i] - cand
                    if i and np.min(np.einsum('ij,ij->i', gap, gap)) < min_sep2:
                        continue
                    xy[i] = cand
                    break
                else:
                    ok = False
                    break
            if ok or budget <= 0:
                break
        if not ok:
            raise RuntimeError(f'{self.source}: could not place {n} objects with '
                               f'min_separation {p.min_separation}')
        positions = np.column_stack([xy, cell.TABLE_Z + 0.5 * heights])
        quats = np.tile(np.array(cell.IDENTITY_QUATERNION), (n, 1))
        if p.yaw_range > 0.0:
            yaw = np_random.uniform(-p.yaw_range, p.yaw_range, size=n)
            quats = np.column_stack([np.cos(yaw / 2), np.zeros(n), np.zeros(n), np.sin(yaw / 2)])
        return Scene(self.object_ids, positions, quats, np.array(cell.HOME_EE_POSITION),
                     np.array(cell.EE_DOWN_QUATERNION), False, None, self.sizes,
                     self.hole_sides)

    def make_scene(self, positions, quaternions, ee_position, ee_quaternion,
                   gripper_closed=False, held=None) -> Scene:
        """A Scene of this task's objects with sizes and holes filled in (for the physics
        env and the perception node)."""
        return Scene(self.object_ids, positions, quaternions, ee_position, ee_quaternion,
                     gripper_closed, held, self.sizes, self.hole_sides)


# ---------------------------------------------------------------------------------------
# Loading and validation
# ---------------------------------------------------------------------------------------

def tasks_dir() -> Path:
    """Directory of the shipped task files (package data)."""
    try:
        path = Path(str(importlib.resources.files('ocm_core') / 'tasks'))
        if path.is_dir():
            return path
    except (ModuleNotFoundError, TypeError):
        pass
    return Path(__file__).resolve().parent / 'tasks'


def available_tasks() -> list:
    """Names of the shipped tasks (``task_a`` ...)."""
    return sorted(p.stem for p in tasks_dir().glob('*.yaml'))


def _builtin_names() -> str:
    """'a, b, c, d': the shipped tasks by their short names."""
    return ', '.join(n[len('task_'):] if n.startswith('task_') else n
                     for n in available_tasks())


def _resolve_path(name_or_path) -> Path:
    if not str(name_or_path).strip():
        raise TaskPathError(f'no task given: name a built-in task ({_builtin_names()}) or a '
                            'task file (.yaml)')
    path = Path(name_or_path)
    if path.suffix in YAML_SUFFIXES or path.exists():
        if path.is_file():
            return path
        if path.exists():
            raise TaskPathError(f'{path} is not a task file (a regular .yaml file)')
        raise TaskPathError(f'task file {path} does not exist')
    name = str(name_or_path).lower()
    if not name.startswith('task_'):
        name = f'task_{name}'
    path = tasks_dir() / f'{name}.yaml'
    if not path.is_file():
        raise TaskPathError(f'unknown task {_show(name_or_path)}; shipped tasks: '
                            f'{available_tasks()} (or give a path to a .yaml file)')
    return path


def load_task(name_or_path) -> Task:
    """Load and validate a task: 'a'..'d', 'task_b', or a path to a YAML file.

    Any path is accepted: this is for the user's own command line (CLI, trainer, a node's
    start-up parameter). Requests from the network go through :func:`load_allowed_task`.
    A :class:`Task` is returned unchanged. Raises TaskValidationError on a bad file and
    TaskPathError (a FileNotFoundError) when there is no such task.
    """
    if isinstance(name_or_path, Task):
        return name_or_path
    path = _resolve_path(name_or_path)
    return parse_task_yaml(read_task_text(path), source=str(path))


# -- bounded reading and parsing ------------------------------------------------------------

class _TaskYamlLoader(yaml.SafeLoader):
    """yaml.SafeLoader without anchors and aliases and with a nesting limit.

    Aliases let a few hundred bytes expand to gigabytes once walked or printed (the
    "billion laughs"); a task file has no use for them. The nesting limit keeps the
    recursive composer far from Python's recursion limit.
    """

    def __init__(self, stream) -> None:
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent, index):
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent) or getattr(event, 'anchor', None):
            raise yaml.composer.ComposerError(
                None, None, 'YAML anchors and aliases (&name, *name) are not supported in '
                'task files', event.start_mark)
        if self._depth >= MAX_YAML_DEPTH:
            raise yaml.composer.ComposerError(
                None, None, f'nested deeper than {MAX_YAML_DEPTH} levels', event.start_mark)
        self._depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node, deep=False):
        # YAML 1.1 reads the plain words on/off/yes/no as booleans, so `on: {a: b}` would
        # be {True: ...}. A key of a task file is always a name: such keys are read as
        # the word written (values keep YAML's booleans).
        if isinstance(node, yaml.MappingNode):
            for key, _value in node.value:
                if (isinstance(key, yaml.ScalarNode) and key.tag == _YAML_BOOL
                        and key.style is None and key.value.lower() not in ('true', 'false')):
                    key.tag = _YAML_STR
        return super().construct_mapping(node, deep=deep)


_YAML_BOOL = 'tag:yaml.org,2002:bool'
_YAML_STR = 'tag:yaml.org,2002:str'


def parse_task_yaml(text: str, source=MEMORY_SOURCE) -> Task:
    """Validate the YAML text of a task file and build the Task (bounded work).

    Refused with TaskValidationError before any real work: more than MAX_TASK_YAML_BYTES,
    YAML anchors or aliases, nesting deeper than MAX_YAML_DEPTH, more than MAX_OBJECTS
    objects and distractors; after validation, a name or object id longer than
    MAX_NAME_CHARS. Error messages quote at most a short part of the text.
    """
    if len(text) > MAX_TASK_YAML_BYTES or len(text.encode('utf-8', 'replace')) > \
            MAX_TASK_YAML_BYTES:
        raise TaskValidationError(source, '<file>', f'{len(text)} characters of YAML; the '
                                                    f'limit is {MAX_TASK_YAML_BYTES} bytes')
    try:
        data = yaml.load(text, Loader=_TaskYamlLoader)  # noqa: S506 - a SafeLoader
    except yaml.YAMLError as exc:
        raise TaskValidationError(source, '<file>', f'invalid YAML: {exc}') from None
    if isinstance(data, dict):
        count = sum(len(data[k]) for k in ('objects', 'distractors')
                    if isinstance(data.get(k), list))
        if count > MAX_OBJECTS:
            raise TaskValidationError(source, 'objects', f'{count} objects and distractors; '
                                                         f'the limit is {MAX_OBJECTS}')
    task = task_from_dict(data, source=source, producible=True)
    # Names travel in messages (SceneState ids, SetTask answers): keep them short.
    n = len(task.objects)
    for field, value in [('name', task.name)] + [
            (f'objects[{i}].id' if i < n else f'distractors[{i - n}].id', oid)
            for i, oid in enumerate(task.object_ids)]:
        reason = check_name(value, 'the value')
        if reason is not None:
            raise TaskValidationError(source, field, reason)
    return task


def read_task_text(path) -> str:
    """Text of a task file: a regular file of at most MAX_TASK_YAML_BYTES, UTF-8.

    Never blocks and never reads more than the limit: a FIFO, a device (/dev/zero), a
    directory or a socket is refused from its ``stat`` without opening it, and the file
    is opened non-blocking and checked again on the open descriptor.
    """
    path = str(path)

    def refuse(problem):
        raise TaskPathError(f'task file {_clip(path, MAX_NAME_CHARS)}: {problem}')

    try:
        info = os.stat(path)
        if not stat.S_ISREG(info.st_mode):
            refuse('not a regular file')
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC)
    except (OSError, ValueError) as err:
        refuse(getattr(err, 'strerror', None) or str(err))
    with os.fdopen(fd, 'rb') as f:
        info = os.fstat(f.fileno())
        if not stat.S_ISREG(info.st_mode):
            refuse('not a regular file')
        if info.st_size > MAX_TASK_YAML_BYTES:
            refuse(f'{info.st_size} bytes; the limit is {MAX_TASK_YAML_BYTES}')
        data = f.read(MAX_TASK_YAML_BYTES + 1)
    if len(data) > MAX_TASK_YAML_BYTES:
        refuse(f'more than {MAX_TASK_YAML_BYTES} bytes')
    try:
        return data.decode('utf-8')
    except UnicodeDecodeError as err:
        raise TaskValidationError(path, '<file>', f'not UTF-8 text ({err.reason} at byte '
                                                  f'{err.start})') from None


def _inside(path: str, folder: str) -> bool:
    return os.path.commonpath([path, folder]) == folder


def resolve_task_request(task: str, task_dirs=(), dirs_param: str = 'task_dirs') -> Path:
    """The task file a request names, if it may be read; TaskPathError otherwise.

    Pure path logic for requests from the network (SetTask): nothing outside the allowed
    folders is opened, and a path that names a place outside them is refused from its
    text alone, so the answer is "not allowed" whether it exists or not. Allowed folders:
    the built-in tasks folder and ``task_dirs``. ``task`` is a built-in task name ('b',
    'task_b') or a path ending in .yaml/.yml; a relative path is looked up in each
    allowed folder in turn. Symlinks and '..' are resolved (os.path.realpath) before the
    check, so neither leads out.
    ``dirs_param`` names the setting that lists ``task_dirs``, for the messages.
    """
    given = [os.path.abspath(tasks_dir())] + [os.path.abspath(d) for d in task_dirs]
    folders = [os.path.realpath(d) for d in given]
    builtin = folders[0]
    shown = f'{builtin} or a folder of {dirs_param} ' + (
        f'({[str(d) for d in task_dirs]})' if task_dirs else '(none set)')
    names = _builtin_names()
    task = str(task)
    reason = check_name(task, 'the task name')
    if reason is not None:
        raise TaskPathError(f'{reason}')
    if not task.strip():
        raise TaskPathError(f'no task given: name a built-in task ({names}) or a task file '
                            f'(.yaml) in {shown}')
    if _TASK_NAME.fullmatch(task):
        name = task.lower()
        path = Path(builtin) / f'{name if name.startswith("task_") else "task_" + name}.yaml'
        if path.is_file():
            return path
        raise TaskPathError(f'unknown task {_show(task)}; built-in tasks: {names} (or a task '
                            f'file (.yaml) in {shown})')
    # First by the names alone (no file system access at all), then with symlinks and '..'
    # resolved: both must land inside an allowed folder.
    lexical = [os.path.normpath(os.path.join(folder, task)) for folder in given]
    lexical = [c for c in lexical if any(_inside(c, f) for f in given + folders)]
    if not lexical:
        raise TaskPathError(f'{_show(task)} is not allowed: task files must lie in {shown}')
    if not task.endswith(YAML_SUFFIXES):
        raise TaskPathError(f'{_show(task)} is not a task file: task files end in .yaml or '
                            f'.yml and lie in {shown}')
    for candidate in lexical:
        real = os.path.realpath(candidate)
        if not any(_inside(real, f) for f in folders):
            # A symlink out of the folder (existing target or not: no oracle).
            raise TaskPathError(f'{_show(task)} is not allowed: task files must lie in '
                                f'{shown}')
        try:
            info = os.stat(real)
        except OSError:
            continue
        if not real.endswith(YAML_SUFFIXES):
            raise TaskPathError(f'{_show(task)} is not a task file: task files end in .yaml '
                                f'or .yml and lie in {shown}')
        if not stat.S_ISREG(info.st_mode):
            raise TaskPathError(f'task file {_show(task)} is not a regular file')
        return Path(real)
    raise TaskPathError(f'task file {_show(task)} does not exist in {shown}')


def load_allowed_task(task: str, task_dirs=(), dirs_param: str = 'task_dirs') -> Task:
    """:func:`load_task` for requests from the network: only allowed folders, bounded."""
    path = resolve_task_request(task, task_dirs, dirs_param)
    return parse_task_yaml(read_task_text(path), source=str(path))


# ---------------------------------------------------------------------------------------
# The schema (pydantic v2): every field, type, bound and default of a task file, once
# ---------------------------------------------------------------------------------------

class _ProblemError(ValueError):
    """A validation problem here (or at the sub-path ``at`` below here), in our words."""

    def __init__(self, message: str, at: tuple) -> None:
        super().__init__(message)
        self.message, self.at = message, at


def _problem(message: str, *at) -> _ProblemError:
    return _ProblemError(message, at)


def _non_empty_string(value):
    if not isinstance(value, str) or not value:
        raise _problem(f'expected a non-empty string, got {_show(value)}')
    return value


def _numbers(n: int):
    """Before-validator: a list (or tuple) of exactly ``n`` items, as a tuple."""
    def check(value):
        if not isinstance(value, (list, tuple)):
            raise _problem(f'expected a list of {n} numbers, got {type(value).__name__}')
        if len(value) != n:
            raise _problem(f'expected {n} numbers, got {len(value)}')
        return tuple(value)
    return BeforeValidator(check)


def _unit_quaternion(q):
    norm = math.sqrt(sum(c * c for c in q))
    if abs(norm - 1.0) > _QUAT_TOL:
        raise _problem(f'not a unit quaternion [w, x, y, z] (norm {norm:.6f}, tolerance '
                       f'{_QUAT_TOL})')
    return q


def _increasing(interval):
    if interval[0] >= interval[1]:
        raise _problem(f'expected [min, max] with min < max, got {list(interval)}')
    return interval


def _initial(value):
    if value != 'initial':
        raise _problem(f"expected 'initial' or a list of 4 numbers [w, x, y, z], got "
                       f'{_show(value)}')
    return value


def _known_shape(value):
    _non_empty_string(value)
    if value not in SHAPES:
        raise _problem(f'unknown shape {_show(value)} (known: {list(SHAPES)})')
    return value


def _string_keys(value):
    # YAML keys may be numbers ('5: {...}'); field paths and ids are strings.
    return {str(k): v for k, v in value.items()} if isinstance(value, dict) else value


def _object_list(empty_ok: bool):
    def check(value):
        if value is None and empty_ok:
            return []
        if not isinstance(value, list) or not (value or empty_ok):
            raise _problem('expected a list of objects' if empty_ok
                           else 'expected a non-empty list of objects')
        return value
    return BeforeValidator(check)


# Numbers are strict (true/false and '1' are not numbers; an integer is a float) and
# finite (the models refuse inf and NaN).
Number = Annotated[float, Strict()]
Positive = Annotated[float, Strict(), Field(gt=0)]
NonNegative = Annotated[float, Strict(), Field(ge=0)]
Integer = Annotated[int, Strict()]
Flag = Annotated[bool, Strict()]
Text = Annotated[str, Strict()]
Name = Annotated[str, BeforeValidator(_non_empty_string), Field(min_length=1)]
Vector3 = Annotated[tuple[Number, Number, Number], _numbers(3)]
Interval = Annotated[tuple[Number, Number], _numbers(2), AfterValidator(_increasing),
                     Field(description='[min, max], min < max')]
Quaternion = Annotated[tuple[Number, Number, Number, Number], _numbers(4),
                       AfterValidator(_unit_quaternion),
                       Field(description=f'[w, x, y, z], unit (norm within {_QUAT_TOL})')]
_Component = Annotated[float, Strict(), Field(ge=0.0, le=1.0)]
RGBA = Annotated[tuple[_Component, _Component, _Component, _Component], _numbers(4)]
Shape = Literal[SHAPES]
# 'initial' or [w, x, y, z], told apart by the input's type so that an error speaks of
# the one the file meant (the tags are dropped from field paths).
_UNION_TAGS = ('initial', 'wxyz')
Orientation = Annotated[
    Annotated[Literal['initial'], BeforeValidator(_initial), Tag('initial')]
    | Annotated[Quaternion, Tag('wxyz')],
    Discriminator(lambda value: 'initial' if isinstance(value, str) else 'wxyz')]

# Dimensions a shape does not have (a cube's radius): never read, but every ObjectSpec
# carries all four.
_UNUSED_DIMENSIONS = {'edge': DEFAULT_DIMENSIONS['cube']['edge'],
                      'radius': DEFAULT_DIMENSIONS['cylinder']['radius'],
                      'height': DEFAULT_DIMENSIONS['cylinder']['height'],
                      'hole_side': 0.0}


class _Schema(BaseModel):
    """A mapping with known fields only; every field error names its dotted path.

    An optional field typed without ``| None`` but defaulting to None (``rgba``,
    ``anchor``, ...) may be left out but not given as null.
    """

    model_config = ConfigDict(extra='forbid', allow_inf_nan=False, frozen=True)

    @model_validator(mode='before')
    @classmethod
    def _mapping_of_known_fields(cls, data):
        # Our wording for the two commonest slips, with the allowed names.
        if not isinstance(data, dict):
            raise _problem(f'expected a mapping, got {type(data).__name__}')
        data = cls._rename_keys(data)
        extra = sorted((k for k in data if k not in cls.model_fields), key=str)
        if extra:
            raise _problem(f'unknown field (allowed: {sorted(cls.model_fields)})',
                           str(extra[0]))
        return data

    @classmethod
    def _rename_keys(cls, data: dict) -> dict:
        """Hook: other names of fields (TargetModel's ``on``)."""
        return data


class ObjectModel(_Schema):
    """A task object or distractor: upright on the table, any hole vertical."""

    id: Name = Field(description="Unique among objects and distractors; 'ee' is reserved for "
                                 'the end effector.')
    shape: Annotated[Shape, BeforeValidator(_known_shape)]
    color: Name = Field(description='A colour name (see COLORS) or any name when rgba is given.')
    rgba: RGBA = Field(None, description="Overrides the colour's RGBA, 4 numbers in [0, 1].")
    dimensions: Annotated[dict[str, Positive], BeforeValidator(_string_keys)] = Field(
        {}, description='m; cube {edge}, cylinder {radius, height}, holed_cube {edge, '
        f'hole_side}} (hole_side < edge); defaults {DEFAULT_DIMENSIONS}.')
    mass: Positive = Field(0.075, description='kg (physics).')

    @field_validator('id')
    @classmethod
    def _not_the_end_effector(cls, value):
        if value == EE_ID:
            raise _problem(f'{EE_ID!r} is reserved for the end effector')
        return value

    @model_validator(mode='after')
    def _colour_and_dimensions(self):
        if self.rgba is None and self.color not in COLORS:
            raise _problem(f'unknown colour {_show(self.color)} (known: {sorted(COLORS)}; '
                           'or give rgba)', 'color')
        allowed = DEFAULT_DIMENSIONS[self.shape]
        extra = sorted(set(self.dimensions) - set(allowed))
        if extra:
            raise _problem(f'unknown field (allowed: {sorted(allowed)})',
                           'dimensions', extra[0])
        dims = self.all_dimensions()
        if self.shape == 'holed_cube' and not dims['hole_side'] < dims['edge']:
            raise _problem(f'hole side {dims["hole_side"]} must be smaller than the edge '
                           f'{dims["edge"]}', 'dimensions', 'hole_side')
        return self

    def all_dimensions(self) -> dict:
        """edge, radius, height, hole_side (m): given, else the shape's defaults."""
        return {**_UNUSED_DIMENSIONS, **DEFAULT_DIMENSIONS[self.shape], **self.dimensions}

    def spec(self) -> 'ObjectSpec':
        dims = self.all_dimensions()
        rgba = self.rgba if self.rgba is not None else COLORS[self.color]
        return ObjectSpec(id=self.id, shape=self.shape, color=self.color, rgba=tuple(rgba),
                          edge=dims['edge'], radius=dims['radius'],
                          cylinder_height=dims['height'], hole_side=dims['hole_side'],
                          mass=self.mass)


class PlacementModel(_Schema):
    """Random initial placement: every object upright on the table, xy uniform in the
    rectangle x times y, which must lie on the table and inside the UR5's reach."""

    x: Interval
    y: Interval
    min_separation: Positive = Field(description='m between object centres; at least every '
                                                 'footprint diameter.')
    yaw_range: NonNegative = Field(0.0, description='rad: yaw uniform in [-yaw_range, yaw_range].')
    # Sampling runs inside service callbacks (SetTask): bounded.
    max_attempts: Annotated[Integer, Field(gt=0, le=MAX_PLACEMENT_ATTEMPTS)] = Field(
        2000, description='Rejection-sampling budget per object.')

    def spec(self) -> 'PlacementSpec':
        return PlacementSpec(x=self.x, y=self.y, min_separation=self.min_separation,
                             yaw_range=self.yaw_range, max_attempts=self.max_attempts)


class MemberModel(_Schema):
    """One member of the OTC: exactly one of anchor, relative_to, position."""

    anchor: Literal['initial'] = Field(None, description="'initial': the target is its "
                                                         'pose in the initial scene (matching '
                                                         'compares vectors to the reference).')
    relative_to: Name = Field(None, description="Pose of this object ('ee' too; chains "
                                                'allowed) plus offset.')
    offset: Vector3 = Field((0.0, 0.0, 0.0), description='m, with relative_to only.')
    position: Vector3 = Field(None, description='Absolute position [x, y, z] (m).')
    quaternion: Orientation | None = Field(
        None, description="'initial' (own initial orientation, what a relative member gets "
        "when none is given) or [w, x, y, z]; absolute members default to identity ('ee': "
        'cell.EE_DOWN_QUATERNION).')

    @model_validator(mode='after')
    def _one_kind(self):
        given = self.model_fields_set
        kinds = [k for k in ('anchor', 'relative_to', 'position') if k in given]
        if len(kinds) != 1:
            raise _problem(f'give exactly one of anchor, relative_to, position (got {kinds})')
        if self.anchor is not None and ({'quaternion', 'offset'} & given):
            raise _problem('an anchored member takes neither offset nor quaternion')
        if self.position is not None and 'offset' in given:
            raise _problem('offset needs relative_to', 'offset')
        return self

    def spec(self, member_id: str) -> 'MemberSpec':
        return MemberSpec(id=member_id, anchor=self.anchor, relative_to=self.relative_to,
                          offset=self.offset, position=self.position,
                          quaternion=self.quaternion)


@dataclass(frozen=True)
class _Entry:
    """One member of a target as written: ``kind`` 'member' (the offset form, ``member``),
    'anchor' (a base that no relation places: it stays), 'on_top_of', 'inside' or
    'ee_over' (a relation onto ``base``); ``path``: its field path below ``target``."""

    kind: str
    base: str | None
    path: tuple
    member: object = None

    def base_path(self) -> tuple:
        """Field path of the base: ``relative_to`` in the offset form."""
        return self.path + ('relative_to',) if self.kind == 'member' else self.path


def _dotted(path: tuple) -> str:
    return _field_path(('target',) + tuple(path))


Relation = Annotated[dict[str, Name], BeforeValidator(_string_keys)]
Tower = Annotated[list[Name], Field(min_length=2)]

#: The relation keys of a target (``on`` is read as ``on_top_of``).
RELATION_KEYS = ('on_top_of', 'inside', 'towers', 'ee_over')


class TargetModel(_Schema):
    """The Objects Target Configuration (OTC, equation (2)): K >= 2 members, written as
    relations (on_top_of, inside, towers, ee_over), as offsets (members), or both.

    The K order: the ``members`` as written, then the bases that no relation places
    (they stay where they start: ``anchor: initial``) in the order they are first
    named, then the placed objects, relations in the order written (towers bottom to
    top); the reference (default: the first of them) is moved first."""

    reference: Name = Field(None, description='The member the configuration vectors are '
                                              'taken from; default: the first member.')
    members: Annotated[dict[str, MemberModel], BeforeValidator(_string_keys)] = Field(
        {}, description="Offset form: object ids (or 'ee') to their target poses.")
    on_top_of: Relation = Field({}, description='object: base. The object rests on top of '
                                                'the base, as place(base) leaves it. `on:` '
                                                'is the same key.')
    inside: Relation = Field({}, description="object: holed object. The object stands in "
                                             "the base's hole (a cylinder in a holed cube).")
    towers: list[Tower] = Field([], description='Lists of objects, bottom to top: each rests '
                                                'on top of the one before.')
    ee_over: Name = Field(None, description='The end effector hovers over this object, as '
                                            'move(object) leaves it, gripper open.')

    _entries: dict = PrivateAttr(default=None)

    @classmethod
    def _rename_keys(cls, data: dict) -> dict:
        if any(k is True for k in data):
            # A parser other than load_task's (yaml.safe_load) read `on:` as true.
            raise _problem("a key read by YAML as the boolean true: `on:` (like yes:) is a "
                           "boolean in YAML 1.1; write on_top_of: (or quote it: 'on':)", 'on')
        if 'on' in data:
            if 'on_top_of' in data:
                raise _problem('give on or on_top_of, not both', 'on')
            data = {('on_top_of' if k == 'on' else k): v for k, v in data.items()}
        return data

    @property
    def entries(self) -> dict:
        """Member id -> :class:`_Entry`, in the K order as written (reference not moved)."""
        return self._entries

    @property
    def reference_id(self) -> str:
        return self.reference if self.reference is not None else next(iter(self._entries))

    def _compile(self, key_order) -> dict:
        entries = {}

        def add(mid, entry):
            if mid in entries:
                raise _problem(f'{_show(mid)} already has a target at '
                               f'{_dotted(entries[mid].path)}: an object rests in one place',
                               *entry.path)
            entries[mid] = entry

        for mid, m in self.members.items():
            add(mid, _Entry('member', m.relative_to, ('members', mid), m))
        placed = []
        for key in key_order:
            if key in ('on_top_of', 'inside'):
                placed += [(mid, _Entry(key, base, (key, mid)))
                           for mid, base in getattr(self, key).items()]
            elif key == 'towers':
                for i, tower in enumerate(self.towers):
                    placed += [(tower[j], _Entry('on_top_of', tower[j - 1], ('towers', i, j)))
                               for j in range(1, len(tower))]
            elif key == 'ee_over' and self.ee_over is not None:
                placed.append((EE_ID, _Entry('ee_over', self.ee_over, ('ee_over',))))
        for mid, e in placed:
            if mid == EE_ID and e.kind != 'ee_over':
                raise _problem(f'the end effector is not put on or into objects: write '
                               f'ee_over: {e.base}', *e.path)
            if e.base == EE_ID:
                raise _problem(f'{EE_ID!r} is the end effector: nothing is put on or into '
                               'it', *e.path)
        placed_ids = {mid for mid, _ in placed}
        for _mid, e in placed:       # the bases no relation places stay where they start
            if e.base not in placed_ids and e.base not in entries:
                entries[e.base] = _Entry('anchor', None, e.path)
        for mid, e in placed:
            add(mid, e)
        return entries

    @model_validator(mode='wrap')
    @classmethod
    def _compiled(cls, data, handler):
        # The relations in the order they are written (a mapping keeps it); 'on' is
        # on_top_of. Anything else was refused by the handler.
        if not isinstance(data, dict):      # a TargetModel (compiled) or a type error
            return handler(data)
        self = handler(data)
        written = ['on_top_of' if k == 'on' else k for k in data
                   if k in RELATION_KEYS + ('on',)]
        return self._reference_and_chains(written)

    def _reference_and_chains(self, key_order):
        self._entries = entries = self._compile(key_order)
        if not entries:
            raise _problem('no target: give members or a relation '
                           f'({", ".join(RELATION_KEYS)})')
        for mid, e in entries.items():
            if e.base == mid:
                raise _problem('a member cannot be relative to itself' if e.kind == 'member'
                               else 'an object cannot rest on or in itself', *e.base_path())
        if self.reference is not None and self.reference not in entries:
            raise _problem(f'{_show(self.reference)} is not one of the members '
                           f'{_show(list(entries))}', 'reference')
        if len(entries) < 2:
            raise _problem('need the reference and at least one more member', 'members')
        # relative_to chains must end in an anchor, an absolute member or a non-member.
        for mid in entries:
            seen, cur = [mid], entries[mid]
            while cur.base is not None and cur.base in entries:
                if cur.base in seen:
                    raise _problem(f'cycle {" -> ".join(seen + [cur.base])}',
                                   *entries[mid].base_path())
                seen.append(cur.base)
                cur = entries[cur.base]
        return self


class LinearRewardModel(_Schema):
    """The linear baseline of section V.C."""

    step: Number
    success: Number


class RewardModel(_Schema):
    r_final: Number = Field(description='OCM reward when the OTC matches the OCC.')
    invalid_action_penalty: Number = Field(description='Added on a refused action (pick while '
                                                       'closed, place while open, ...).')
    execution_failure_penalty: Number = Field(description='Added when a skill fails (the '
                                                          'episode ends).')
    linear: LinearRewardModel


class SuccessModel(_Schema):
    position_tolerance: Positive = Field(description='m, on every position error of the '
                                                     'configuration vector.')
    orientation_tolerance: Positive = Field(description='On every quaternion error of the '
                                                        'configuration vector.')


class TaskFile(_Schema):
    """An ocm task file (YAML): objects, their random placement, the OTC, rewards."""

    model_config = ConfigDict(title='ocm task file')

    name: Name
    description: Text = ''
    objects: Annotated[list[ObjectModel], _object_list(empty_ok=False), Field(min_length=1)] = \
        Field(description='The task objects, in scene order.')
    distractors: Annotated[list[ObjectModel], _object_list(empty_ok=True)] = Field(
        [], description='Blocks in the way ("environmental interference"), after the objects.')
    placement: PlacementModel
    target: TargetModel
    reward: RewardModel
    success: SuccessModel
    max_steps: Annotated[Integer, Field(gt=0)] = Field(description='Episode length (truncation).')
    terminate_on_success: Flag = Field(True, description='false: keep earning r_final while '
                                                         'matched, until max_steps.')

    @model_validator(mode='after')
    def _ids_placement_and_members(self):
        n = len(self.objects)
        ids = [o.id for o in self.objects + self.distractors]
        for i, oid in enumerate(ids):
            if oid in ids[:i]:
                where = ('objects', i) if i < n else ('distractors', i - n)
                raise _problem(f'duplicate object id {_show(oid)}', *where, 'id')
        self._check_placement()
        for mid, e in self.target.entries.items():
            if mid not in ids and mid != EE_ID:
                raise _problem(f'unknown object id {_show(mid)} (known: {sorted(ids)} and '
                               f'{EE_ID!r})', 'target', *e.path)
            if e.base is not None and e.base not in ids + [EE_ID]:
                raise _problem(f'unknown object id {_show(e.base)} (known: '
                               f'{sorted(ids)})', 'target', *e.base_path())
        return self

    def member_paths(self) -> dict:
        """Member id -> the field path (dotted) where the target gives it its place."""
        return {mid: _dotted(e.path) for mid, e in self.target.entries.items()}

    def _member_spec(self, mid: str, entry: _Entry, specs: dict) -> 'MemberSpec':
        """The compiled form of one member: relations become the offsets the skills
        produce (markov's place and move), the offset form is taken as written."""
        if entry.kind == 'member':
            return entry.member.spec(mid)
        common = dict(id=mid, position=None)
        if entry.kind == 'anchor':
            return MemberSpec(**common, anchor='initial', relative_to=None,
                              offset=(0.0, 0.0, 0.0), quaternion=None)
        base_h = specs[entry.base].height
        if entry.kind == 'ee_over':
            dz, quaternion = 0.5 * base_h + cell.HOVER_HEIGHT, tuple(cell.EE_DOWN_QUATERNION)
        elif entry.kind == 'on_top_of':      # centre = top(base) + h / 2
            dz, quaternion = 0.5 * base_h + 0.5 * specs[mid].height, None
        else:                                # inside: centre = bottom(base) + h / 2
            dz, quaternion = 0.5 * specs[mid].height - 0.5 * base_h, None
        return MemberSpec(**common, anchor=None, relative_to=entry.base,
                          offset=(0.0, 0.0, dz), quaternion=quaternion)

    def _check_placement(self):
        p = self.placement
        x, y, sep = p.x, p.y, p.min_separation
        widest = max((o.spec() for o in self.objects + self.distractors),
                     key=lambda o: o.footprint_radius)
        if sep < 2.0 * widest.footprint_radius:
            raise _problem(f'{sep} m lets objects overlap: {widest.id!r} needs '
                           f'{2.0 * widest.footprint_radius:.4f} m (twice its footprint '
                           'radius)', 'placement', 'min_separation')
        margin = widest.footprint_radius
        if (x[0] - margin < cell.TABLE_X[0] or x[1] + margin > cell.TABLE_X[1]
                or y[0] - margin < cell.TABLE_Y[0] or y[1] + margin > cell.TABLE_Y[1]):
            raise _problem(f'region x={list(x)} y={list(y)} (plus the footprint) is not on '
                           f'the table x={list(cell.TABLE_X)} y={list(cell.TABLE_Y)}',
                           'placement')
        # The hover pose of the tallest object must be reachable over the whole
        # rectangle (cell.table_hover_reachable): the reach ceiling falls with the
        # radius, so the farthest corner and the nearest point decide.
        tallest = max((o.spec() for o in self.objects + self.distractors),
                      key=lambda o: o.height)
        far_xy = max(((cx, cy) for cx in x for cy in y), key=lambda c: math.hypot(*c))
        near_xy = (min(max(0.0, x[0]), x[1]), min(max(0.0, y[0]), y[1]))
        farthest, nearest = math.hypot(*far_xy), math.hypot(*near_xy)
        if farthest > cell.REACH_RADIUS_MAX:
            raise _problem(f'region x={list(x)} y={list(y)} leaves the UR5 reach: a corner '
                           f'is {farthest:.3f} m from the base (max {cell.REACH_RADIUS_MAX} '
                           'm)', 'placement')
        if not cell.table_hover_reachable(far_xy, tallest.height):
            hover_z = cell.TABLE_Z + tallest.height + cell.HOVER_HEIGHT
            raise _problem(f'region x={list(x)} y={list(y)} leaves the UR5 reach: the hover '
                           f'pose over {tallest.id!r} at the corner {farthest:.3f} m from the '
                           f'base is {hover_z:.3f} m high (max '
                           f'{float(cell.reach_ceiling(farthest)):.3f} m there)', 'placement')
        if not cell.table_hover_reachable(near_xy, tallest.height):
            raise _problem(f'region x={list(x)} y={list(y)} comes {nearest:.3f} m close to '
                           f'the base (min reach {cell.REACH_RADIUS_MIN} m)', 'placement')

    def to_task(self, source: str) -> Task:
        t = self.target
        reference = t.reference_id
        order = [reference] + [m for m in t.entries if m != reference]
        specs = {o.id: o.spec() for o in self.objects + self.distractors}
        return Task(
            name=self.name, description=self.description,
            objects=tuple(o.spec() for o in self.objects),
            distractors=tuple(o.spec() for o in self.distractors),
            placement=self.placement.spec(), reference=reference,
            members=tuple(self._member_spec(m, t.entries[m], specs) for m in order),
            r_final=self.reward.r_final,
            invalid_action_penalty=self.reward.invalid_action_penalty,
            execution_failure_penalty=self.reward.execution_failure_penalty,
            linear_step_reward=self.reward.linear.step,
            linear_success_reward=self.reward.linear.success,
            position_tolerance=self.success.position_tolerance,
            orientation_tolerance=self.success.orientation_tolerance,
            max_steps=self.max_steps, terminate_on_success=self.terminate_on_success,
            source=str(source))


def task_json_schema() -> dict:
    """The JSON Schema (draft 2020-12) of task files, from :class:`TaskFile`.

    It states the fields, types, bounds and defaults; the rules between fields (known
    ids, no relative_to cycles, a placement on the table and within reach, ...) are
    checked by :func:`task_from_dict` only.
    """
    schema = TaskFile.model_json_schema()
    return {'$schema': 'https://json-schema.org/draft/2020-12/schema', **schema}


# -- validation errors: pydantic's error list -> one TaskValidationError ---------------------

def _field_path(loc) -> str:
    """('objects', 0, 'rgba', 2) -> 'objects[0].rgba[2]'; () -> '<file>'."""
    path, previous = '', None
    for part in loc:
        if previous == 'quaternion' and part in _UNION_TAGS:
            continue
        previous = part
        path += f'[{part}]' if isinstance(part, int) else f'.{part}' if path else str(part)
    return path or '<file>'


def _bound(value) -> str:
    return f'{value:g}' if isinstance(value, float) else str(value)


def _reason(error: dict) -> str:
    """One line for a pydantic error, in the words of the rest of ocm."""
    kind, value, ctx = error['type'], error.get('input'), error.get('ctx') or {}
    got = f'{type(value).__name__} {_show(value)}'
    if isinstance(ctx.get('error'), _ProblemError):
        return ctx['error'].message
    simple = {
        'missing': 'missing required field',
        'int_type': f'expected an integer, got {got}',
        'float_type': f'expected a number, got {got}',
        'finite_number': f'expected a finite number, got {_show(value)}',
        'bool_type': f'expected true or false, got {_show(value)}',
        'string_type': f'expected a string, got {got}',
        'dict_type': f'expected a mapping, got {type(value).__name__}',
        'extra_forbidden': 'unknown field',
    }
    if kind in simple:
        return simple[kind]
    for bound, word in (('gt', '>'), ('ge', '>='), ('lt', '<'), ('le', '<=')):
        if bound in ctx and kind.startswith(('greater', 'less')):
            return f'must be {word} {_bound(ctx[bound])}, got {_show(value)}'
    if kind == 'literal_error':
        return f'expected {ctx.get("expected")}, got {_show(value)}'
    return f'{error["msg"]} (got {got})'


def _validation_error(err: ValidationError, source) -> TaskValidationError:
    # The first problem, like a compiler's first error: the rest often follow from it.
    first = err.errors(include_url=False)[0]
    problem = (first.get('ctx') or {}).get('error')
    at = problem.at if isinstance(problem, _ProblemError) else ()
    return TaskValidationError(source, _field_path((*first['loc'], *at)), _reason(first))


def task_from_dict(data, source=MEMORY_SOURCE, *, producible: bool = False) -> Task:
    """Validate a parsed task file against :class:`TaskFile` and build the Task.

    ``producible``: also refuse a target the skills cannot produce
    (:func:`check_producible`), as :func:`parse_task_yaml` and so :func:`load_task` do.
    Off by default: the schema alone, for targets that are only data (the reward's
    tests, hand-made variants).
    """
    try:
        model = TaskFile.model_validate(data)
        task = model.to_task(source)
    except ValidationError as err:
        raise _validation_error(err, source) from None
    # Feasibility: the sampler must be able to place everything.
    try:
        task.sample_initial_scene(np.random.default_rng(0))
    except RuntimeError:
        p = task.placement
        raise TaskValidationError(source, 'placement',
                                  f'cannot place {task.n_objects} objects {p.min_separation}'
                                  f' m apart in x={list(p.x)} y={list(p.y)} within reach '
                                  '(region too small)') from None
    if producible:
        check_producible(task, model.member_paths())
    return task


def check_producible(task: Task, member_paths=None) -> Task:
    """Refuse a target the skills cannot produce: TaskValidationError naming the member's
    field (``member_paths``: member id -> dotted path; default ``target.members.<id>``)
    and the reason, from ``planner.plan_steps``, which also replays the plan in the
    abstract model. Returns ``task``."""
    from .planner import plan_steps, UnproducibleTargetError  # the planner imports this one

    try:
        plan_steps(task)
    except UnproducibleTargetError as err:
        paths = member_paths or {}
        raise TaskValidationError(task.source, paths.get(err.member,
                                                         f'target.members.{err.member}'),
                                  err.reason) from None
    return task


#: Default training budget: episodes per target member besides the reference.
EPISODES_PER_MEMBER = 1000


def default_episodes(task) -> int:
    """The default training budget (episodes) of a task: EPISODES_PER_MEMBER (1,000) per
    target member besides the reference, K - 1.

    A two-member task (b-like) keeps the old flat 1,000 of user tasks; task d's 4
    members give 3,000, task c's 6 give 5,000 (the paper's c budget), a three-block
    tower among distractors (3 members) 2,000. The paper's learners keep the paper's
    budgets for the built-in tasks (``ocm_learner.algos.config.PAPER_EPISODES``).
    ``task``: a Task or a name / path for :func:`load_task`.
    """
    return EPISODES_PER_MEMBER * max(1, len(load_task(task).members) - 1)


def main(argv=None) -> int:
    """``python -m ocm_core.task --schema``: print the JSON Schema of task files;
    ``python -m ocm_core.task FILE...``: validate task files (one line per problem)."""
    import argparse
    import json
    import sys

    parser = argparse.ArgumentParser(prog='python -m ocm_core.task', description=main.__doc__)
    parser.add_argument('--schema', action='store_true', help='print the JSON Schema')
    parser.add_argument('tasks', nargs='*', help="task names ('b') or .yaml files to check")
    args = parser.parse_args(argv)
    if args.schema:
        print(json.dumps(task_json_schema(), indent=2))
    failed = 0
    for name in args.tasks:
        try:
            task = load_task(name)
        except (TaskValidationError, TaskPathError) as err:
            print(err, file=sys.stderr)
            failed += 1
        else:
            print(f'{task.source}: ok ({task.name}, {task.n_objects} objects)')
    if not args.schema and not args.tasks:
        parser.print_usage(sys.stderr)
        return 2
    return 1 if failed else 0


if __name__ == '__main__':
    # The package's module, not this __main__ copy: the planner (check_producible) and
    # this copy must share one Task class.
    from ocm_core.task import main as _main
    raise SystemExit(_main())
