"""The scene: poses of all objects, the end effector and the gripper (the paper's state s).

Every environment builds its observations through :func:`observations` (the batched
env on all its episodes, :meth:`Scene.observation` on a batch of one), so the state
encoding is defined in exactly one place::

    [pos_0, quat_0, ..., pos_{N-1}, quat_{N-1}, ee_pos, ee_quat, gripper_closed]  (7 N + 8,)

Positions in metres in the world (= UR5 base) frame, quaternions (w, x, y, z).
"""

from dataclasses import dataclass, field

import numpy as np

#: Default full extents (m) of an object when a scene carries no sizes: a 5 cm cube.
DEFAULT_SIZE = (0.05, 0.05, 0.05)

#: Vertical gap (m) tolerated between bottom(j) and top(i) for "j rests on i".
SUPPORT_Z_TOL = 0.01


def top_faces(positions, sizes) -> np.ndarray:
    """(..., N) z of the top faces of upright objects: positions (..., N, 3), sizes (N, 3)."""
    return np.asarray(positions, dtype=np.float64)[..., 2] + 0.5 * np.asarray(sizes)[:, 2]


def support_relations(positions, sizes, hole_sides, held) -> tuple:
    """Which objects rest on, or stand inside, which: the one definition of "support".

    ``on_top[..., j, i]``: the centre of j lies within the xy half-size of i and
    bottom(j) ~ top(i) (within SUPPORT_Z_TOL). ``inside[..., j, i]``: i has a through-hole
    and j stands in it (xy within half the hole side, z ranges overlapping by more than
    SUPPORT_Z_TOL). The held object rests on nothing and supports nothing.

    positions (..., N, 3) object centres, sizes (N, 3), hole_sides (N,), held (...,) int
    index of the held object (-1: nothing) -> two bool arrays (..., N, N), [j, i].
    Used by :class:`Scene` and, with a batch axis, by the batched env.
    """
    positions = np.asarray(positions, dtype=np.float64)
    half = 0.5 * np.asarray(sizes, dtype=np.float64)
    hole_sides = np.asarray(hole_sides, dtype=np.float64)
    n = positions.shape[-2]
    top = top_faces(positions, sizes)
    bottom = positions[..., 2] - half[:, 2]
    dxy = np.abs(positions[..., :, None, :2] - positions[..., None, :, :2])   # [j, i]
    dx, dy = dxy[..., 0], dxy[..., 1]
    keep = ~np.eye(n, dtype=bool)
    held = np.asarray(held)
    if np.any(held >= 0):
        excluded = np.arange(n) == held[..., None]                          # (..., N)
        keep = keep & ~excluded[..., :, None] & ~excluded[..., None, :]
    on_top = ((dx <= half[:, 0]) & (dy <= half[:, 1])
              & (np.abs(bottom[..., :, None] - top[..., None, :]) <= SUPPORT_Z_TOL) & keep)
    if not np.any(hole_sides > 0.0):
        return on_top, np.zeros_like(on_top)
    half_hole = 0.5 * hole_sides
    inside = ((dx <= half_hole) & (dy <= half_hole) & (hole_sides > 0.0)
              & (bottom[..., :, None] < top[..., None, :] - SUPPORT_Z_TOL)
              & (top[..., :, None] > bottom[..., None, :] + SUPPORT_Z_TOL) & keep)
    return on_top, inside


def blocked_objects(positions, sizes, hole_sides, held, relations=None) -> np.ndarray:
    """(..., N) bool: something rests on or stands inside object i, so its top face is
    not free (no pick of i, no place onto i). Same arguments as
    :func:`support_relations`; ``relations``: its result, if at hand."""
    if relations is None:
        relations = support_relations(positions, sizes, hole_sides, held)
    return (relations[0] | relations[1]).any(axis=-2)


def stack_tops(positions, sizes, hole_sides, held, relations=None) -> np.ndarray:
    """(..., N) z of the highest top face among object i and everything standing on or
    in it, transitively (the top of the stack on i; top(i) when nothing is on i). Same
    arguments as :func:`support_relations`; ``relations``: its result, if at hand."""
    if relations is None:
        relations = support_relations(positions, sizes, hole_sides, held)
    rel = relations[0] | relations[1]                                      # [j, i]
    top = top_faces(positions, sizes)
    column = top
    # A stack of k objects needs k passes; at most as many as objects resting on others.
    for _ in range(int(rel.any(axis=-1).sum(axis=-1).max(initial=0))):
        above = np.where(rel, column[..., :, None], -np.inf).max(axis=-2)
        column = np.maximum(top, above)
    return column


