"""The physics environment: the abstract env's interface over the PyBullet cell and skills.

Same observation space (`Scene.observation`), action space (MultiDiscrete([4, N])),
initial scenes (`Task.sample_initial_scene(self.np_random)`), target instantiation, reward
and termination (`ocm_core.markov.step_result`) and info keys as
`ocm_learner.envs.AbstractManipulationEnv`, so a policy trained there runs here unchanged.
The difference: actions are executed by `SkillExecutor` on the simulated UR5, and the
next scene is read from the physics (ground-truth poses, optionally with Gaussian pose
noise standing in for the camera).

Reward and success are computed on the true (noise-free) scene; the observation and the
scene the skills act on are the perceived (noisy) one.
"""


import gymnasium as gym
from gymnasium import spaces
import numpy as np

from ocm_core import markov
from ocm_core.reward import make_reward_fn
from ocm_learner.envs.abstract_env import env_task, observation_space, scene_text
from ocm_perception.scene_builder import SceneBuilder
from ocm_sim.world import World
from ocm_skills.ik import IKSolver
from ocm_skills.sim_arm import SimArm
from ocm_skills.skills import SkillConfig, SkillExecutor

# Offset between the episode seed and the pose-noise generator's seed: the noise has its
# own stream and never consumes `np_random` (same initial scenes as the abstract env).
_NOISE_SEED_OFFSET = 7_919


class PhysicsManipulationEnv(gym.Env):
    """The paper's Markov model executed in physics.

    Parameters
    ----------
    task : Task | str
    reward : 'ocm' | 'linear'
    max_steps : int | None
        Override of the task's max_steps.
    pose_noise_std : float
        Std (m) of Gaussian noise on observed object positions (0: ground truth).
    yaw_noise_std : float
        Std (rad) of Gaussian noise on observed object yaw.
    skill_config : SkillConfig | None
    time_budget : float | None
        Robot seconds per skill before TIMEOUT (default SkillConfig.time_budget).
    render_mode : None | 'rgb_array' | 'ansi'
    camera_scale : float
        Resolution factor of the Kinect2 colour image for ``render()`` (1.0 = 1920x1080).

    """

    metadata = {'render_modes': ['rgb_array', 'ansi'], 'render_fps': 1}

    def __init__(self, task='a', reward='ocm', max_steps=None, pose_noise_std: float = 0.0,
                 yaw_noise_std: float = 0.0, skill_config: SkillConfig | None = None,
                 time_budget: float | None = None, render_mode=None,
                 camera_scale: float = 0.25):
        super().__init__()
        task = env_task(task, reward, max_steps, render_mode, self.metadata['render_modes'])
        self.task = task
        self.reward_kind = reward
        self.render_mode = render_mode
        self.camera_scale = float(camera_scale)
        self.n_objects = task.n_objects
        self.observation_space = observation_space(self.n_objects)
        self.action_space = spaces.MultiDiscrete([len(markov.SKILLS), self.n_objects])
        self.world = World(task)
        self.arm = SimArm(self.world)
        self.ik = IKSolver()
        self.executor = SkillExecutor(self.arm, self.ik, skill_config)
        self.time_budget = time_budget
        self.perception = SceneBuilder(task, position_noise_std=pose_noise_std,
                                       yaw_noise_std=yaw_noise_std)
        self.scene = None  # perceived scene (observation, what the skills act on)
        self.true_scene = None
        self.target = None
        self.reward_fn = None
        self.steps = 0
        self.last_info = {}
        self.last_result = None

    # --- scenes ---------------------------------------------------------------------------
    def _true_scene(self):
        w = self.world
        return SceneBuilder(self.task).build(w.object_poses(), w.tcp_pose(),
                                             w.gripper.vacuum, w.held_object_id)

    def _perceive(self):
        w = self.world
        return self.perception.build(w.object_poses(), w.tcp_pose(), w.gripper.vacuum,
                                     w.held_object_id)

    # --- gymnasium API --------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        """New episode; ``options={'scene': Scene}`` starts from a given scene."""
        super().reset(seed=seed)
        if seed is not None:
            self.perception.seed(int(seed) + _NOISE_SEED_OFFSET)
        if options and options.get('scene') is not None:
            initial = options['scene'].copy().validate()
        else:
            initial = self.task.sample_initial_scene(self.np_random)
        self.world.reset(scene=initial)
        # The OTC comes from the sampled scene, exactly as in the abstract env.
        self.target = self.task.instantiate_target(initial)
        self.reward_fn = make_reward_fn(self.reward_kind, self.task, self.target)
        self.steps = 0
        self.true_scene = self._true_scene()
        self.scene = self._perceive()
        info = {'action_mask': markov.action_mask(self.scene), 'success': False,
                'is_success': False}
        self.last_info = info
        self.last_result = None
        return self.scene.observation(), info

    def step(self, action):
        """Execute (skill, object) on the simulated robot; same returns as the abstract env."""
        if self.scene is None:
            raise RuntimeError('call reset() before step()')
        skill, obj = self._decode(action)
        outcome = markov.check_preconditions(self.scene, skill, obj)
        result = None
        if outcome == markov.Outcome.SUCCESS:
            oid = None if skill == markov.ARM_INIT else self.scene.object_ids[obj]
            result = self.executor.execute(markov.SKILLS[skill], oid, self.scene,
                                           time_budget=self.time_budget)
            outcome = result.outcome
        self.steps += 1
        self.true_scene = self._true_scene()
        self.scene = self._perceive()
        reward, terminated, truncated, info = markov.step_result(
            self.task, self.reward_fn, self.true_scene, outcome, self.steps)
        info['action_mask'] = markov.action_mask(self.scene)
        info['skill'] = markov.SKILLS[skill] if 0 <= skill < len(markov.SKILLS) else None
        info['object'] = int(obj)
        info['message'] = '' if result is None else result.message
        info['sim_time'] = 0.0 if result is None else float(result.duration)
        # Wall time stays out of info (gymnasium's determinism check): see last_result.
        self.last_info = info
        self.last_result = result
        return self.scene.observation(), float(reward), terminated, truncated, info

    @staticmethod
    def _decode(action):
        a = np.asarray(action).reshape(-1)
        if a.shape != (2,):
            raise ValueError(f'action must be (skill, object), got {action!r}')
        return int(a[0]), int(a[1])

    def action_mask(self) -> np.ndarray:
        """bool (4, N) of the current (perceived) scene."""
        return markov.action_mask(self.scene)

    def render(self):
        """Kinect2 colour image (rgb_array) or a text summary (ansi)."""
        if self.render_mode == 'rgb_array':
            from ocm_sim.camera import overhead_kinect

            return overhead_kinect(self.camera_scale).render(self.world.client).rgb
        if self.render_mode == 'ansi' and self.true_scene is not None:
            return scene_text(self.true_scene, self.steps)
        return None

    def close(self):
        """Release both PyBullet clients."""
        self.world.close()
        self.ik.close()
