"""The abstract ("virtual") environment of Liu et al. 2020, section V.A.

The outcomes of the skills without the motion (``markov.transition``), the same
observation (``Scene.observation``), initial scenes (``Task.sample_initial_scene``) and
reward/termination (``markov.step_result``) as the physics environment.
"""

from dataclasses import replace

import gymnasium as gym
from gymnasium import spaces
import numpy as np

from ocm_core import markov
from ocm_core.reward import make_reward_fn
from ocm_core.scene import Scene
from ocm_core.task import load_task, TargetConfiguration

#: Observation box bounds: positions (m) and quaternion components.
POSITION_LIMIT = 2.0


def observation_space(n_objects: int) -> spaces.Box:
    """Box (7 N + 8,) float32 of ``Scene.observation``."""
    low, high = [], []
    for _ in range(n_objects + 1):
        low += [-POSITION_LIMIT] * 3 + [-1.0] * 4
        high += [POSITION_LIMIT] * 3 + [1.0] * 4
    low.append(0.0)
    high.append(1.0)
    return spaces.Box(np.array(low, np.float32), np.array(high, np.float32), dtype=np.float32)


def _json_state(obj):
    """Bit-generator state -> plain python (ints stay ints, dicts stay dicts)."""
    if isinstance(obj, dict):
        return {str(k): _json_state(v) for k, v in obj.items()}
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return obj


def scene_text(scene: Scene, steps: int) -> str:
    """The ``'ansi'`` rendering of a scene, shared by both environments."""
    lines = [f'step {steps}  gripper {"closed" if scene.gripper_closed else "open"}  '
             f'held {None if scene.held is None else scene.object_ids[scene.held]}  '
             f'ee {np.round(scene.ee_position, 3).tolist()}']
    for i, oid in enumerate(scene.object_ids):
        lines.append(f'  {oid:18s} {np.round(scene.positions[i], 3).tolist()}')
    return '\n'.join(lines)


def env_task(task, reward, max_steps, render_mode, render_modes):
    """The checked constructor arguments both environments share: the loaded Task (with
    ``max_steps`` overridden when given); ValueError for a bad reward or render mode."""
    task = load_task(task)
    if max_steps is not None:
        task = replace(task, max_steps=int(max_steps))
    if reward not in ('ocm', 'linear'):
        raise ValueError(f"reward must be 'ocm' or 'linear', got {reward!r}")
    if render_mode is not None and render_mode not in render_modes:
        raise ValueError(f'unsupported render_mode {render_mode!r}')
    return task


class AbstractManipulationEnv(gym.Env):
    """Paper Markov model as a gymnasium env.

    observation: Box (7 N + 8,) float32 (``Scene.observation``).
    action: MultiDiscrete([4, N]) = (skill index of ``markov.SKILLS``, object index).
    info (reset and step): ``action_mask`` bool (4, N), plus the ``markov.step_result``
    entries after a step. Seeded only through ``reset(seed=...)``.

    Parameters
    ----------
    task : Task | str
        A Task or anything :func:`load_task` takes.
    reward : str
        ``'ocm'`` (default) or ``'linear'``.
    max_steps : int | None
        Override of the task's max_steps.
    render_mode : None | 'ansi'

    """

    metadata = {'render_modes': ['ansi']}

    def __init__(self, task='a', reward='ocm', max_steps=None, render_mode=None):
        super().__init__()
        task = env_task(task, reward, max_steps, render_mode, self.metadata['render_modes'])
        self.task = task
        self.reward_kind = reward
        self.render_mode = render_mode
        self.n_objects = task.n_objects
        self.observation_space = observation_space(self.n_objects)
        self.action_space = spaces.MultiDiscrete([len(markov.SKILLS), self.n_objects])
        self.scene = None
        self.target = None
        self.reward_fn = None
        self.steps = 0
        self.last_info = {}

    @property
    def scene(self):
        """The current Scene (None before the first reset)."""
        return self._scene

    @scene.setter
    def scene(self, scene):
        # The precondition table of the current scene, computed once per scene: it gives
        # the action mask and the next step's preconditions.
        self._scene = scene
        self._table = None if scene is None else markov.scene_table(scene)

    # -- gymnasium API --------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        """New episode. ``options={'scene': Scene}`` starts from a given scene."""
        super().reset(seed=seed)
        if options and options.get('scene') is not None:
            scene = options['scene'].copy().validate()
        else:
            scene = self.task.sample_initial_scene(self.np_random)
        self.scene = scene
        self.target = self.task.instantiate_target(scene)
        self.reward_fn = make_reward_fn(self.reward_kind, self.task, self.target)
        self.steps = 0
        info = {'action_mask': markov.action_mask(scene, self._table), 'success': False,
                'is_success': False}
        self.last_info = info
        return scene.observation(), info

    def step(self, action):
        if self.scene is None:
            raise RuntimeError('call reset() before step()')
        skill, obj = self._decode(action)
        scene_after, outcome = markov.transition(self.scene, skill, obj, self._table)
        self.steps += 1
        reward, terminated, truncated, info = markov.step_result(
            self.task, self.reward_fn, scene_after, outcome, self.steps)
        self.scene = scene_after
        info['action_mask'] = markov.action_mask(scene_after, self._table)
        info['skill'] = markov.SKILLS[skill] if 0 <= skill < len(markov.SKILLS) else None
        info['object'] = int(obj)
        self.last_info = info
        return scene_after.observation(), float(reward), terminated, truncated, info

    @staticmethod
    def _decode(action):
        a = np.asarray(action).reshape(-1)
        if a.shape != (2,):
            raise ValueError(f'action must be (skill, object), got {action!r}')
        return int(a[0]), int(a[1])

    def render(self):
        if self.render_mode != 'ansi' or self.scene is None:
            return None
        return scene_text(self.scene, self.steps)

    # -- masks, state ---------------------------------------------------------------------
    def action_mask(self) -> np.ndarray:
        """bool (4, N) of the current scene."""
        return markov.action_mask(self.scene, self._table)

    def get_state(self) -> dict:
        """Everything needed to resume exactly, as plain python types (lists, floats,
        ints, str, bool, None, dicts), safe for ``torch.load(weights_only=True)``."""
        return {
            'task': self.task.name,
            'reward': self.reward_kind,
            'steps': int(self.steps),
            'scene': None if self.scene is None else self.scene.to_dict(),
            'target_ids': None if self.target is None else list(self.target.member_ids),
            'target': None if self.target is None else self.target.poses.tolist(),
            'np_random': _json_state(self.np_random.bit_generator.state),
        }

    def set_state(self, state: dict) -> None:
        """Restore :meth:`get_state` output (same task and reward)."""
        if state['task'] != self.task.name or state['reward'] != self.reward_kind:
            raise ValueError(f'state of {state["task"]}/{state["reward"]} does not fit this '
                             f'env ({self.task.name}/{self.reward_kind})')
        rng_state = state['np_random']
        bitgen = getattr(np.random, rng_state['bit_generator'])()
        bitgen.state = rng_state
        self._np_random = np.random.Generator(bitgen)
        self.steps = int(state['steps'])
        self.scene = None if state['scene'] is None else Scene.from_dict(state['scene'])
        if state['target'] is None:
            self.target = self.reward_fn = None
        else:
            self.target = TargetConfiguration(tuple(state['target_ids']),
                                              np.array(state['target'], dtype=np.float64))
            self.reward_fn = make_reward_fn(self.reward_kind, self.task, self.target)
