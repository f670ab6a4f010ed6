"""Task objects as PyBullet bodies: cubes, cylinders and cubes with a square through hole.

`ObjectGeometry` is the simulator's view of a task `ObjectSpec` (one source of truth: the
task files of `ocm_core`); `create_body` builds the rigid body. A holed cube is a compound
of four wall boxes around a square through hole, so a cylinder can really drop into it.
"""

from dataclasses import dataclass
import math

import numpy as np

# Mass density of the wooden blocks of the paper (kg/m^3): a 5 cm cube weighs ~0.08 kg.
WOOD_DENSITY = 650.0
LATERAL_FRICTION = 0.7
SPINNING_FRICTION = 0.001
ROLLING_FRICTION = 0.0001


@dataclass(frozen=True)
class ObjectGeometry:
    """Shape of one object in its own frame (origin at the centre, z up), metres.

    `size` is the edge (cube, holed_cube: outer edge) or the diameter (cylinder); `height` is
    along z; `hole` is the square hole's edge (holed_cube only).
    """

    object_id: str
    shape: str
    size: float
    height: float
    hole: float = 0.0
    rgba: tuple = (0.7, 0.7, 0.7, 1.0)
    mass: float | None = None

    @property
    def half_height(self) -> float:
        """Half the height: the centre-to-top distance of an upright object."""
        return 0.5 * self.height

    @property
    def footprint_radius(self) -> float:
        """Radius of the circle enclosing the footprint (for overlap checks)."""
        if self.shape == 'cylinder':
            return 0.5 * self.size
        return 0.5 * self.size * math.sqrt(2.0)

    @property
    def volume(self) -> float:
        """Solid volume (m^3)."""
        if self.shape == 'cylinder':
            return math.pi * (0.5 * self.size) ** 2 * self.height
        if self.shape == 'holed_cube':
            return (self.size ** 2 - self.hole ** 2) * self.height
        return self.size ** 2 * self.height

    @property
    def body_mass(self) -> float:
        """Mass used in physics (explicit `mass` or wood density times volume)."""
        return float(self.mass) if self.mass is not None else WOOD_DENSITY * self.volume

    def top_face_contains(self, local_xy: np.ndarray, margin: float = 0.0) -> bool:
        """True when a point (object frame xy) lies on the solid top face, `margin` inside."""
        x, y = float(local_xy[0]), float(local_xy[1])
        half = 0.5 * self.size - margin
        if self.shape == 'cylinder':
            return math.hypot(x, y) <= half
        if abs(x) > half or abs(y) > half:
            return False
        if self.shape == 'holed_cube':
            inner = 0.5 * self.hole + margin
            return not (abs(x) < inner and abs(y) < inner)
        return True


def geometry_from_spec(spec) -> ObjectGeometry:
    """Translate an `ocm_core.task.ObjectSpec` (edge, radius, cylinder_height, hole_side,
    rgba, mass) into an `ObjectGeometry`."""
    if spec.shape == 'cylinder':
        size, height = 2.0 * float(spec.radius), float(spec.cylinder_height)
    else:
        size, height = float(spec.edge), float(spec.edge)
    hole = float(spec.hole_side) if spec.shape == 'holed_cube' else 0.0
    rgba = tuple(float(c) for c in spec.rgba)
    return ObjectGeometry(object_id=str(spec.id), shape=str(spec.shape), size=size,
                          height=height, hole=hole, rgba=rgba, mass=float(spec.mass))


def create_body(pb, client_id: int, geom: ObjectGeometry, position, quaternion_xyzw) -> int:
    """Create the rigid body of `geom`; returns the PyBullet body id."""
    kw = {'physicsClientId': client_id}
    if geom.shape == 'cube':
        half = [0.5 * geom.size, 0.5 * geom.size, 0.5 * geom.height]
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, **kw)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=geom.rgba, **kw)
    elif geom.shape == 'cylinder':
        r = 0.5 * geom.size
        col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=r, height=geom.height, **kw)
        vis = pb.createVisualShape(pb.GEOM_CYLINDER, radius=r, length=geom.height,
                                   rgbaColor=geom.rgba, **kw)
    elif geom.shape == 'holed_cube':
        s, a, hh = geom.size, geom.hole, 0.5 * geom.height
        w = 0.25 * (s - a)  # half thickness of a wall
        c = 0.5 * a + w  # wall centre distance from the hole axis
        halves = [[0.5 * s, w, hh], [0.5 * s, w, hh], [w, 0.5 * a, hh], [w, 0.5 * a, hh]]
        centres = [[0, c, 0], [0, -c, 0], [c, 0, 0], [-c, 0, 0]]
        n = len(halves)
        col = pb.createCollisionShapeArray([pb.GEOM_BOX] * n, halfExtents=halves,
                                           collisionFramePositions=centres, **kw)
        vis = pb.createVisualShapeArray([pb.GEOM_BOX] * n, halfExtents=halves,
                                        visualFramePositions=centres,
                                        rgbaColors=[geom.rgba] * n, **kw)
    else:
        raise ValueError(f'unknown shape {geom.shape!r} of {geom.object_id!r}')
    body = pb.createMultiBody(baseMass=geom.body_mass, baseCollisionShapeIndex=col,
                              baseVisualShapeIndex=vis, basePosition=list(position),
                              baseOrientation=list(quaternion_xyzw), **kw)
    pb.changeDynamics(body, -1, lateralFriction=LATERAL_FRICTION,
                      spinningFriction=SPINNING_FRICTION, rollingFriction=ROLLING_FRICTION,
                      restitution=0.0, **kw)
    return body
