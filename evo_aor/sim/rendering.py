"""Fast offscreen RGB-D rendering of fixed cameras, straight through MuJoCo.

One pass gives RGB and depth together; reflections are off and `offsamples` is 0, which together
roughly halve llvmpipe's render time with no visible change (see shared/facts/robosuite.md).
The renderer owns its GL context, so robosuite's own offscreen renderer is never created.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from evo_aor.sim.camera import Camera


@dataclass(frozen=True)
class FreeView:
    """A free camera aimed at a point: MuJoCo's lookat, distance, azimuth and elevation (degrees)."""

    name: str
    lookat: tuple[float, float, float]
    distance: float = 0.75
    azimuth: float = 90.0
    elevation: float = -12.0


class FrameRenderer:
    """Renders top-down RGB and metric depth from named cameras of one MuJoCo model."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, width: int, height: int):
        self.model, self.data = model, data
        self.width, self.height = width, height
        # Fixed when the MjrContext is created, so it must be set before.
        model.vis.quality.offsamples = 0
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        self._gl = mujoco.GLContext(width, height)
        self._gl.make_current()
        self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._scene = mujoco.MjvScene(model, maxgeom=10000)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self._option = mujoco.MjvOption()
        self._perturb = mujoco.MjvPerturb()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._viewport = mujoco.MjrRect(0, 0, width, height)
        extent = model.stat.extent
        self._near = model.vis.map.znear * extent
        self._far = model.vis.map.zfar * extent
        self.render_count = 0

    def render(self, camera_name: str) -> tuple[np.ndarray, np.ndarray]:
        """(rgb uint8 HxWx3, depth float32 HxW in metres) of a fixed camera, both top-down."""
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = self.model.camera(camera_name).id
        return self._render_current()

    def render_view(self, view: FreeView) -> tuple[np.ndarray, np.ndarray]:
        """Like `render`, from a free camera (diagnostic views that are not in the model)."""
        self._aim(view)
        return self._render_current()

    def view_camera(self, view: FreeView) -> Camera:
        """The pinhole model of a free view, read from the scene MuJoCo builds for it."""
        self._aim(view)
        self._update_scene()
        eyes = self._scene.camera  # a stereo pair; a mono render looks from between the two
        forward, up = np.array(eyes[0].forward), np.array(eyes[0].up)
        T = np.eye(4)
        T[:3, :3] = np.column_stack([np.cross(forward, up), -up, forward])
        T[:3, 3] = (np.array(eyes[0].pos) + np.array(eyes[1].pos)) / 2
        return Camera(view.name, self._intrinsics(self.model.vis.global_.fovy), T, self.width, self.height)

    def _aim(self, view: FreeView) -> None:
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._camera.lookat[:] = view.lookat
        self._camera.distance = view.distance
        self._camera.azimuth = view.azimuth
        self._camera.elevation = view.elevation

    def _update_scene(self) -> None:
        mujoco.mjv_updateScene(
            self.model, self.data, self._option, self._perturb, self._camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )

    def _render_current(self) -> tuple[np.ndarray, np.ndarray]:
        self._gl.make_current()
        self._update_scene()
        mujoco.mjr_render(self._viewport, self._scene, self._context)
        rgb = np.empty((self.height, self.width, 3), dtype=np.uint8)
        depth_buffer = np.empty((self.height, self.width), dtype=np.float32)
        mujoco.mjr_readPixels(rgb, depth_buffer, self._viewport, self._context)
        self.render_count += 1
        # OpenGL rows run bottom-up; policies get the OpenCV (top-down) convention.
        depth_m = self._near / (1.0 - depth_buffer * (1.0 - self._near / self._far))
        return np.ascontiguousarray(rgb[::-1]), np.ascontiguousarray(depth_m[::-1], dtype=np.float32)

    def camera(self, camera_name: str) -> Camera:
        """The pinhole model of a fixed camera at its current pose."""
        camera_id = self.model.camera(camera_name).id
        K = self._intrinsics(self.model.cam_fovy[camera_id])
        T = np.eye(4)
        # MuJoCo cameras look down -z with y up; OpenCV looks down +z with y down.
        T[:3, :3] = self.data.cam_xmat[camera_id].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = self.data.cam_xpos[camera_id]
        return Camera(camera_name, K, T, self.width, self.height)

    def _intrinsics(self, fovy_degrees: float) -> np.ndarray:
        focal = 0.5 * self.height / np.tan(np.deg2rad(fovy_degrees) / 2)
        return np.array([[focal, 0, self.width / 2], [0, focal, self.height / 2], [0, 0, 1.0]])

    def close(self) -> None:
        self._context.free()
        self._gl.free()
