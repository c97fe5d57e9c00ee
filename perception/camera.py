"""Pinhole camera geometry: intrinsics from fovy and resolution, extrinsics from a camera
pose, projection of world points to pixels and lifting of pixels to a horizontal plane.

Pixel convention (used everywhere in the project): continuous image coordinates (u, v) with
u to the right and v down; pixel (row i, col j) covers [j, j+1) x [i, i+1), its centre is
(j + 0.5, i + 0.5). Boxes in these coordinates: ``box_xyxy`` = (x1, y1, x2, y2), so a box that
covers columns 3..5 has x1 = 3, x2 = 6.

Camera frame: MuJoCo's (x right, y up, looking along -z). No MuJoCo import is needed here.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (square pixels, principal point at the image centre)."""

    focal_px: float
    width: int
    height: int

    @classmethod
    def from_fovy(cls, fovy_deg: float, width: int, height: int) -> "Intrinsics":
        """MuJoCo's model: the vertical field of view spans the image height."""
        if not 0 < fovy_deg < 180:
            raise ValueError(f"fovy_deg must be in (0, 180), got {fovy_deg}")
        return cls(focal_px=(height / 2) / math.tan(math.radians(fovy_deg) / 2), width=width, height=height)

    @property
    def cx(self) -> float:
        return self.width / 2

    @property
    def cy(self) -> float:
        return self.height / 2

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 K of the OpenCV convention (x right, y down, z forward)."""
        return np.array([[self.focal_px, 0, self.cx], [0, self.focal_px, self.cy], [0, 0, 1.0]])


@dataclass(frozen=True)
class CameraPose:
    """Extrinsics: camera position and rotation (columns = camera x, y, z axes in world)."""

    position: np.ndarray  # (3,)
    rotation: np.ndarray  # (3, 3) camera-to-world, MuJoCo camera axes

    def world_to_camera(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points, dtype=float) - self.position) @ self.rotation


def project(points_world: np.ndarray, pose: CameraPose, intr: Intrinsics) -> np.ndarray:
    """World points (..., 3) -> pixel coordinates (..., 2). Points behind the camera get NaN."""
    p = pose.world_to_camera(points_world)
    depth = -p[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intr.cx + intr.focal_px * p[..., 0] / depth
        v = intr.cy - intr.focal_px * p[..., 1] / depth
    uv = np.stack([u, v], axis=-1)
    uv[depth <= 0] = np.nan
    return uv


def pixel_rays_camera(uv: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """Directions (camera frame, not normalised, z = -1) through pixel coordinates (..., 2)."""
    uv = np.asarray(uv, dtype=float)
    x = (uv[..., 0] - intr.cx) / intr.focal_px
    y = -(uv[..., 1] - intr.cy) / intr.focal_px
    return np.stack([x, y, -np.ones_like(x)], axis=-1)


def pixel_rays_world(uv: np.ndarray, pose: CameraPose, intr: Intrinsics) -> np.ndarray:
    """Unit directions in world coordinates of the rays through pixel coordinates (..., 2)."""
    d = pixel_rays_camera(uv, intr) @ pose.rotation.T
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def pixel_centres(intr: Intrinsics) -> np.ndarray:
    """(H, W, 2) array of the (u, v) pixel centres, rows top to bottom."""
    v, u = np.meshgrid(np.arange(intr.height) + 0.5, np.arange(intr.width) + 0.5, indexing="ij")
    return np.stack([u, v], axis=-1)


def lift_to_plane(uv: np.ndarray, pose: CameraPose, intr: Intrinsics, plane_z: float) -> np.ndarray:
    """Intersect the camera rays through pixel coordinates (..., 2) with the plane z = plane_z.

    Returns world points (..., 3); NaN where the ray is parallel to or points away from the
    plane (paper Sec. 3: the ray through the box centre meets the table-parallel plane)."""
    d = pixel_rays_world(uv, pose, intr)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (plane_z - pose.position[2]) / d[..., 2]
    t = np.where(t > 0, t, np.nan)
    return pose.position + t[..., None] * d
