"""Tasks as data: the YAML task files of ``ocm_core/tasks`` and their loader.

A task names its objects and distractor blocks, how they are placed at random on the
table, the Objects Target Configuration (OTC, equation (2) of Liu et al. 2020), the
reward constants, the success tolerances and the episode length. Schema (every field is
checked on load; errors are :class:`TaskValidationError` naming file, field and problem)::

    name: task_b                      # str, required
    description: yellow cube on red   # str, optional
    objects:                          # list, required: the task objects, in this order
      - id: red_cube                  # str, unique, not 'ee'
        shape: cube                   # cube | cylinder | holed_cube
        color: red                    # name (see COLORS) ...
        rgba: [0.9, 0.1, 0.1, 1.0]    # ... optional override, 4 numbers in [0, 1]
        dimensions: {edge: 0.05}      # optional: cube {edge}; cylinder {radius, height};
                                      #           holed_cube {edge, hole_side}
        mass: 0.075                   # optional, kg
    distractors: [...]                # optional list, same fields ("interference")
    placement:                        # random initial placement (all objects resting
      x: [0.35, 0.65]                 #   on the table, xy uniform in this rectangle,
      y: [-0.25, 0.25]                #   reachable by the UR5)
      min_separation: 0.09            # m between centres, >= every footprint diameter
      yaw_range: 0.0                  # optional, rad: yaw uniform in [-r, r] (default 0)
      max_attempts: 2000              # optional, rejection-sampling budget per object
    target:                           # the OTC; members in this order, reference first
      reference: red_cube
      members:
        red_cube: {anchor: initial}   # stays where it starts (pose of the initial scene)
        yellow_cube:                  # relative member: pose of `relative_to` + offset
          relative_to: red_cube
          offset: [0.0, 0.0, 0.05]
          quaternion: initial         # optional: 'initial' (own initial orientation,
                                      # default) or [w, x, y, z] (unit)
        # absolute member: {position: [x, y, z], quaternion: [w, x, y, z]}
        # member id 'ee' = the end effector (default quaternion cell.EE_DOWN_QUATERNION)
    reward:
      r_final: 10.0                   # OCM reward when OTC = OCC
      invalid_action_penalty: -1.0    # added on a precondition failure (pick while
                                      # closed, place while open, blocked, occupied)
      execution_failure_penalty: -5.0 # added when a skill fails (episode ends)
      linear: {step: -1.0, success: 1.0}   # the linear baseline of section V.C
    success:
      position_tolerance: 0.015       # m, on every configuration-vector position error
      orientation_tolerance: 0.1      # on every configuration-vector quaternion error
    max_steps: 20                     # truncation
    terminate_on_success: true        # optional (task a: false, stay until max_steps)

docs/tasks.md explains the fields at length and how to write a task of your own.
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

import numpy as np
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


@dataclass(frozen=True)
class ObjectSpec:
    """One object of a task. Dimensions in m; upright with the hole (if any) vertical."""

    id: str
    shape: str
    color: str
    rgba: tuple
    edge: float = 0.05
    radius: float = 0.015
    cylinder_height: float = 0.05
    hole_side: float = 0.0
    mass: float = 0.075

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

    def fits_into(self, other: 'ObjectSpec') -> bool:
        """A cylinder fits into a holed cube whose hole side exceeds its diameter."""
        return (self.shape == 'cylinder' and other.shape == 'holed_cube'
                and 2.0 * (self.radius + HOLE_CLEARANCE) <= other.hole_side)


@dataclass(frozen=True)
class PlacementSpec:
    """Initial placement randomisation: xy uniform in the rectangle ``x`` x ``y``."""

    x: tuple
    y: tuple
    min_separation: float
    yaw_range: float = 0.0
    max_attempts: int = 2000


@dataclass(frozen=True)
class MemberSpec:
    """One member of the OTC. Exactly one of anchor / relative_to / position is set.

    ``quaternion`` is None (default by kind), 'initial' or a unit (w, x, y, z) tuple.
    """

    id: str
    anchor: str | None = None
    relative_to: str | None = None
    offset: tuple = (0.0, 0.0, 0.0)
    position: tuple | None = None
    quaternion: object = None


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


@dataclass(frozen=True)
class Task:
    """A validated task. Build it with :func:`load_task`."""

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
    terminate_on_success: bool = True
    source: str = '<memory>'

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
        budget = MAX_PLACEMENT_CANDIDATES
        for _restart in range(20):
            xy = np.empty((n, 2))
            ok = True
            for i in range(n):
                for _attempt in range(min(p.max_attempts, budget)):
                    budget -= 1
                    cand = np_random.uniform(lo, hi)
                    r = math.hypot(cand[0], cand[1])
                    if not cell.REACH_RADIUS_MIN <= r <= cell.REACH_RADIUS_MAX:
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
        heights = self.heights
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


def parse_task_yaml(text: str, source='<memory>') -> Task:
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
    task = task_from_dict(data, source=source)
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


class _Checker:
    """Typed field access that raises TaskValidationError with the dotted field path."""

    def __init__(self, source):
        self.source = source

    def fail(self, field, problem):
        raise TaskValidationError(self.source, field, problem)

    def mapping(self, value, field):
        if not isinstance(value, dict):
            self.fail(field, f'expected a mapping, got {type(value).__name__}')
        return value

    def get(self, d, key, field, default=KeyError):
        if key not in d:
            if default is KeyError:
                self.fail(f'{field}.{key}' if field else key, 'missing required field')
            return default
        return d[key]

    def no_extra(self, d, allowed, field):
        extra = sorted(set(d) - set(allowed))
        if extra:
            self.fail(f'{field}.{extra[0]}' if field else extra[0],
                      f'unknown field (allowed: {sorted(allowed)})')

    def string(self, value, field):
        if not isinstance(value, str) or not value:
            self.fail(field, f'expected a non-empty string, got {_show(value)}')
        return value

    def number(self, value, field, *, positive=False, nonneg=False):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(field, f'expected a number, got {type(value).__name__} {_show(value)}')
        value = float(value)
        if not math.isfinite(value):
            self.fail(field, f'expected a finite number, got {value}')
        if positive and value <= 0:
            self.fail(field, f'must be > 0, got {value}')
        if nonneg and value < 0:
            self.fail(field, f'must be >= 0, got {value}')
        return value

    def integer(self, value, field, *, positive=False):
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(field, f'expected an integer, got {type(value).__name__} {_show(value)}')
        if positive and value <= 0:
            self.fail(field, f'must be > 0, got {value}')
        return value

    def boolean(self, value, field):
        if not isinstance(value, bool):
            self.fail(field, f'expected true or false, got {_show(value)}')
        return value

    def vector(self, value, n, field):
        if not isinstance(value, (list, tuple)):
            self.fail(field, f'expected a list of {n} numbers, got {type(value).__name__}')
        if len(value) != n:
            self.fail(field, f'expected {n} numbers, got {len(value)}')
        return tuple(self.number(v, f'{field}[{i}]') for i, v in enumerate(value))

    def quaternion(self, value, field):
        q = self.vector(value, 4, field)
        norm = math.sqrt(sum(c * c for c in q))
        if abs(norm - 1.0) > _QUAT_TOL:
            self.fail(field, f'not a unit quaternion [w, x, y, z] (norm {norm:.6f}, '
                             f'tolerance {_QUAT_TOL})')
        return q

    def interval(self, value, field):
        lo, hi = self.vector(value, 2, field)
        if lo >= hi:
            self.fail(field, f'expected [min, max] with min < max, got {[lo, hi]}')
        return (lo, hi)


def _object(chk, raw, field) -> ObjectSpec:
    chk.mapping(raw, field)
    chk.no_extra(raw, ('id', 'shape', 'color', 'rgba', 'dimensions', 'mass'), field)
    oid = chk.string(chk.get(raw, 'id', field), f'{field}.id')
    if oid == EE_ID:
        chk.fail(f'{field}.id', f'{EE_ID!r} is reserved for the end effector')
    shape = chk.string(chk.get(raw, 'shape', field), f'{field}.shape')
    if shape not in SHAPES:
        chk.fail(f'{field}.shape', f'unknown shape {_show(shape)} (known: {list(SHAPES)})')
    color = chk.string(chk.get(raw, 'color', field), f'{field}.color')
    if 'rgba' in raw:
        rgba = chk.vector(raw['rgba'], 4, f'{field}.rgba')
        if not all(0.0 <= c <= 1.0 for c in rgba):
            chk.fail(f'{field}.rgba', f'components must be in [0, 1], got {list(rgba)}')
    elif color in COLORS:
        rgba = COLORS[color]
    else:
        chk.fail(f'{field}.color', f'unknown colour {_show(color)} (known: {sorted(COLORS)}; '
                                   'or give rgba)')
    dims = dict(DEFAULT_DIMENSIONS[shape])
    if 'dimensions' in raw:
        given = chk.mapping(raw['dimensions'], f'{field}.dimensions')
        chk.no_extra(given, dims, f'{field}.dimensions')
        for k, v in given.items():
            dims[k] = chk.number(v, f'{field}.dimensions.{k}', positive=True)
    mass = chk.number(raw.get('mass', 0.075), f'{field}.mass', positive=True)
    kwargs = {'edge': dims.get('edge', 0.05), 'radius': dims.get('radius', 0.015),
              'cylinder_height': dims.get('height', 0.05),
              'hole_side': dims.get('hole_side', 0.0)}
    if shape == 'holed_cube' and not kwargs['hole_side'] < kwargs['edge']:
        chk.fail(f'{field}.dimensions.hole_side',
                 f'hole side {kwargs["hole_side"]} must be smaller than the edge '
                 f'{kwargs["edge"]}')
    return ObjectSpec(oid, shape, color, tuple(rgba), mass=mass, **kwargs)


def _placement(chk, raw, objects) -> PlacementSpec:
    field = 'placement'
    chk.mapping(raw, field)
    chk.no_extra(raw, ('x', 'y', 'min_separation', 'yaw_range', 'max_attempts'), field)
    x = chk.interval(chk.get(raw, 'x', field), 'placement.x')
    y = chk.interval(chk.get(raw, 'y', field), 'placement.y')
    sep = chk.number(chk.get(raw, 'min_separation', field), 'placement.min_separation',
                     positive=True)
    yaw = chk.number(raw.get('yaw_range', 0.0), 'placement.yaw_range', nonneg=True)
    attempts = chk.integer(raw.get('max_attempts', 2000), 'placement.max_attempts',
                           positive=True)
    if attempts > MAX_PLACEMENT_ATTEMPTS:
        # Sampling runs inside service callbacks (SetTask): keep it bounded.
        chk.fail('placement.max_attempts',
                 f'{attempts} is more than the limit {MAX_PLACEMENT_ATTEMPTS}')
    widest = max(objects, key=lambda o: o.footprint_radius)
    if sep < 2.0 * widest.footprint_radius:
        chk.fail('placement.min_separation',
                 f'{sep} m lets objects overlap: {widest.id!r} needs '
                 f'{2.0 * widest.footprint_radius:.4f} m (twice its footprint radius)')
    margin = widest.footprint_radius
    if (x[0] - margin < cell.TABLE_X[0] or x[1] + margin > cell.TABLE_X[1]
            or y[0] - margin < cell.TABLE_Y[0] or y[1] + margin > cell.TABLE_Y[1]):
        chk.fail('placement', f'region x={list(x)} y={list(y)} (plus the footprint) is not '
                              f'on the table x={list(cell.TABLE_X)} y={list(cell.TABLE_Y)}')
    # The whole rectangle must lie in the reach annulus of the UR5.
    farthest = max(math.hypot(cx, cy) for cx in x for cy in y)
    nearest = math.hypot(min(max(0.0, x[0]), x[1]), min(max(0.0, y[0]), y[1]))
    if farthest > cell.REACH_RADIUS_MAX:
        chk.fail('placement', f'region x={list(x)} y={list(y)} leaves the UR5 reach: a corner '
                              f'is {farthest:.3f} m from the base (max '
                              f'{cell.REACH_RADIUS_MAX} m)')
    if nearest < cell.REACH_RADIUS_MIN:
        chk.fail('placement', f'region x={list(x)} y={list(y)} comes {nearest:.3f} m close to '
                              f'the base (min reach {cell.REACH_RADIUS_MIN} m)')
    return PlacementSpec(x, y, sep, yaw, attempts)


def _member(chk, mid, raw, field, ids) -> MemberSpec:
    chk.mapping(raw, field)
    chk.no_extra(raw, ('anchor', 'relative_to', 'offset', 'position', 'quaternion'), field)
    kinds = [k for k in ('anchor', 'relative_to', 'position') if k in raw]
    if len(kinds) != 1:
        chk.fail(field, f'give exactly one of anchor, relative_to, position (got {kinds})')
    anchor = relative_to = position = None
    offset = (0.0, 0.0, 0.0)
    if 'anchor' in raw:
        anchor = raw['anchor']
        if anchor != 'initial':
            chk.fail(f'{field}.anchor', f"only 'initial' is supported, got {_show(anchor)}")
        if 'quaternion' in raw or 'offset' in raw:
            chk.fail(field, 'an anchored member takes neither offset nor quaternion')
    elif 'relative_to' in raw:
        relative_to = chk.string(raw['relative_to'], f'{field}.relative_to')
        if relative_to not in ids and relative_to != EE_ID:
            chk.fail(f'{field}.relative_to', f'unknown object id {_show(relative_to)} '
                                              f'(known: {sorted(ids)})')
        if relative_to == mid:
            chk.fail(f'{field}.relative_to', 'a member cannot be relative to itself')
        offset = chk.vector(raw.get('offset', [0.0, 0.0, 0.0]), 3, f'{field}.offset')
    else:
        position = chk.vector(raw['position'], 3, f'{field}.position')
        if 'offset' in raw:
            chk.fail(f'{field}.offset', 'offset needs relative_to')
    quat = raw.get('quaternion')
    if quat is not None and quat != 'initial':
        quat = chk.quaternion(quat, f'{field}.quaternion')
    return MemberSpec(mid, anchor, relative_to, offset, position, quat)


def _target(chk, raw, ids):
    chk.mapping(raw, 'target')
    chk.no_extra(raw, ('reference', 'members'), 'target')
    ref = chk.string(chk.get(raw, 'reference', 'target'), 'target.reference')
    members_raw = chk.mapping(chk.get(raw, 'members', 'target'), 'target.members')
    members = {}
    for mid, m in members_raw.items():
        mid = str(mid)
        if mid not in ids and mid != EE_ID:
            chk.fail(f'target.members.{mid}', f'unknown object id {_show(mid)} '
                                             f'(known: {sorted(ids)} and {EE_ID!r})')
        members[mid] = _member(chk, mid, m, f'target.members.{mid}', ids)
    if ref not in members:
        chk.fail('target.reference',
                 f'{_show(ref)} is not one of the members {_show(list(members))}')
    if len(members) < 2:
        chk.fail('target.members', 'need the reference and at least one more member')
    # relative_to chains must end in an anchor, an absolute member or a non-member.
    for mid in members:
        seen, cur = [mid], members[mid]
        while cur.relative_to is not None and cur.relative_to in members:
            if cur.relative_to in seen:
                chk.fail(f'target.members.{mid}.relative_to',
                         f'cycle {" -> ".join(seen + [cur.relative_to])}')
            seen.append(cur.relative_to)
            cur = members[cur.relative_to]
    order = [members[ref]] + [m for k, m in members.items() if k != ref]
    return ref, tuple(order)


def task_from_dict(data, source='<memory>') -> Task:
    """Validate a parsed task file (see the module docstring) and build the Task."""
    chk = _Checker(source)
    chk.mapping(data, '<file>')
    chk.no_extra(data, ('name', 'description', 'objects', 'distractors', 'placement',
                        'target', 'reward', 'success', 'max_steps', 'terminate_on_success'),
                 '')
    name = chk.string(chk.get(data, 'name', ''), 'name')
    description = data.get('description', '')
    if not isinstance(description, str):
        chk.fail('description', 'expected a string')
    objs_raw = chk.get(data, 'objects', '')
    if not isinstance(objs_raw, list) or not objs_raw:
        chk.fail('objects', 'expected a non-empty list of objects')
    objects = tuple(_object(chk, o, f'objects[{i}]') for i, o in enumerate(objs_raw))
    dist_raw = data.get('distractors', []) or []
    if not isinstance(dist_raw, list):
        chk.fail('distractors', 'expected a list of objects')
    distractors = tuple(_object(chk, o, f'distractors[{i}]') for i, o in enumerate(dist_raw))
    ids = [o.id for o in objects + distractors]
    for i, oid in enumerate(ids):
        if oid in ids[:i]:
            where = f'objects[{i}]' if i < len(objects) else f'distractors[{i - len(objects)}]'
            chk.fail(f'{where}.id', f'duplicate object id {_show(oid)}')
    placement = _placement(chk, chk.get(data, 'placement', ''), objects + distractors)
    ref, members = _target(chk, chk.get(data, 'target', ''), set(ids))

    rew = chk.mapping(chk.get(data, 'reward', ''), 'reward')
    chk.no_extra(rew, ('r_final', 'invalid_action_penalty', 'execution_failure_penalty',
                       'linear'), 'reward')
    r_final = chk.number(chk.get(rew, 'r_final', 'reward'), 'reward.r_final')
    inv = chk.number(chk.get(rew, 'invalid_action_penalty', 'reward'),
                     'reward.invalid_action_penalty')
    exe = chk.number(chk.get(rew, 'execution_failure_penalty', 'reward'),
                     'reward.execution_failure_penalty')
    lin = chk.mapping(chk.get(rew, 'linear', 'reward'), 'reward.linear')
    chk.no_extra(lin, ('step', 'success'), 'reward.linear')
    lin_step = chk.number(chk.get(lin, 'step', 'reward.linear'), 'reward.linear.step')
    lin_succ = chk.number(chk.get(lin, 'success', 'reward.linear'), 'reward.linear.success')

    suc = chk.mapping(chk.get(data, 'success', ''), 'success')
    chk.no_extra(suc, ('position_tolerance', 'orientation_tolerance'), 'success')
    pos_tol = chk.number(chk.get(suc, 'position_tolerance', 'success'),
                         'success.position_tolerance', positive=True)
    ori_tol = chk.number(chk.get(suc, 'orientation_tolerance', 'success'),
                         'success.orientation_tolerance', positive=True)
    max_steps = chk.integer(chk.get(data, 'max_steps', ''), 'max_steps', positive=True)
    term = chk.boolean(data.get('terminate_on_success', True), 'terminate_on_success')

    task = Task(name, description, objects, distractors, placement, ref, members, r_final,
                inv, exe, lin_step, lin_succ, pos_tol, ori_tol, max_steps, term, str(source))
    # Feasibility: the sampler must be able to place everything.
    try:
        task.sample_initial_scene(np.random.default_rng(0))
    except RuntimeError:
        chk.fail('placement', f'cannot place {task.n_objects} objects {placement.min_separation}'
                              f' m apart in x={list(placement.x)} y={list(placement.y)} '
                              'within reach (region too small)')
    return task
