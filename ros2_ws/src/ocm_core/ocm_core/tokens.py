"""Object-centric observation: one token per object plus a global part (issue 12).

The paper's observation (:func:`ocm_core.scene.observations`) holds raw absolute poses
only; nothing says which object is what, which one is held or what is already in place.
This encoding says it, written once as a pure, batched numpy function
(:func:`token_observations`) that the single env and the batched env both call.

Per object i (``TOKEN_DIM`` = 23 columns, scene order)::

    position (3), quaternion (4), type one-hot (3: cube, cylinder, holed_cube),
    residual (7), held (1), in_place (1), member (1), to_held_target (3)

* ``residual``: the target-minus-current configuration vector of the OCM reward
  (``reward.ocm_reward``: ``v_k = pose_k - pose_reference``, target quaternions
  canonicalised, current ones aligned to them): ``v_k^target - v_k^current``. 0 for the
  reference and for objects outside the target configuration.
* ``in_place``: the member's configuration vector matches within the task's tolerances
  and it is not held (the reference: not held). 0 for non-members.
* ``member``: the object belongs to the target configuration.
* ``to_held_target``: ``position_i - target position of the held object``, where the
  target position of the held member h is ``position_h + residual_h[:3]``; 0 when the
  held object has no target (nothing held, a distractor, the reference). A place onto
  object i puts the held object at the top of i, so this says where a place would go.

Global part (``GLOBAL_DIM`` = 18 columns)::

    ee_position (3), ee_quaternion (4), gripper_closed (1), ee_residual (7),
    ee_member (1), ee_in_place (1), held_has_target (1)

The flat layout is ``[token_0, ..., token_{N-1}, global]`` (``N * TOKEN_DIM + GLOBAL_DIM``)
so gymnasium Box consumers (SB3 peers) still work; :func:`split_tokens` undoes it.
"""

import numpy as np

from .reward import align_quaternions, canonical_quaternions, configuration_vectors
from .scene import member_poses

#: Object types of the one-hot, in column order (``task.SHAPES``).
OBJECT_TYPES = ('cube', 'cylinder', 'holed_cube')

#: (name, width) of the token columns, in order.
TOKEN_FIELDS = (('position', 3), ('quaternion', 4), ('type', 3), ('residual', 7),
                ('held', 1), ('in_place', 1), ('member', 1), ('to_held_target', 3))
#: (name, width) of the global columns, in order.
GLOBAL_FIELDS = (('ee_position', 3), ('ee_quaternion', 4), ('gripper_closed', 1),
                 ('ee_residual', 7), ('ee_member', 1), ('ee_in_place', 1),
                 ('held_has_target', 1))
TOKEN_DIM = sum(w for _, w in TOKEN_FIELDS)
GLOBAL_DIM = sum(w for _, w in GLOBAL_FIELDS)


def _columns(fields) -> dict:
    out, start = {}, 0
    for name, width in fields:
        out[name] = slice(start, start + width)
        start += width
    return out


#: name -> slice of the token / global columns.
TOKEN_COLUMNS = _columns(TOKEN_FIELDS)
GLOBAL_COLUMNS = _columns(GLOBAL_FIELDS)

#: Columns holding lengths (m): an encoder may scale them up (cm-scale differences decide).
def _range(s: slice, width=None) -> np.ndarray:
    return np.arange(s.start, s.stop if width is None else s.start + width)


TOKEN_LENGTH_COLUMNS = np.concatenate([_range(TOKEN_COLUMNS['position']),
                                       _range(TOKEN_COLUMNS['residual'], 3),
                                       _range(TOKEN_COLUMNS['to_held_target'])])
GLOBAL_LENGTH_COLUMNS = np.concatenate([_range(GLOBAL_COLUMNS['ee_position']),
                                        _range(GLOBAL_COLUMNS['ee_residual'], 3)])


