"""Rewards: the OCM reward of Liu et al. 2020 (equations (4)-(9)) and the linear baseline.

This is the only OCM implementation in the project (abstract env, physics env and the
reward node call it). Pure numpy, vectorised over a batch of configurations,
deterministic. The maths and the decisions on the cases the paper leaves open are in
docs/rewards.md; in short:

* configuration vector of member k (k = 1..K-1) w.r.t. the reference (index 0), 7
  components: ``v_k = pose_k - pose_0 = (dx, dy, dz, dqw, dqx, dqy, dqz)`` (eq. (4));
* ``d_k = ||v_k^target - v_k^current||`` (eqs. (5), (6));
  ``rho_k = pearson(v_k^target, v_k^current)`` over the 7 components (eqs. (7), (8));
* ``R = -sum_k d_k^0.5 + sum_k (((rho_k + 1) / 2)^0.5 - 1)`` while OTC != OCC, and
  ``R = R_final`` when they match (eq. (9));
* quaternion sign: target quaternions are canonicalised (first non-zero component
  positive, i.e. w >= 0), each current quaternion takes the sign closest to its target
  quaternion, so q and -q give the same reward;
* Pearson with zero variance: a vector is "constant" when its centred norm is <=
  ``const_tol``; both constant -> rho = 1 if d <= const_tol else 0; exactly one
  constant -> rho = 0;
* OTC = OCC: for every k, ``||dp_target - dp_current|| < pos_tol`` (positions, m) and
  ``||dq_target - dq_current|| < ori_tol`` (quaternion part of the vector).
"""

from dataclasses import dataclass

import numpy as np

#: Centred-norm threshold below which a configuration vector counts as constant.
CONST_TOL = 1e-3


@dataclass
class OCMResult:
    """Result of :func:`ocm_reward` for a batch of B configurations of K members.

    reward (B,), distances (B, K-1), correlations (B, K-1), matched (B,) bool,
    position_errors (B, K-1), orientation_errors (B, K-1).
    """

    reward: np.ndarray
    distances: np.ndarray
    correlations: np.ndarray
    matched: np.ndarray
    position_errors: np.ndarray
    orientation_errors: np.ndarray


def _norm(x: np.ndarray) -> np.ndarray:
    # Euclidean norm over the last axis; cheaper than np.linalg.norm on tiny arrays.
    return np.sqrt(np.einsum('...i,...i->...', x, x))


def canonical_quaternions(q: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) with the sign making the first non-zero component positive
    (w > 0 whenever w != 0)."""
    q = np.asarray(q, dtype=np.float64)
    nonzero = np.abs(q) > 1e-12
    first = np.argmax(nonzero, axis=-1)
    lead = np.take_along_axis(q, first[..., None], axis=-1)
    return np.where(lead < 0.0, -q, q)


def align_quaternions(q: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Flip each quaternion of q (..., 4) to the sign with q . reference >= 0."""
    dot = np.einsum('...i,...i->...', q, reference)[..., None]
    return np.where(dot < 0.0, -q, q)


def configuration_vectors(poses: np.ndarray) -> np.ndarray:
    """Equation (4): poses (..., K, 7) -> vectors (..., K-1, 7) from member 0 to others."""
    return poses[..., 1:, :] - poses[..., :1, :]


def pearson(a: np.ndarray, b: np.ndarray, const_tol: float = CONST_TOL) -> np.ndarray:
    """Pearson coefficient over the last axis (eqs. (7), (8)) with the zero-variance rule.

    a, b broadcastable (..., n) -> (...,) in [-1, 1].
    """
    a, b = np.broadcast_arrays(np.asarray(a, np.float64), np.asarray(b, np.float64))
    ac = a - a.mean(axis=-1, keepdims=True)
    bc = b - b.mean(axis=-1, keepdims=True)
    na = _norm(ac)
    nb = _norm(bc)
    const_a = na <= const_tol
    const_b = nb <= const_tol
    with np.errstate(invalid='ignore', divide='ignore'):
        rho = np.einsum('...i,...i->...', ac, bc) / (na * nb)
    equal = _norm(a - b) <= const_tol
    rho = np.where(const_a & const_b, np.where(equal, 1.0, 0.0),
                   np.where(const_a | const_b, 0.0, rho))
    return np.clip(rho, -1.0, 1.0)


def shaped_reward(distances: np.ndarray, correlations: np.ndarray) -> np.ndarray:
    """Eq. (9) while OTC != OCC: ``-sum_k d_k^0.5 + sum_k (((rho_k + 1) / 2)^0.5 - 1)``.

    distances, correlations (..., K-1) -> (...,).
    """
    return (-np.sum(np.sqrt(distances), axis=-1)
            + np.sum(np.sqrt((correlations + 1.0) / 2.0) - 1.0, axis=-1))


