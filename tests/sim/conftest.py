"""Fixtures of the simulation tests: one PyBullet world + skill executor per task."""

import numpy as np
import pytest
import torch

from ocm_core.task import load_task


@pytest.fixture(autouse=True, scope='session')
def _one_thread():
    torch.set_num_threads(1)


class Cell:
    """World, arm, executor and task bundled for the skill tests."""

    def __init__(self, task):
        from ocm_sim.world import World
        from ocm_skills.ik import IKSolver
        from ocm_skills.sim_arm import SimArm
        from ocm_skills.skills import SkillExecutor

        self.task = task
        self.world = World(task)
        self.arm = SimArm(self.world)
        self.ik = IKSolver()
        self.executor = SkillExecutor(self.arm, self.ik)

    def reset(self, seed=0, positions=None):
        """Sampled scene (seed), with optional {id: (x, y)} overrides on the table."""
        scene = self.task.sample_initial_scene(np.random.default_rng(seed))
        for oid, xy in (positions or {}).items():
            i = scene.index(oid)
            scene.positions[i, :2] = xy
        self.arm.step_hooks.clear()
        self.world.reset(scene=scene)
        return scene

    def scene(self):
        from ocm_perception.scene_builder import scene_from_world

        return scene_from_world(self.world, self.task)

    def run(self, skill, object_id=None, scene=None, **kwargs):
        return self.executor.execute(skill, object_id, scene or self.scene(), **kwargs)

    def pos(self, oid):
        return self.world.object_pose(oid)[0]

    def close(self):
        self.world.close()
        self.ik.close()


@pytest.fixture(scope='module')
def cell_b():
    c = Cell(load_task('b'))
    yield c
    c.close()


@pytest.fixture(scope='module')
def cell_c():
    c = Cell(load_task('c'))
    yield c
    c.close()


@pytest.fixture(scope='session')
def make_cell():
    """The `Cell` class, for tests that need a world of a modified task."""
    return Cell