def member_poses(positions, quaternions, ee_positions, ee_quaternions) -> np.ndarray:
    """Poses ``(B, N + 1, 7)`` ``[x, y, z, qw, qx, qy, qz]`` of B scenes: the N objects,
    then the EE (row N). positions (B, N, 3), quaternions (B, N, 4), ee_positions (B, 3),
    ee_quaternions (B, 4). The one layout of the member poses (``Scene.member_poses``,
    the batched env, the OCC of ``Task.current_configuration``)."""
    positions = np.asarray(positions, dtype=np.float64)
    b, n = positions.shape[:2]
    poses = np.empty((b, n + 1, 7))
    poses[:, :n, :3] = positions
    poses[:, :n, 3:] = quaternions
    poses[:, n, :3] = ee_positions
    poses[:, n, 3:] = ee_quaternions
    return poses


def observations(positions, quaternions, ee_positions, ee_quaternions,
                 gripper_closed) -> np.ndarray:
    """The state vectors of B scenes, float32 ``(B, 7 N + 8)`` (layout in the module
    docstring): the one observation encoding (``Scene.observation``, the batched env).
    Arguments as :func:`member_poses`, plus gripper_closed (B,) bool."""
    poses = member_poses(positions, quaternions, ee_positions, ee_quaternions)
    b, members = poses.shape[:2]
    obs = np.empty((b, 7 * members + 1), dtype=np.float32)
    obs[:, :-1] = poses.reshape(b, -1)
    obs[:, -1] = np.asarray(gripper_closed, dtype=bool)
    # Keep unit quaternions inside the [-1, 1] observation box despite rounding.
    quat_cols = (np.arange(members)[:, None] * 7 + np.arange(3, 7)[None]).reshape(-1)
    obs[:, quat_cols] = np.clip(obs[:, quat_cols], -1.0, 1.0)
    return obs


