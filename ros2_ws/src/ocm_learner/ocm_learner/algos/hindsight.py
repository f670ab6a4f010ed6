"""Hindsight relabelling by object identity, for the default learner (issue 12).

An episode of task b that stacked the green block on the blue one failed, but it is a
success of the same task with those two objects' names swapped for the yellow and the
red cube's. Objects of one class (shape, size and hole) are interchangeable in the rules:
the precondition table and the transitions of `ocm_core.markov` depend on positions,
sizes and holes only. Renaming objects of one class therefore maps a real trajectory
onto a real trajectory of the same task: the same actions on the renamed objects, the
same outcomes, the same action masks with their columns renamed, and rewards that the
task's own reward function gives the renamed scenes. The episode's target (its
instantiated poses) stays as it was: the renamed scenes are judged against it by the
task's reward function, so their rewards and their termination are what the env gives
those scenes with that target. (For anchors other than the reference, such as task c's
holed cubes, that target may not be the one the env would have drawn for the renamed
first scene; the transitions are still the env's.)

`relabel_rollout` finds, for every stretch of an episode in a rollout, the first step
after which some renaming (not the identity) makes the scene match the target, and
returns that stretch renamed, ending in the success. The search is geometric: a
candidate reference object r of the reference's class, then for every other member k
the object of k's class nearest to where k's target vector from r points; the renaming
is kept only when the task's reward function says the renamed scene is matched (the one
success rule, `markov.reward_terms`).

The states come from the env's ``state_arrays`` (the batched env's arrays, or each
`ManipulationEnv`'s perceived scene stacked by `envs.vector.SeededVectorEnv`). On the
abstract backend, in process or over the ROS graph, a renamed stretch is exactly what the
env would give. On the physics backend the scenes are measured ones and the renamed
masks, rewards and success are those of the rules and the reward function on them: what
the robot would most likely have met, not a replay of the simulation.

Shapes: T steps, E envs, N objects, K target members, B states.
"""

import numpy as np

from ocm_core.markov import reward_terms
from ocm_core.reward import make_reward_fn
from ocm_core.tokens import task_token_observations

from .object_centric import env_to_joint, joint_to_env

#: Raw state arrays a relabelling needs, as the envs' ``state_arrays`` give them.
STATE_KEYS = ('pos', 'quat', 'ee', 'eeq', 'closed', 'held', 'target')


def applies_to(task) -> bool:
    """Whether relabelling by object identity can apply: episodes end on success and
    every target member is an object (a target that includes the EE pose, as task a's,
    cannot be renamed), with at least two members."""
    n = task.n_objects
    members = np.asarray(task.member_indices)
    return (bool(getattr(task, 'terminate_on_success', True)) and len(members) >= 2
            and bool((members < n).all()))


def object_classes(task) -> np.ndarray:
    """(N,) int: objects with equal class ids are interchangeable (shape, size, hole)."""
    keys = [(o.shape, tuple(np.round(np.asarray(o.size, dtype=np.float64), 6)),
             round(float(o.hole_side), 6)) for o in task.all_objects]
    ids = {k: i for i, k in enumerate(dict.fromkeys(keys))}
    return np.array([ids[k] for k in keys], dtype=np.int64)


