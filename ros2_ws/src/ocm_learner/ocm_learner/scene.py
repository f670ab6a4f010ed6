"""The scene: poses of all objects, the end effector and the gripper (the paper's state s).

Both environments build their observations only through :meth:`Scene.observation`, so
the state encoding is defined in exactly one place::

    [pos_0, quat_0, ..., pos_{N-1}, quat_{N-1}, ee_pos, ee_quat, gripper_closed]  (7 N + 8,)

Positions in metres in the world (= UR5 base) frame, quaternions (w, x, y, z).
"""

from dataclasses import dataclass, field

import numpy as np

#: Default full extents (m) of an object when a scene carries no sizes: a 5 cm cube.
DEFAULT_SIZE = (0.05, 0.05, 0.05)

#: Vertical gap (m) tolerated between bottom(j) and top(i) for "j rests on i".
SUPPORT_Z_TOL = 0.01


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
        """The state vector, float32 ``(7 N + 8,)`` (layout in the module docstring)."""
        poses = np.concatenate([self.positions, self.quaternions], axis=1).reshape(-1)
        obs = np.concatenate([
            poses, self.ee_position, self.ee_quaternion, [1.0 if self.gripper_closed else 0.0]
        ]).astype(np.float32)
        # Keep unit quaternions inside the [-1, 1] observation box despite rounding.
        n = self.n_objects
        quat_idx = np.concatenate([np.arange(7 * i + 3, 7 * i + 7) for i in range(n + 1)])
        obs[quat_idx] = np.clip(obs[quat_idx], -1.0, 1.0)
        return obs

    def member_poses(self) -> np.ndarray:
        """Poses ``(N + 1, 7)`` ``[x, y, z, qw, qx, qy, qz]``: the objects, then the EE.

        Row N is the end effector (member id ``ee``); it is also ``obs[:7 (N + 1)]``.
        """
        poses = np.empty((self.n_objects + 1, 7))
        poses[:-1, :3] = self.positions
        poses[:-1, 3:] = self.quaternions
        poses[-1, :3] = self.ee_position
        poses[-1, 3:] = self.ee_quaternion
        return poses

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

    def bottom(self, i: int) -> float:
        """z of the bottom face of upright object i (m)."""
        return float(self.positions[i, 2] - 0.5 * self.sizes[i, 2])

    def _over(self, j: int, i: int) -> bool:
        # Centre of j inside the xy half-size of i (axis-aligned; yaw is small or zero).
        d = np.abs(self.positions[j, :2] - self.positions[i, :2])
        return bool(np.all(d <= 0.5 * self.sizes[i, :2]))

    def objects_on_top_of(self, i: int) -> list:
        """Indices j resting on object i: xy of j within the half-size of i and
        bottom(j) ~ top(i) (within SUPPORT_Z_TOL). The held object rests on nothing."""
        out = []
        for j in range(self.n_objects):
            if j == i or j == self.held or i == self.held:
                continue
            if self._over(j, i) and abs(self.bottom(j) - self.top(i)) <= SUPPORT_Z_TOL:
                out.append(j)
        return out

    def objects_inside(self, i: int) -> list:
        """Indices j standing inside the through-hole of object i (a holed cube)."""
        if self.hole_sides[i] <= 0.0:
            return []
        out = []
        for j in range(self.n_objects):
            if j == i or j == self.held or i == self.held:
                continue
            d = np.abs(self.positions[j, :2] - self.positions[i, :2])
            if (np.all(d <= 0.5 * self.hole_sides[i])
                    and self.bottom(j) < self.top(i) - SUPPORT_Z_TOL
                    and self.top(j) > self.bottom(i) + SUPPORT_Z_TOL):
                out.append(j)
        return out

    def blocked(self) -> np.ndarray:
        """(N,) bool: ``len(blockers(i)) > 0`` for every i, vectorised."""
        n = self.n_objects
        h = self.sizes[:, 2]
        top = self.positions[:, 2] + 0.5 * h
        bottom = self.positions[:, 2] - 0.5 * h
        dxy = np.abs(self.positions[:, None, :2] - self.positions[None, :, :2])   # [j, i]
        over = np.all(dxy <= 0.5 * self.sizes[None, :, :2], axis=-1)
        on_top = over & (np.abs(bottom[:, None] - top[None, :]) <= SUPPORT_Z_TOL)
        inside = (np.all(dxy <= 0.5 * self.hole_sides[None, :, None], axis=-1)
                  & (self.hole_sides > 0.0)[None, :]
                  & (bottom[:, None] < top[None, :] - SUPPORT_Z_TOL)
                  & (top[:, None] > bottom[None, :] + SUPPORT_Z_TOL))
        rel = (on_top | inside) & ~np.eye(n, dtype=bool)
        if self.held is not None:
            rel[self.held, :] = False
            rel[:, self.held] = False
        return rel.any(axis=0)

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