@dataclass
class Scene:
    """Poses of N objects (task objects in task-file order, then distractors) and the robot.

    Attributes
    ----------
    object_ids : tuple[str, ...]
        N ids.
    positions : np.ndarray
        (N, 3) object centres (m).
    quaternions : np.ndarray
        (N, 4) object orientations, wxyz.
    ee_position : np.ndarray
        (3,) end-effector (suction-cup tip) position.
    ee_quaternion : np.ndarray
        (4,) end-effector orientation, wxyz.
    gripper_closed : bool
        Suction on.
    held : int | None
        Index of the held object, None when nothing is held.
    sizes : np.ndarray
        (N, 3) full extents (x, y, z) of the upright objects (cylinder: 2r, 2r, h); filled
        from the task (``Task.sizes``); defaults to 5 cm cubes.
    hole_sides : np.ndarray
        (N,) side of the square vertical through-hole (m), 0 for objects without a hole.

    """

    object_ids: tuple
    positions: np.ndarray
    quaternions: np.ndarray
    ee_position: np.ndarray
    ee_quaternion: np.ndarray
    gripper_closed: bool = False
    held: int | None = None
    sizes: np.ndarray | None = field(default=None)
    hole_sides: np.ndarray | None = field(default=None)

    def __post_init__(self):
        self.object_ids = tuple(str(i) for i in self.object_ids)
        self.positions = np.array(self.positions, dtype=np.float64)
        self.quaternions = np.array(self.quaternions, dtype=np.float64)
        self.ee_position = np.array(self.ee_position, dtype=np.float64)
        self.ee_quaternion = np.array(self.ee_quaternion, dtype=np.float64)
        self.gripper_closed = bool(self.gripper_closed)
        self.held = None if self.held is None else int(self.held)
        n = len(self.object_ids)
        if self.sizes is None:
            self.sizes = np.tile(np.array(DEFAULT_SIZE, dtype=np.float64), (n, 1))
        else:
            self.sizes = np.array(self.sizes, dtype=np.float64)
        if self.hole_sides is None:
            self.hole_sides = np.zeros(n, dtype=np.float64)
        else:
            self.hole_sides = np.array(self.hole_sides, dtype=np.float64)

    # -- encoding -------------------------------------------------------------------------
    @property
    def n_objects(self) -> int:
        return len(self.object_ids)

    def observation(self) -> np.ndarray:
        """The state vector, float32 ``(7 N + 8,)`` (:func:`observations`, a batch of one)."""
        return observations(self.positions[None], self.quaternions[None],
                            self.ee_position[None], self.ee_quaternion[None],
                            np.array([self.gripper_closed]))[0]

    def member_poses(self) -> np.ndarray:
        """Poses ``(N + 1, 7)`` ``[x, y, z, qw, qx, qy, qz]``: the objects, then the EE
        (:func:`member_poses`, a batch of one). Row N is the end effector (member id
        ``ee``); it is also ``obs[:7 (N + 1)]``.
        """
        return member_poses(self.positions[None], self.quaternions[None],
                            self.ee_position[None], self.ee_quaternion[None])[0]

    # -- geometry -------------------------------------------------------------------------
    def index(self, object_id: str) -> int:
        """Index of an object id; ValueError when unknown."""
        try:
            return self.object_ids.index(object_id)
        except ValueError:
            raise ValueError(f'unknown object id {object_id!r}; scene has '
                             f'{list(self.object_ids)}') from None

    def height(self, i: int) -> float:
        return float(self.sizes[i, 2])

    def top(self, i: int) -> float:
        """z of the top face of upright object i (m)."""
        return float(self.positions[i, 2] + 0.5 * self.sizes[i, 2])

    def _relations(self) -> tuple:
        held = -1 if self.held is None else self.held
        return support_relations(self.positions, self.sizes, self.hole_sides, held)

    def objects_on_top_of(self, i: int) -> list:
        """Indices j resting on object i: xy of j within the half-size of i and
        bottom(j) ~ top(i) (within SUPPORT_Z_TOL). The held object rests on nothing."""
        return np.flatnonzero(self._relations()[0][:, i]).tolist()

    def objects_inside(self, i: int) -> list:
        """Indices j standing inside the through-hole of object i (a holed cube)."""
        return np.flatnonzero(self._relations()[1][:, i]).tolist()

    def blocked(self) -> np.ndarray:
        """(N,) bool: ``len(blockers(i)) > 0`` for every i (:func:`blocked_objects`)."""
        held = -1 if self.held is None else self.held
        return blocked_objects(self.positions, self.sizes, self.hole_sides, held)

    def blockers(self, i: int) -> list:
        """Objects that forbid picking i or placing onto i: resting on it or inside it."""
        return sorted(set(self.objects_on_top_of(i)) | set(self.objects_inside(i)))

    # -- housekeeping ---------------------------------------------------------------------
    def copy(self) -> 'Scene':
        return Scene(self.object_ids, self.positions.copy(), self.quaternions.copy(),
                     self.ee_position.copy(), self.ee_quaternion.copy(), self.gripper_closed,
                     self.held, self.sizes.copy(), self.hole_sides.copy())

    def validate(self) -> 'Scene':
        """Check shapes, finiteness, unit quaternions and the holding state.

        Returns self; raises ValueError with a message naming the offending field.
        """
        n = self.n_objects
        if len(set(self.object_ids)) != n:
            raise ValueError(f'Scene.object_ids: duplicate ids in {list(self.object_ids)}')
        expected = {'positions': (n, 3), 'quaternions': (n, 4), 'ee_position': (3,),
                    'ee_quaternion': (4,), 'sizes': (n, 3), 'hole_sides': (n,)}
        for name, shape in expected.items():
            arr = getattr(self, name)
            if arr.shape != shape:
                raise ValueError(f'Scene.{name}: shape {arr.shape}, expected {shape}')
            if not np.all(np.isfinite(arr)):
                raise ValueError(f'Scene.{name}: contains NaN or inf: {arr.tolist()}')
        norms = np.linalg.norm(np.vstack([self.quaternions, self.ee_quaternion]), axis=1)
        bad = np.flatnonzero(np.abs(norms - 1.0) > 1e-3)
        if bad.size:
            k = int(bad[0])
            name = 'ee_quaternion' if k == n else f'quaternions[{k}]'
            raise ValueError(f'Scene.{name}: not a unit quaternion (norm {norms[k]:.6f})')
        if self.held is not None:
            if not 0 <= self.held < n:
                raise ValueError(f'Scene.held: index {self.held} out of range 0..{n - 1}')
            if not self.gripper_closed:
                raise ValueError('Scene.held: an object is held but the gripper is open')
        return self

    def to_dict(self) -> dict:
        """Plain python types (lists, floats, ints, str, None) for checkpoints and logs."""
        return {
            'object_ids': list(self.object_ids),
            'positions': self.positions.tolist(),
            'quaternions': self.quaternions.tolist(),
            'ee_position': self.ee_position.tolist(),
            'ee_quaternion': self.ee_quaternion.tolist(),
            'gripper_closed': bool(self.gripper_closed),
            'held': self.held,
            'sizes': self.sizes.tolist(),
            'hole_sides': self.hole_sides.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> 'Scene':
        return cls(**d)
