"""The one gymnasium environment of the cell, over any skill backend.

``ManipulationEnv(task, backend='abstract' | 'physics' | <SkillBackend>)`` is the paper's
Markov model (Liu et al. 2020, section V.A) with the skills executed by a backend
(`ocm_core.backend.SkillBackend`): the abstract model (`markov.transition`, no motion),
the simulated UR5 in PyBullet, or a robot cell over ROS. Every backend goes through the
same step loop: decode the action -> ``backend.execute`` -> the backend's scene ->
`markov.step_result`. Initial scenes come from ``Task.sample_initial_scene(np_random)``,
so every backend starts from the same scenes for the same seed, and a policy trained over
one runs over another unchanged.

Backends named by a string are found through the entry-point group
``ocm.skill_backends`` (`ocm_core.backend.make_backend`); this module imports neither the
physics nor ROS.
"""

from dataclasses import replace

import gymnasium as gym
from gymnasium import spaces
import numpy as np

from ocm_core import markov, tokens
from ocm_core.backend import make_backend, SkillBackend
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


#: Observation encodings of the env: the paper's raw poses, or object tokens.
OBSERVATIONS = ('paper', 'tokens')
#: Bound of the token columns that are not flags (m, quaternion parts and differences).
TOKEN_LIMIT = 8.0


def token_observation_space(n_objects: int) -> spaces.Box:
    """Box (N * TOKEN_DIM + GLOBAL_DIM,) float32 of ``ocm_core.tokens`` observations."""
    size = tokens.observation_size(n_objects)
    return spaces.Box(-TOKEN_LIMIT, TOKEN_LIMIT, (size,), dtype=np.float32)


def make_observation_space(n_objects: int, observation: str = 'paper') -> spaces.Box:
    """The Box of an observation encoding: ``'paper'`` (7 N + 8) or ``'tokens'``."""
    if observation not in OBSERVATIONS:
        raise ValueError(f'observation must be one of {OBSERVATIONS}, got {observation!r}')
    if observation == 'tokens':
        return token_observation_space(n_objects)
    return observation_space(n_objects)


def json_state(obj):
    """A numpy bit-generator state (``rng.bit_generator.state``) as plain python, for the
    envs' ``get_state`` (JSON and ``torch.load(weights_only=True)`` safe): dicts keep
    their structure with str keys, numpy integers become ints, arrays lists; anything
    else is returned as is. ``rng.bit_generator.state = json_state(...)`` restores it.
    """
    if isinstance(obj, dict):
        return {str(k): json_state(v) for k, v in obj.items()}
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return obj


def scene_text(scene: Scene, steps: int) -> str:
    """The ``'ansi'`` rendering of a scene."""
    lines = [f'step {steps}  gripper {"closed" if scene.gripper_closed else "open"}  '
             f'held {None if scene.held is None else scene.object_ids[scene.held]}  '
             f'ee {np.round(scene.ee_position, 3).tolist()}']
    for i, oid in enumerate(scene.object_ids):
        lines.append(f'  {oid:18s} {np.round(scene.positions[i], 3).tolist()}')
    return '\n'.join(lines)


def decode_action(action, object_ids) -> tuple:
    """``(skill index, object index, skill name, object id)`` of a (skill, object) action.

    Indices outside the spaces become names no backend knows, so the backend answers
    UNKNOWN_SKILL / UNKNOWN_OBJECT like for any bad request. The object id is None for
    arm_init. ValueError when the action is not a pair.
    """
    a = np.asarray(action).reshape(-1)
    if a.shape != (2,):
        raise ValueError(f'action must be (skill, object), got {action!r}')
    k, o = int(a[0]), int(a[1])
    skill = markov.SKILLS[k] if 0 <= k < len(markov.SKILLS) else f'skill#{k}'
    if skill == 'arm_init':
        return k, o, skill, None
    return k, o, skill, object_ids[o] if 0 <= o < len(object_ids) else f'object#{o}'