def renamings(task, reward_fn, pos, quat, ee, eeq, closed, held, target) -> np.ndarray:
    """For B scenes, a renaming under which each scene matches its target.

    pos (B, N, 3), quat (B, N, 4), ee (B, 3), eeq (B, 4), closed (B,) bool, held (B,)
    int, target (B, K, 7) -> int64 (B, N): row b is a permutation p (slot s shows object
    p[s]) other than the identity whose renamed scene is matched, or all -1 when none is.
    """
    b, n = pos.shape[:2]
    members = np.asarray(task.member_indices)
    classes = object_classes(task)   # a few dozen objects at most: cheap to redo
    out = np.full((b, n), -1, dtype=np.int64)
    ref = int(members[0])
    offsets = target[:, 1:, :3] - target[:, :1, :3]                      # (B, K-1, 3)
    tol = float(task.position_tolerance)
    candidates, rows = [], []
    for r in np.flatnonzero(classes == classes[ref]):
        expected = pos[:, r:r + 1] + offsets                             # (B, K-1, 3)
        dist = np.linalg.norm(pos[:, None] - expected[:, :, None], axis=-1)  # (B, K-1, N)
        for j, k in enumerate(members[1:]):
            dist[:, j, classes != classes[k]] = np.inf
        dist[:, :, r] = np.inf
        nearest = dist.argmin(-1)                                         # (B, K-1)
        close = np.take_along_axis(dist, nearest[..., None], -1)[..., 0] < tol
        for i in np.flatnonzero(close.all(-1)):
            chosen = [r, *nearest[i].tolist()]
            if len(set(chosen)) < len(chosen):
                continue
            p = _complete(chosen, members, classes)
            if p is not None and not np.array_equal(p, np.arange(n)):
                candidates.append(p)
                rows.append(i)
    if not candidates:
        return out
    p = np.stack(candidates)
    rows = np.asarray(rows)
    renamed = rename_states(p, pos[rows], quat[rows], held[rows])
    terms = _reward_terms(task, reward_fn, target[rows], renamed[0], renamed[1], ee[rows],
                          eeq[rows], renamed[2], closed[rows])
    for c in np.flatnonzero(np.asarray(terms.matched, dtype=bool)):
        if out[rows[c], 0] < 0:
            out[rows[c]] = p[c]
    return out


def _complete(chosen, members, classes):
    """The permutation that puts object chosen[i] in member slot members[i] and fills the
    other slots of each class with that class's remaining objects in order (None when a
    chosen object's class differs from its slot's)."""
    n = len(classes)
    p = np.full(n, -1, dtype=np.int64)
    for slot, obj in zip(members, chosen):
        if classes[slot] != classes[obj]:
            return None
        p[slot] = obj
    for c in np.unique(classes):
        free_slots = [s for s in np.flatnonzero(classes == c) if p[s] < 0]
        rest = [o for o in np.flatnonzero(classes == c) if o not in set(p.tolist())]
        p[free_slots] = rest
    return p


def rename_states(p, pos, quat, held):
    """Scenes with objects renamed by permutations p (B, N): slot s gets object p[s].
    Returns (pos (B, N, 3), quat (B, N, 4), held (B,)) in the new names."""
    rows = np.arange(len(p))[:, None]
    inverse = np.argsort(p, axis=1)
    new_held = np.where(held >= 0, inverse[np.arange(len(p)), np.maximum(held, 0)], -1)
    return pos[rows, p], quat[rows, p], new_held


def _reward_terms(task, reward_fn, target, pos, quat, ee, eeq, held, closed):
    """`markov.reward_terms` with the reward function bound to per-scene targets."""
    reward_fn.target = target
    return reward_terms(task, reward_fn, pos, quat, ee, eeq, held, closed)


