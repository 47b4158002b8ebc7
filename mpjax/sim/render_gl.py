"""OpenGL rendering with ``mujoco.Renderer``: overview pictures and a GL twin of the ray
camera (RGB and segmentation) used to check it.

Headless backends: ``egl`` (Mesa or NVIDIA) or ``osmesa`` (apt ``libosmesa6``). MuJoCo
binds its GL backend when ``mujoco`` is first imported (from ``MUJOCO_GL``); if that
happened before this module could set it, :func:`use_backend` re-binds the context
class that ``mujoco.Renderer`` uses. Shadows and reflections are off (slow in software
GL and absent from the ray camera).
"""

from __future__ import annotations

import os

import mujoco
import numpy as np

from mpjax.errors import require
from mpjax.sim import camera as ray_camera
from mpjax.sim import quadruped as qd

_BACKEND: str | None = None


def use_backend(backend: str | None = None) -> str:
    """Bind ``mujoco.Renderer`` to a headless GL backend.

    Args:
        backend: ``"egl"``, ``"osmesa"`` or ``"glfw"``; default ``$MUJOCO_GL`` or egl.

    Returns:
        The backend name bound.
    """
    global _BACKEND
    backend = (backend or os.environ.get("MUJOCO_GL") or "egl").lower()
    require(
        backend in ("egl", "osmesa", "glfw"),
        f"render_gl: unknown GL backend {backend!r} (egl, osmesa or glfw)",
    )
    if _BACKEND == backend:
        return backend
    os.environ.setdefault("MUJOCO_GL", backend)
    if backend in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    # the GL context modules load OpenGL libraries (EGL, OSMesa, GLFW): imported only
    # for the backend asked for, after MUJOCO_GL / PYOPENGL_PLATFORM are set
    from mujoco.rendering.classic import gl_context

    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:
        from mujoco.glfw import GLContext
    gl_context.GLContext = GLContext
    _BACKEND = backend
    return backend


def gl_unavailable_reason(backend: str | None = None) -> str | None:
    """None if an offscreen GL context can be created, else the reason (one line)."""
    try:
        use_backend(backend)
        model = mujoco.MjModel.from_xml_string(
            '<mujoco><worldbody><geom type="sphere" size="1"/></worldbody></mujoco>'
        )
        renderer = mujoco.Renderer(model, 8, 8)
        renderer.render()
        renderer.close()
    except Exception as err:  # noqa: BLE001 -- any failure means "no GL here"
        return f"no OpenGL context ({type(err).__name__}: {str(err).splitlines()[0]})"
    return None


def _scene_option(show_robot: bool, show_glass: bool):
    option = mujoco.MjvOption()
    for g in range(len(option.geomgroup)):
        option.geomgroup[g] = 1
    option.geomgroup[qd.ROBOT_GEOM_GROUP] = int(show_robot)
    option.geomgroup[ray_camera.GLASS_GROUP] = int(show_glass)
    return option


class GLCamera:
    """An offscreen ``mujoco.Renderer`` bound to one model (reuse it across frames).

    Args:
        mj_model: MuJoCo model (its head-camera fovy may be overwritten, see
            :meth:`first_person`).
        width, height: image size (pixels); at most the MJCF offscreen buffer.
        backend: GL backend for :func:`use_backend`.
    """

    def __init__(self, mj_model, width: int = 320, height: int = 240, backend=None):
        use_backend(backend)
        require(
            width <= mj_model.vis.global_.offwidth
            and height <= mj_model.vis.global_.offheight,
            f"render_gl: {width}x{height} exceeds the offscreen buffer "
            f"{mj_model.vis.global_.offwidth}x{mj_model.vis.global_.offheight} "
            "(compose_world(offscreen_size=...))",
        )
        self.model = mj_model
        self.renderer = mujoco.Renderer(mj_model, height, width)
        self.width, self.height = width, height

    def close(self) -> None:
        """Free the GL context."""
        self.renderer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _update(self, mj_data, camera, show_robot, show_glass):
        self.renderer.update_scene(
            mj_data, camera=camera, scene_option=_scene_option(show_robot, show_glass)
        )
        scene = self.renderer.scene
        scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0

    def overview(self, mj_data, camera=None, *, show_robot=True, show_glass=True):
        """RGB uint8 [H, W, 3] from ``camera`` (name, id, ``MjvCamera`` or None)."""
        if camera is None:
            camera = overview_camera(self.model)
        self._update(mj_data, camera, show_robot, show_glass)
        return self.renderer.render().copy()

    def first_person(self, mj_data, cam_cfg=None, *, segmentation=False):
        """The robot's head-camera view rendered by GL, matching the ray camera.

        The robot's own geoms are hidden; glass is hidden for segmentation.

        Returns:
            RGB uint8 [H, W, 3], or with ``segmentation`` the geom id per pixel
            (int32 [H, W], -1 where no geom).
        """
        cam_cfg = ray_camera.CameraConfig() if cam_cfg is None else cam_cfg
        cam_id = mujoco.mj_name2id(
            self.model, mujoco.mjtObj.mjOBJ_CAMERA, cam_cfg.camera
        )
        require(cam_id >= 0, f"render_gl: no camera named {cam_cfg.camera!r}")
        self.model.cam_fovy[cam_id] = cam_cfg.fov_y_deg
        self._update(mj_data, cam_id, False, not segmentation)
        if not segmentation:
            return self.renderer.render().copy()
        self.renderer.enable_segmentation_rendering()
        try:
            seg = self.renderer.render().copy()
        finally:
            self.renderer.disable_segmentation_rendering()
        ids, types = seg[..., 0], seg[..., 1]
        return np.where(types == int(mujoco.mjtObj.mjOBJ_GEOM), ids, -1).astype(
            np.int32
        )


def overview_camera(mj_model, distance: float | None = None, elevation: float = -55.0):
    """A free ``MjvCamera`` looking at the model's centre from ``elevation`` deg."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = mj_model.stat.center
    cam.distance = distance if distance is not None else 1.5 * mj_model.stat.extent
    cam.elevation = elevation
    cam.azimuth = 90.0
    return cam