def observation_size(n_objects: int) -> int:
    """Length of the flat token observation of N objects: N * TOKEN_DIM + GLOBAL_DIM."""
    return int(n_objects) * TOKEN_DIM + GLOBAL_DIM


def n_objects_of(size: int) -> int:
    """N of a flat token observation of length ``size`` (ValueError if it fits none)."""
    n, rest = divmod(int(size) - GLOBAL_DIM, TOKEN_DIM)
    if n < 1 or rest:
        raise ValueError(f'{size} is not N * {TOKEN_DIM} + {GLOBAL_DIM} for any N >= 1')
    return n


def split_tokens(obs, n_objects: int) -> tuple:
    """Flat observations (..., N * TOKEN_DIM + GLOBAL_DIM) -> tokens (..., N, TOKEN_DIM),
    global (..., GLOBAL_DIM). Works on numpy arrays and torch tensors alike."""
    n = int(n_objects)
    lead = obs.shape[:-1]
    tokens = obs[..., :n * TOKEN_DIM].reshape(*lead, n, TOKEN_DIM)
    return tokens, obs[..., n * TOKEN_DIM:]


def type_one_hot(shapes) -> np.ndarray:
    """(N, 3) float one-hot of object shapes (names of :data:`OBJECT_TYPES`)."""
    out = np.zeros((len(shapes), len(OBJECT_TYPES)))
    for i, shape in enumerate(shapes):
        out[i, OBJECT_TYPES.index(shape)] = 1.0
    return out


def target_residuals(poses, target, member_indices, pos_tol: float, ori_tol: float) -> tuple:
    """Target-minus-current configuration vectors per member row (the OCM reward's).

    poses (B, M, 7) member poses of ``scene.member_poses`` (objects then the EE),
    target (B, K, 7) or (K, 7) the instantiated OTC (reference first), member_indices
    (K,) row of each member in ``poses`` -> (residual (B, M, 7) float, matched (B, M)
    bool): residual of member k (k >= 1) = v_k^target - v_k^current, 0 on the reference
    and on non-members; matched: the position and quaternion parts are within
    ``pos_tol`` / ``ori_tol`` (True on the reference, False on non-members).
    """
    poses = np.asarray(poses, dtype=np.float64)
    b, m = poses.shape[:2]
    idx = np.asarray(member_indices, dtype=np.intp)
    tgt = np.asarray(target, dtype=np.float64)
    tgt = np.broadcast_to(tgt if tgt.ndim == 3 else tgt[None], (b, *tgt.shape[-2:])).copy()
    cur = poses[:, idx].copy()
    # The same quaternion conventions as reward.ocm_reward (q and -q are one pose).
    tgt[..., 3:] = canonical_quaternions(tgt[..., 3:])
    cur[..., 3:] = align_quaternions(cur[..., 3:], tgt[..., 3:])
    diff = configuration_vectors(tgt) - configuration_vectors(cur)       # (B, K-1, 7)
    residual = np.zeros((b, m, 7))
    residual[:, idx[1:]] = diff
    matched = np.zeros((b, m), dtype=bool)
    matched[:, idx[1:]] = ((np.linalg.norm(diff[..., :3], axis=-1) < pos_tol)
                           & (np.linalg.norm(diff[..., 3:], axis=-1) < ori_tol))
    matched[:, idx[0]] = True
    return residual, matched


