"""A simulated Kinect2 RGB-D camera over the table, rendered on demand (ER_TINY_RENDERER).

Intrinsics follow the Kinect v2 colour camera as calibrated by iai_kinect2 (`hd` stream):
1920 x 1080 px, fx = fy = 1081.37, principal point at the centre, i.e. ~84 x 53 deg field
of view; depth is rendered registered to the colour image (like kinect2_bridge's
`hd/image_depth_rect`), in metres. The Kinect's own depth sensor (512 x 424, ~70 x 60 deg)
is available as `KINECT2_DEPTH`. `scale` renders a downscaled image with the same field
of view (intrinsics scaled accordingly), for speed.
"""

from dataclasses import dataclass
import math

import numpy as np
import pybullet as pb


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics (pixels)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def fov_deg(self) -> tuple[float, float]:
        """Horizontal and vertical field of view (deg)."""
        return (math.degrees(2 * math.atan(self.width / (2 * self.fx))),
                math.degrees(2 * math.atan(self.height / (2 * self.fy))))

    def scaled(self, scale: float) -> 'Intrinsics':
        """Same field of view at `scale` times the resolution."""
        w, h = max(1, int(round(self.width * scale))), max(1, int(round(self.height * scale)))
        sx, sy = w / self.width, h / self.height
        return Intrinsics(w, h, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy)

    def matrix(self) -> np.ndarray:
        """3 x 3 camera matrix K."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])


KINECT2_COLOR = Intrinsics(1920, 1080, 1081.37, 1081.37, 959.5, 539.5)
KINECT2_DEPTH = Intrinsics(512, 424, 365.5, 365.5, 255.5, 211.5)


@dataclass
class RGBDImage:
    """One rendered frame: rgb (H, W, 3) uint8, depth (H, W) float32 m, segmentation."""

    rgb: np.ndarray
    depth: np.ndarray
    segmentation: np.ndarray
    intrinsics: Intrinsics
    view_matrix: np.ndarray  # 4 x 4, world -> camera (OpenGL convention)


class Kinect2Camera:
    """Pinhole RGB-D camera looking at `target` from `eye` (world frame, metres)."""

    def __init__(self, eye=(0.6, 0.0, 1.0), target=(0.6, 0.0, 0.0), up=(1.0, 0.0, 0.0),
                 intrinsics: Intrinsics = KINECT2_COLOR, scale: float = 1.0,
                 near: float = 0.1, far: float = 4.5):
        self.eye = tuple(float(v) for v in eye)
        self.target = tuple(float(v) for v in target)
        self.up = tuple(float(v) for v in up)
        self.intrinsics = intrinsics.scaled(scale) if scale != 1.0 else intrinsics
        self.near, self.far = float(near), float(far)

    def _matrices(self):
        k = self.intrinsics
        view = pb.computeViewMatrix(self.eye, self.target, self.up)
        fov_v = k.fov_deg[1]
        proj = pb.computeProjectionMatrixFOV(fov_v, k.width / k.height, self.near, self.far)
        return view, proj

    def render(self, client_id: int, *, shadows: bool = True) -> RGBDImage:
        """Render colour, metric depth and segmentation with the tiny (CPU) renderer."""
        k = self.intrinsics
        view, proj = self._matrices()
        _, _, rgba, zbuf, seg = pb.getCameraImage(
            k.width, k.height, view, proj, shadow=int(shadows),
            lightDirection=[0.4, -0.3, 1.0], renderer=pb.ER_TINY_RENDERER,
            physicsClientId=client_id)
        rgba = np.reshape(np.asarray(rgba, dtype=np.uint8), (k.height, k.width, 4))
        zbuf = np.reshape(np.asarray(zbuf, dtype=np.float32), (k.height, k.width))
        # OpenGL depth buffer -> metric depth along the optical axis.
        depth = self.far * self.near / (self.far - (self.far - self.near) * zbuf)
        seg = np.reshape(np.asarray(seg), (k.height, k.width))
        return RGBDImage(rgba[..., :3].copy(), depth.astype(np.float32), seg, k,
                         np.asarray(view, dtype=float).reshape(4, 4).T)


def overhead_kinect(scale: float = 1.0) -> Kinect2Camera:
    """The cell's Kinect2: 1 m above the table, looking straight down at the objects.

    The arm at home (`cell.HOME_EE_POSITION`) stays outside its field of view.
    """
    from ocm_sim.world import KINECT_MOUNT_POSITION

    eye = KINECT_MOUNT_POSITION
    return Kinect2Camera(eye=eye, target=(eye[0], eye[1], 0.0), up=(1.0, 0.0, 0.0),
                         scale=scale)


def overview_camera(scale: float = 0.5) -> Kinect2Camera:
    """An oblique viewpoint showing the whole cell (documentation images)."""
    return Kinect2Camera(eye=(1.5, -1.1, 1.1), target=(0.38, 0.0, 0.3), up=(0, 0, 1),
                         scale=scale)