def ocm_reward(current, target, *, r_final: float, pos_tol: float, ori_tol: float,
               const_tol: float = CONST_TOL) -> OCMResult:
    """OCM reward, equations (4)-(9), for a batch of current configurations.

    Parameters
    ----------
    current : array (B, K, 7) or (K, 7)
        Member poses ``[x, y, z, qw, qx, qy, qz]`` of the OCC, reference member first.
        A (K, 7) input is treated as B = 1 (outputs keep the batch axis).
    target : array (K, 7) or (B, K, 7)
        The OTC, same member order (one per batch row if 3-D: per-episode targets).
    r_final : float
        Reward when OTC = OCC.
    pos_tol, ori_tol : float
        Match tolerances on each configuration vector's position (m) and quaternion
        error.
    const_tol : float
        Zero-variance threshold of the Pearson coefficient.

    """
    cur = np.asarray(current, dtype=np.float64)
    if cur.ndim == 2:
        cur = cur[None]
    tgt = np.asarray(target, dtype=np.float64)
    if tgt.ndim == 2:
        tgt = tgt[None]
    if (cur.ndim != 3 or cur.shape[-1] != 7 or tgt.ndim != 3 or tgt.shape[1:] != cur.shape[1:]
            or tgt.shape[0] not in (1, cur.shape[0])):
        raise ValueError(f'ocm_reward: current {np.shape(current)} and target '
                         f'{np.shape(target)} must be (B, K, 7) and (K, 7) or (B, K, 7)')
    if tgt.shape[1] < 2:
        raise ValueError('ocm_reward: need at least 2 members (reference + one)')
    tgt = tgt.copy()
    tgt[..., 3:] = canonical_quaternions(tgt[..., 3:])
    cur = cur.copy()
    cur[..., 3:] = align_quaternions(cur[..., 3:], tgt[..., 3:])

    tv = configuration_vectors(tgt)                # (1 or B, K-1, 7)
    cv = configuration_vectors(cur)                # (B, K-1, 7)
    diff = tv - cv
    distances = _norm(diff)                        # eqs. (5), (6)
    pos_err = _norm(diff[..., :3])
    ori_err = _norm(diff[..., 3:])
    rho = pearson(tv, cv, const_tol)               # eqs. (7), (8)
    matched = np.all((pos_err < pos_tol) & (ori_err < ori_tol), axis=-1)
    shaped = shaped_reward(distances, rho)        # eq. (9)
    reward = np.where(matched, float(r_final), shaped)
    return OCMResult(reward, distances, rho, matched, pos_err, ori_err)


def linear_reward(matched, values) -> np.ndarray:
    """Linear baseline (section V.C): ``values = (step, success)``, e.g. (-1, +1) for
    task b: ``success`` where matched else ``step``. matched (B,) -> (B,) float."""
    step, success = values
    return np.where(np.asarray(matched, dtype=bool), float(success), float(step))


@dataclass
class RewardTerms:
    """What a bound reward function returns: all (B,) or (B, K-1)."""

    reward: np.ndarray
    matched: np.ndarray
    distances: np.ndarray
    correlations: np.ndarray


class OCMReward:
    """OCM reward bound to one task and one instantiated target (one episode)."""

    kind = 'ocm'

    def __init__(self, task, target):
        self.task = task
        self.target = np.asarray(getattr(target, 'poses', target), dtype=np.float64)

    def ocm(self, current) -> OCMResult:
        t = self.task
        return ocm_reward(current, self.target, r_final=t.r_final,
                          pos_tol=t.position_tolerance, ori_tol=t.orientation_tolerance)

    def __call__(self, current, resting=True) -> RewardTerms:
        """Terms for configurations ``current`` (B, K, 7) or (K, 7).

        ``resting`` (B,) or scalar bool: whether each scene's objects rest in place
        (``markov.at_rest``: the gripper is open and holds nothing). OTC = OCC counts
        as matched, and earns ``r_final``, only where it is True: a member hanging from
        the cup at its target pose has not been placed.
        """
        r = self.ocm(current)
        matched = r.matched & np.asarray(resting, dtype=bool)
        reward = np.where(matched, r.reward, shaped_reward(r.distances, r.correlations))
        return RewardTerms(reward, matched, r.distances, r.correlations)


class LinearReward(OCMReward):
    """Linear baseline; success is the same OTC = OCC test as the OCM reward."""

    kind = 'linear'

    def __call__(self, current, resting=True) -> RewardTerms:
        r = self.ocm(current)
        matched = r.matched & np.asarray(resting, dtype=bool)
        values = (self.task.linear_step_reward, self.task.linear_success_reward)
        return RewardTerms(linear_reward(matched, values), matched, r.distances,
                           r.correlations)


REWARDS = {'ocm': OCMReward, 'linear': LinearReward}


def make_reward_fn(kind: str, task, target):
    """``'ocm'`` or ``'linear'`` reward bound to a task and a TargetConfiguration."""
    try:
        return REWARDS[kind](task, target)
    except KeyError:
        raise ValueError(f'unknown reward {kind!r}; choose from {sorted(REWARDS)}') from None