def token_observations(positions, quaternions, ee_positions, ee_quaternions, gripper_closed,
                       held, target, types, member_indices, pos_tol: float,
                       ori_tol: float) -> np.ndarray:
    """The object-centric observations of B scenes, float32 (B, N * TOKEN_DIM + GLOBAL_DIM)
    (layout in the module docstring).

    positions (B, N, 3), quaternions (B, N, 4), ee_positions (B, 3), ee_quaternions
    (B, 4), gripper_closed (B,) bool, held (B,) int (-1: nothing), target (B, K, 7) or
    (K, 7) OTC poses, types (N, 3) one-hot (:func:`type_one_hot`), member_indices (K,)
    (``Task.member_indices``: objects 0..N-1, the EE is N), the match tolerances.
    """
    positions = np.asarray(positions, dtype=np.float64)
    quaternions = np.asarray(quaternions, dtype=np.float64)
    b, n = positions.shape[:2]
    held = np.asarray(held, dtype=np.int64).reshape(b)
    poses = member_poses(positions, quaternions, ee_positions, ee_quaternions)
    residual, matched = target_residuals(poses, target, member_indices, pos_tol, ori_tol)
    is_member = np.zeros(n + 1, dtype=bool)
    is_member[np.asarray(member_indices, dtype=np.intp)] = True
    is_held = np.arange(n) == held[:, None]                              # (B, N)
    rows = np.arange(b)
    h = np.maximum(held, 0)
    # A held object "has a target" when it is a member other than the reference.
    has_target = (held >= 0) & is_member[h] & (h != np.asarray(member_indices)[0])
    held_target = positions[rows, h] + residual[rows, h, :3]             # (B, 3)
    to_held = np.where(has_target[:, None, None], positions - held_target[:, None, :], 0.0)

    tok = np.zeros((b, n, TOKEN_DIM), dtype=np.float64)
    c = TOKEN_COLUMNS
    tok[..., c['position']] = positions
    tok[..., c['quaternion']] = np.clip(quaternions, -1.0, 1.0)
    tok[..., c['type']] = np.asarray(types, dtype=np.float64)[None]
    tok[..., c['residual']] = residual[:, :n]
    tok[..., c['held']] = is_held[..., None]
    tok[..., c['in_place']] = (matched[:, :n] & is_member[None, :n] & ~is_held)[..., None]
    tok[..., c['member']] = is_member[None, :n, None]
    tok[..., c['to_held_target']] = to_held

    glob = np.zeros((b, GLOBAL_DIM), dtype=np.float64)
    g = GLOBAL_COLUMNS
    glob[:, g['ee_position']] = ee_positions
    glob[:, g['ee_quaternion']] = np.clip(ee_quaternions, -1.0, 1.0)
    glob[:, g['gripper_closed']] = np.asarray(gripper_closed, dtype=bool).reshape(b, 1)
    glob[:, g['ee_residual']] = residual[:, n]
    glob[:, g['ee_member']] = is_member[n]
    glob[:, g['ee_in_place']] = (matched[:, n] & is_member[n])[:, None]
    glob[:, g['held_has_target']] = has_target[:, None]
    return np.concatenate([tok.reshape(b, n * TOKEN_DIM), glob], axis=1).astype(np.float32)


def task_token_observations(task, positions, quaternions, ee_positions, ee_quaternions,
                            gripper_closed, held, target) -> np.ndarray:
    """:func:`token_observations` with the types, members and tolerances of ``task``
    (an ``ocm_core.task.Task``); ``target`` (B, K, 7) or (K, 7)."""
    return token_observations(
        positions, quaternions, ee_positions, ee_quaternions, gripper_closed, held, target,
        task_types(task), task.member_indices, task.position_tolerance,
        task.orientation_tolerance)


def task_types(task) -> np.ndarray:
    """(N, 3) type one-hot of a task's objects (scene order)."""
    return type_one_hot([o.shape for o in task.all_objects])


def scene_token_observation(task, scene, target) -> np.ndarray:
    """float32 (N * TOKEN_DIM + GLOBAL_DIM,) of one ``Scene`` (a batch of one)."""
    held = -1 if scene.held is None else scene.held
    return task_token_observations(
        task, scene.positions[None], scene.quaternions[None], scene.ee_position[None],
        scene.ee_quaternion[None], np.array([scene.gripper_closed]), np.array([held]),
        np.asarray(getattr(target, 'poses', target)))[0]