class ManipulationEnv(gym.Env):
    """Pick-and-place skills of one task as a gymnasium env, over a skill backend.

    observation: Box (7 N + 8,) float32 (``Scene.observation`` of the backend's perceived
    scene), or with ``observation='tokens'`` the object tokens of ``ocm_core.tokens``
    (N * TOKEN_DIM + GLOBAL_DIM,) of the perceived scene and the episode's target.
    action: MultiDiscrete([4, N]) = (skill index of ``markov.SKILLS``, object index).
    info (reset and step): ``action_mask`` bool (4, N), plus after a step the
    ``markov.step_result`` entries, ``skill``, ``object``, ``message`` and ``sim_time``
    (robot seconds of the skill). Seeded only through ``reset(seed=...)``.
    Reward and success are computed on the backend's ``true_scene`` (ground truth), the
    observation and the mask on its ``scene`` (perceived; the same without noise).

    Parameters
    ----------
    task : Task | str
        A Task or anything :func:`load_task` takes.
    backend : str | SkillBackend
        ``'abstract'`` (default), ``'physics'`` or any name of the entry-point group
        ``ocm.skill_backends``, or a backend object for this task.
    reward : str
        ``'ocm'`` (default) or ``'linear'``.
    max_steps : int | None
        Override of the task's max_steps.
    render_mode : None | 'ansi' | 'rgb_array'
        'rgb_array' needs a backend with ``render_rgb()`` (physics).
    time_budget : float | None
        Robot seconds per skill before TIMEOUT (None: the backend's default).
    observation : str
        ``'paper'`` (default: the paper's raw poses) or ``'tokens'`` (object-centric).
    **backend_options
        Passed to the backend factory of a named backend (physics: ``pose_noise_std``,
        ``yaw_noise_std``, ``skill_config``, ``camera_scale``).

    """

    metadata = {'render_modes': ['ansi', 'rgb_array'], 'render_fps': 1}

    def __init__(self, task='a', backend='abstract', reward='ocm', max_steps=None,
                 render_mode=None, time_budget=None, observation='paper', **backend_options):
        super().__init__()
        task = load_task(task)
        if max_steps is not None:
            task = replace(task, max_steps=int(max_steps))
        if reward not in ('ocm', 'linear'):
            raise ValueError(f"reward must be 'ocm' or 'linear', got {reward!r}")
        if observation not in OBSERVATIONS:
            raise ValueError(f'observation must be one of {OBSERVATIONS}, got {observation!r}')
        if render_mode is not None and render_mode not in self.metadata['render_modes']:
            raise ValueError(f'unsupported render_mode {render_mode!r}')
        if isinstance(backend, str):
            backend = make_backend(backend, task, **backend_options)
        elif backend_options:
            raise TypeError(f'backend options {sorted(backend_options)} need a backend name')
        if not isinstance(backend, SkillBackend):
            raise TypeError(f'backend must be a name or a SkillBackend, got {backend!r}')
        if render_mode == 'rgb_array' and not hasattr(backend, 'render_rgb'):
            raise ValueError(f"render_mode 'rgb_array' needs a camera; the {backend.name} "
                             'backend has none')
        if backend.task.object_ids != task.object_ids:
            raise ValueError(f'the backend runs task {backend.task.name} with objects '
                             f'{backend.task.object_ids}, not {task.object_ids}')
        self.task = task
        self.backend = backend
        self.reward_kind = reward
        self.render_mode = render_mode
        self.time_budget = time_budget
        self.n_objects = task.n_objects
        self.observation_kind = observation
        self.observation_space = make_observation_space(self.n_objects, observation)
        self.action_space = spaces.MultiDiscrete([len(markov.SKILLS), self.n_objects])
        self.target = None
        self.reward_fn = None
        self.steps = 0
        self.last_info = {}
        self.last_result = None

    @property
    def scene(self):
        """The perceived scene (observation, what the skills act on); None before reset."""
        return self.backend.scene

    @property
    def true_scene(self):
        """The ground-truth scene that rewards and success are computed on."""
        return self.backend.true_scene

    # -- gymnasium API --------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        """New episode. ``options={'scene': Scene}`` starts from a given scene."""
        super().reset(seed=seed)
        if options and options.get('scene') is not None:
            initial = options['scene'].copy().validate()
        else:
            initial = self.task.sample_initial_scene(self.np_random)
        # The backend's own random streams (pose noise) are seeded from the episode seed
        # but never consume np_random: every backend starts from the same scenes.
        self.backend.reset(initial, None if seed is None else int(seed))
        # The OTC comes from the sampled scene, whatever the backend perceives.
        self.target = self.task.instantiate_target(initial)
        self.reward_fn = make_reward_fn(self.reward_kind, self.task, self.target)
        self.steps = 0
        self.last_result = None
        info = {'action_mask': self.action_mask(), 'success': False, 'is_success': False}
        self.last_info = info
        return self.observe(), info

    def step(self, action):
        """Execute (skill, object) on the backend: (obs, reward, terminated, truncated,
        info)."""
        if self.scene is None or self.reward_fn is None:
            raise RuntimeError('call reset() before step()')
        skill, obj, skill_name, object_id = decode_action(action, self.task.object_ids)
        result = self.backend.execute(skill_name, object_id, time_budget=self.time_budget)
        self.steps += 1
        reward, terminated, truncated, info = markov.step_result(
            self.task, self.reward_fn, self.true_scene, result.outcome, self.steps)
        info['action_mask'] = self.action_mask()
        info['skill'] = markov.SKILLS[skill] if 0 <= skill < len(markov.SKILLS) else None
        info['object'] = int(obj)
        info['message'] = result.message
        info['sim_time'] = float(result.duration)
        # Wall time stays out of info (gymnasium's determinism check): see last_result.
        self.last_info = info
        self.last_result = result
        return self.observe(), float(reward), terminated, truncated, info

    def observe(self) -> np.ndarray:
        """The observation of the perceived scene in this env's encoding."""
        if self.observation_kind == 'tokens':
            return tokens.scene_token_observation(self.task, self.scene, self.target)
        return self.scene.observation()

    def render(self):
        """A text summary of the true scene (ansi) or the camera image (rgb_array)."""
        if self.render_mode == 'rgb_array':
            return self.backend.render_rgb()
        if self.render_mode == 'ansi' and self.true_scene is not None:
            return scene_text(self.true_scene, self.steps)
        return None

    def close(self):
        """Release the backend (simulator clients, connections)."""
        self.backend.close()

    # -- masks, state ---------------------------------------------------------------------
    def state_arrays(self) -> dict:
        """Copies of the perceived scene and the episode's target as the raw arrays of
        ``algos.hindsight.STATE_KEYS`` (one env: no leading axis), the ones the
        observation is computed from. The batched env's ``state_arrays`` stacks the same
        per sub-env; `vector.SeededVectorEnv` stacks these."""
        scene = self.scene
        if scene is None or self.target is None:
            raise RuntimeError('state_arrays() before reset()')
        return {'pos': np.array(scene.positions, dtype=np.float64),
                'quat': np.array(scene.quaternions, dtype=np.float64),
                'ee': np.array(scene.ee_position, dtype=np.float64),
                'eeq': np.array(scene.ee_quaternion, dtype=np.float64),
                'closed': bool(scene.gripper_closed),
                'held': -1 if scene.held is None else int(scene.held),
                'target': np.array(self.target.poses, dtype=np.float64)}

    def action_mask(self) -> np.ndarray:
        """bool (4, N) of the current (perceived) scene."""
        own = getattr(self.backend, 'action_mask', None)  # a cached table (abstract)
        return own() if own is not None else markov.action_mask(self.scene)

    def get_state(self) -> dict:
        """Everything needed to resume exactly, as plain python types (lists, floats,
        ints, str, bool, None, dicts), safe for ``torch.load(weights_only=True)``.
        Only a backend whose whole state is its scene (abstract) can be resumed."""
        self._check_resumable()
        return {
            'task': self.task.name,
            'reward': self.reward_kind,
            'steps': int(self.steps),
            'scene': None if self.scene is None else self.scene.to_dict(),
            'target_ids': None if self.target is None else list(self.target.member_ids),
            'target': None if self.target is None else self.target.poses.tolist(),
            'np_random': json_state(self.np_random.bit_generator.state),
        }

    def set_state(self, state: dict) -> None:
        """Restore :meth:`get_state` output (same task and reward)."""
        self._check_resumable()
        if state['task'] != self.task.name or state['reward'] != self.reward_kind:
            raise ValueError(f'state of {state["task"]}/{state["reward"]} does not fit this '
                             f'env ({self.task.name}/{self.reward_kind})')
        rng_state = state['np_random']
        bitgen = getattr(np.random, rng_state['bit_generator'])()
        bitgen.state = rng_state
        self._np_random = np.random.Generator(bitgen)
        self.steps = int(state['steps'])
        if state['scene'] is None:
            self.backend.scene = None
        else:
            self.backend.reset(Scene.from_dict(state['scene']))
        if state['target'] is None:
            self.target = self.reward_fn = None
        else:
            self.target = TargetConfiguration(tuple(state['target_ids']),
                                              np.array(state['target'], dtype=np.float64))
            self.reward_fn = make_reward_fn(self.reward_kind, self.task, self.target)

    def _check_resumable(self) -> None:
        if self.backend.name != 'abstract':
            raise NotImplementedError(f'get_state/set_state need the abstract backend; the '
                                      f'{self.backend.name} backend has a world besides its '
                                      'scene')