def relabel_rollout(task, reward_kind: str, states: list, joint_actions, masks, rewards,
                    terminated, truncated) -> dict | None:
    """The renamed stretches of one rollout that end in a success.

    states: T + 1 dicts of `STATE_KEYS` arrays (E, ...): the state before each step, then
    the one after the last step. joint_actions (T, E) int, masks (T, E, 4, N) bool or
    None, rewards / terminated / truncated (T, E). A stretch is a run of steps of one env
    within one episode; the state after an episode's last step is not kept (the env
    reset), so that step is not searched. Actions are the actor's joint indices
    (`object_centric.joint_to_env`).

    Returns None when nothing was found, else a dict: ``obs`` (M, D) float32 tokens,
    ``actions`` (M,) joint indices, ``masks`` (M, 4, N) or None, ``rewards`` (M,),
    ``lengths`` (S,) steps of each stretch in order (each ends in its success),
    ``stretches`` (S, 3) int (env, first step, last step) and ``renamings`` (S, N) the
    permutation of each (slot s shows object p[s]).
    """
    if not applies_to(task):
        return None
    t_len, e_len = np.shape(rewards)
    if len(states) != t_len + 1:  # e.g. a lost step's state left in: shifted by one
        raise ValueError(f'relabel_rollout: {len(states)} states for {t_len} steps '
                         f'(needs {t_len + 1}: before each step and after the last)')
    n = task.n_objects
    reward_fn = make_reward_fn(reward_kind, task, np.zeros((len(task.member_indices), 7)))
    ended = np.asarray(terminated, bool) | np.asarray(truncated, bool)
    stacked = {k: np.stack([s[k] for s in states]) for k in STATE_KEYS}  # (T+1, E, ...)
    # after[t, e]: the state after step t is kept (the episode did not end at t).
    after_known = ~ended
    found = np.full((t_len, e_len, n), -1, dtype=np.int64)
    t_idx, e_idx = np.nonzero(after_known)
    if len(t_idx):
        s = {k: v[t_idx + 1, e_idx] for k, v in stacked.items()}
        found[t_idx, e_idx] = renamings(task, reward_fn, s['pos'], s['quat'], s['ee'],
                                        s['eeq'], s['closed'], s['held'], s['target'])
    obs, actions, new_masks, new_rewards, lengths, where, used = [], [], [], [], [], [], []
    for e in range(e_len):
        start = 0
        for t in range(t_len):
            if (found[t, e, 0] >= 0 and start <= t
                    and _matched_under(task, reward_fn, stacked, start, e, found[t, e])):
                # The stretch would start in a renamed success: the episode had already
                # matched the renamed target before this rollout, and a transition out of
                # a terminal state is none the env can give. Nothing to relabel here.
                start = t_len
            if found[t, e, 0] >= 0 and start <= t:
                stretch = np.arange(start, t + 1)
                p = np.broadcast_to(found[t, e], (len(stretch), n))
                obs.append(_renamed_obs(task, stacked, stretch, e, p))
                skill, obj = joint_to_env(np.asarray(joint_actions)[stretch, e], n).T
                inverse = np.argsort(p[0])
                actions.append(env_to_joint(skill, np.where(skill == 0, 0, inverse[obj]), n))
                if masks is not None:
                    new_masks.append(np.asarray(masks)[stretch, e][:, :, p[0]])
                new_rewards.append(_renamed_rewards(task, reward_fn, stacked, stretch, e,
                                                    p, np.asarray(rewards)[stretch, e]))
                lengths.append(len(stretch))
                where.append((e, start, t))
                used.append(p[0].copy())
                start = t_len  # one stretch per episode part: the rest is after success
            if ended[t, e]:
                start = t + 1
    if not lengths:
        return None
    return {'obs': np.concatenate(obs), 'actions': np.concatenate(actions),
            'masks': None if masks is None else np.concatenate(new_masks),
            'rewards': np.concatenate(new_rewards), 'lengths': np.asarray(lengths),
            'stretches': np.asarray(where, dtype=np.int64), 'renamings': np.stack(used)}


def _matched_under(task, reward_fn, stacked, t, e, p) -> bool:
    """Whether the state before step t of env e, renamed by p (N,), matches its target."""
    s = {k: v[t:t + 1, e] for k, v in stacked.items()}
    pos, quat, held = rename_states(p[None], s['pos'], s['quat'], s['held'])
    return bool(_reward_terms(task, reward_fn, s['target'], pos, quat, s['ee'], s['eeq'],
                              held, s['closed']).matched[0])


def _renamed_obs(task, stacked, stretch, e, p):
    s = {k: v[stretch, e] for k, v in stacked.items()}
    pos, quat, held = rename_states(p, s['pos'], s['quat'], s['held'])
    return task_token_observations(task, pos, quat, s['ee'], s['eeq'], s['closed'], held,
                                   s['target'])


def _renamed_rewards(task, reward_fn, stacked, stretch, e, p, rewards):
    """The real rewards with their base part recomputed on the renamed scenes after each
    step (the penalties depend on the outcomes, which renaming keeps)."""
    s = {k: v[stretch + 1, e] for k, v in stacked.items()}
    base = _reward_terms(task, reward_fn, s['target'], s['pos'], s['quat'], s['ee'],
                         s['eeq'], s['held'], s['closed']).reward
    pos, quat, held = rename_states(p, s['pos'], s['quat'], s['held'])
    renamed = _reward_terms(task, reward_fn, s['target'], pos, quat, s['ee'], s['eeq'], held,
                            s['closed']).reward
    return np.asarray(rewards, dtype=np.float64) - base + renamed
