"""A `ocm_core.backend.SkillBackend` over ROS: the skills of a running skill server.

`RosBackend` turns the protocol's calls into the graph's interfaces, through an
`ocm_ros.client.SkillClient`: ``reset`` is a ResetWorld call with the episode seed,
``execute`` an ExecuteSkill goal; the scene is the one the skill server reports in each
answer, put into the task's object order. With it, `ocm_learner.envs.ManipulationEnv`
drives the node graph with the same step loop as the abstract and physics backends.
"""
from __future__ import annotations

import numpy as np

from ocm_core.backend import CancelFlag, FeedbackFn, scene_in_task_order, SkillResult
from ocm_core.limits import clip_text
from ocm_core.markov import Outcome
from ocm_core.scene import Scene
from ocm_core.task import load_task

#: Largest difference (m) between the scene the caller sampled and the one the skill
#: server reports after placing it from the same seed (same sampler; the physics reads
#: the poses back within 0.1 mm).
SAME_SCENE_TOLERANCE_M = 1e-3


class RosBackend:
    """Skills executed by the skill server of a node graph.

    Args:
        task: the task the skill server runs (a..d, a path or a Task).
        skills: an `ocm_ros.client.SkillClient` of a live session.
    """

    name = 'ros'

    def __init__(self, task, skills) -> None:
        self.task = load_task(task)
        self.skills = skills
        self.scene: Scene | None = None
        self.scene_msg = None  # the SceneState of ``scene``, as the skill server sent it
        self.initial_scene: Scene | None = None  # the episode's sampled first scene
        self.reset_msg = None  # the SceneState of the last reset (world id, episode)

    @property
    def true_scene(self) -> Scene | None:
        """The skill server's scene (the graph has no other ground truth)."""
        return self.scene

    def _take(self, scene_msg) -> Scene:
        from ocm_ros.msg_conversions import msg_to_scene

        self.scene_msg = scene_msg
        self.scene = scene_in_task_order(self.task, msg_to_scene(scene_msg))
        return self.scene

    def reset(self, initial_scene: Scene, seed: int | None = None) -> Scene:
        """ResetWorld with ``seed`` (None: the server's previous seed + 1). The server
        samples the placement itself; RuntimeError when it differs from
        ``initial_scene`` (another task or sampler on the server)."""
        reply = self.skills.reset_world(seed=-1 if seed is None else int(seed))
        if not reply.success:
            raise RuntimeError(f'reset_world failed: {reply.error_msg}')
        self.initial_scene = initial_scene.copy()
        self.reset_msg = reply.scene
        scene = self._take(reply.scene)
        offset = float(np.max(np.abs(scene.positions - initial_scene.positions)))
        if seed is not None and offset > SAME_SCENE_TOLERANCE_M:
            raise RuntimeError(f'the skill server placed another scene for seed {seed} '
                               f'(objects up to {offset:.3g} m away from the sampled ones)')
        return scene

    def execute(self, skill: str, object_id: str | None, time_budget: float | None = None,
                cancel: CancelFlag | None = None,
                feedback: FeedbackFn | None = None) -> SkillResult:
        """One ExecuteSkill goal; the server checks the request and the preconditions."""
        if cancel is not None and cancel.is_set:
            return SkillResult(skill, object_id, Outcome.CANCELED, 'canceled before it started',
                               0.0)
        relay = None
        if feedback is not None:
            def relay(msg):  # an ExecuteSkill.Feedback
                feedback(msg.phase, msg.progress)
        result = self.skills.execute(skill, object_id or '', float(time_budget or 0.0),
                                     feedback=relay)
        self._take(result.scene)
        try:
            outcome = Outcome(int(result.error_code))
        except ValueError:
            return SkillResult(skill, object_id, Outcome.INTERNAL_ERROR,
                               f'unknown error code {clip_text(result.error_code)} from the '
                               f'skill server: {result.error_msg}', float(result.duration_s))
        return SkillResult(skill, object_id, outcome, result.error_msg,
                           float(result.duration_s))

    def initial_scene_msg(self):
        """The episode's sampled initial scene as a SceneState of the server's episode
        (its world id and reset counter), e.g. for the reward node's SetTask."""
        from ocm_ros.msg_conversions import scene_to_msg

        return scene_to_msg(self.initial_scene, frame_id=self.reset_msg.header.frame_id,
                            episode=self.reset_msg.episode,
                            world_id=self.reset_msg.world_id)

    def close(self) -> None:
        """The session and the graph belong to the caller."""
