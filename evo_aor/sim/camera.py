"""A pinhole camera model in the OpenCV convention: what a policy knows about its camera.

Images are top-down (row 0 is the top of the picture), depth is metric z-depth along the optical
axis, and `T_cam_to_world` maps OpenCV camera axes (x right, y down, z forward) to the world.
This module is pure numpy so it can live in the sandboxed policy process.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Camera:
    """Intrinsics, extrinsics and image size of one fixed camera."""

    name: str
    K: np.ndarray  # 3x3 intrinsics: f, cx = W/2, cy = H/2
    T_cam_to_world: np.ndarray  # 4x4, OpenCV camera axes
    width: int
    height: int

    def backproject(self, rows, cols, depth_m) -> np.ndarray:
        """World points (N, 3) of pixels (rows, cols) of a top-down image at metric z-depth."""
        rows = np.asarray(rows, dtype=float).reshape(-1)
        cols = np.asarray(cols, dtype=float).reshape(-1)
        z = np.asarray(depth_m, dtype=float).reshape(-1)
        fx, fy = self.K[0, 0], self.K[1, 1]
        cx, cy = self.K[0, 2], self.K[1, 2]
        # +0.5: a pixel's centre, not its corner, is where the ray goes through.
        x = (cols + 0.5 - cx) * z / fx
        y = (rows + 0.5 - cy) * z / fy
        points_cam = np.stack([x, y, z, np.ones_like(z)], axis=0)
        return (self.T_cam_to_world @ points_cam)[:3].T

    def project(self, points_world) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rows, cols, depth_m) of world points (N, 3); the inverse of `backproject`."""
        points = np.asarray(points_world, dtype=float).reshape(-1, 3)
        homogeneous = np.hstack([points, np.ones((len(points), 1))])
        cam = (np.linalg.inv(self.T_cam_to_world) @ homogeneous.T)[:3]
        z = cam[2]
        cols = cam[0] * self.K[0, 0] / z + self.K[0, 2] - 0.5
        rows = cam[1] * self.K[1, 1] / z + self.K[1, 2] - 0.5
        return rows, cols, z

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "K": self.K.tolist(),
            "T_cam_to_world": self.T_cam_to_world.tolist(),
            "width": self.width,
            "height": self.height,
        }

    @classmethod
    def from_dict(cls, data: dict) -> Camera:
        return cls(
            name=str(data["name"]),
            K=np.asarray(data["K"], dtype=float),
            T_cam_to_world=np.asarray(data["T_cam_to_world"], dtype=float),
            width=int(data["width"]),
            height=int(data["height"]),
        )
