"""The reach rule (`cell.reachable`) against the UR5's inverse kinematics: whatever the
abstract model calls reachable, the arm reaches with the tool pointing down."""

import numpy as np
import pytest

from ocm_core import cell


@pytest.fixture(scope='module')
def ik():
    from ocm_skills.ik import IKSolver

    solver = IKSolver()
    yield solver
    solver.close()


def _reaches(ik, point) -> bool:
    return ik.solve(np.asarray(point, dtype=float), np.array(cell.EE_DOWN_QUATERNION),
                    None).success


def test_the_arm_reaches_the_whole_boundary_of_the_reach_rule(ik):
    """On the ceiling z = reach_ceiling(r) and the lowest hover pose, at every radius
    and around the base: the IK finds a solution (tool down, within 1 mm)."""
    failures = []
    for radius in np.linspace(cell.REACH_RADIUS_MIN + 1e-6, cell.REACH_RADIUS_MAX - 1e-6, 11):
        for angle in (-1.2, -0.6, 0.0, 0.6, 1.2):
            for z in (cell.HOVER_HEIGHT, float(cell.reach_ceiling(radius))):
                point = (radius * np.cos(angle), radius * np.sin(angle), z)
                assert cell.reachable(point)
                if not _reaches(ik, point):
                    failures.append(np.round(point, 3).tolist())
    assert not failures, failures


def test_what_the_old_box_called_reachable_at_full_stretch_is_not(ik):
    """The old rule (r <= 0.75, z <= 0.60) accepted these; the arm cannot get there."""
    for point in ((0.75, 0.0, 0.45), (0.70, 0.0, 0.60), (0.65, 0.3, 0.55)):
        assert not _reaches(ik, point), point
        assert not cell.reachable(point), point
