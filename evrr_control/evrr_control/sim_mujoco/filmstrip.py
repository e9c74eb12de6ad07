"""The jump as a filmstrip: the platform's MJCF posed at each frame, rendered offscreen.

MuJoCo renders without a display through OSMesa (MUJOCO_GL=osmesa, Debian's libosmesa6):
set here before mujoco is first imported, since MuJoCo picks its GL backend at import.
One fixed orthographic side camera for every frame, framed on the highest torso of the strip
and the deepest crouch's knee, so heights compare across frames; a ruler with ticks every
10 cm (longer every 50 cm) stands beside the track and a line marks the torso's height at the
crouch. Each frame is labelled (name, time from the burst start, the controller's phase, q2
and the torso and foot heights) by Pillow.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..platform_params import Platform
from .errors import INSTALL_HINT

GL_BACKEND = "osmesa"
RENDER_HINT = f"{INSTALL_HINT}; apt-get install libosmesa6 (software OpenGL, MUJOCO_GL=osmesa)"
FRAME_W, FRAME_H = 300, 440  # pixels of one rendered frame
LABEL_H, TITLE_H, GAP = 78, 30, 6
BACKGROUND = (255, 255, 255)
TICK = 0.1  # m between ruler ticks
RULER_X = -0.12  # m: the ruler stands behind the track (the knee bends towards +x)


class RendererUnavailableError(RuntimeError):
    """mujoco or its offscreen GL (OSMesa) is missing; the message says how to install."""


def frame_box(i: int) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) of frame i's rendered image in the strip (labels excluded)."""
    x0 = GAP + i * (FRAME_W + GAP)
    y0 = TITLE_H + LABEL_H
    return x0, y0, x0 + FRAME_W, y0 + FRAME_H


def _import_for_rendering() -> Any:
    os.environ.setdefault("MUJOCO_GL", GL_BACKEND)
    try:
        import mujoco
        from mujoco.rendering.classic import gl_context
    except ImportError as exc:
        raise RendererUnavailableError(
            f"the filmstrip needs the mujoco package ({exc}): {RENDER_HINT}") from None
    chosen = getattr(gl_context, "_MUJOCO_GL", None)
    if chosen is not None and chosen != os.environ["MUJOCO_GL"].lower().strip():
        raise RendererUnavailableError(
            f"mujoco was imported with MUJOCO_GL={chosen!r} before the filmstrip asked for "
            f"{os.environ['MUJOCO_GL']!r} (the GL backend is chosen at import): set "
            f"MUJOCO_GL={GL_BACKEND} in the environment")
    return mujoco


def _renderer(mujoco: Any, model: Any) -> Any:
    try:
        return mujoco.Renderer(model, FRAME_H, FRAME_W)
    except Exception as exc:  # a missing libOSMesa shows as any of several GL errors
        raise RendererUnavailableError(
            f"MuJoCo cannot render offscreen (MUJOCO_GL={os.environ.get('MUJOCO_GL')}: "
            f"{type(exc).__name__}: {exc}); install: {RENDER_HINT}") from None


def _camera(mujoco: Any, model: Any, frames: Sequence[Any], leg: Any) -> Any:
    """Orthographic, from the side (-y, looking along +y), level with a slight downward
    tilt so the ground shows; the vertical extent covers the ground to the highest torso."""
    top = max(f.hip_height for f in frames) + 0.12  # the torso box and a margin
    knee_x = max(float(leg.l1 * math.sin(-0.5 * f.q2)) for f in frames)
    extent = max(top + 0.08, (knee_x - RULER_X + 0.2) * FRAME_H / FRAME_W)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.orthographic = 1
    cam.lookat[:] = (0.5 * (RULER_X + knee_x), 0.0, 0.5 * top - 0.03)
    # MuJoCo's orthographic free camera spans distance * tan(fovy / 2) above and below the
    # look-at point (fovy in degrees), as the perspective view does there.
    half = math.tan(math.radians(float(model.vis.global_.fovy)) / 2)
    cam.distance, cam.azimuth, cam.elevation = 0.5 * extent / half, 90.0, -4.0
    return cam


def _add_box(mujoco: Any, scene: Any, half: Sequence[float], pos: Sequence[float],
             rgba: Sequence[float]) -> None:
    if scene.ngeom >= scene.maxgeom:
        return
    mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_BOX,
                        np.asarray(half, float), np.asarray(pos, float),
                        np.eye(3).flatten(), np.asarray(rgba, np.float32))
    scene.ngeom += 1


def _decorate(mujoco: Any, scene: Any, top: float, crouch_hip: float) -> None:
    """The ruler beside the track and the torso's crouch height, as scene-only geoms."""
    _add_box(mujoco, scene, (0.003, 0.003, 0.5 * top), (RULER_X, 0.05, 0.5 * top),
             (0.75, 0.75, 0.75, 1))
    for n in range(int(top / TICK) + 1):
        long = n % 5 == 0
        _add_box(mujoco, scene, (0.035 if long else 0.018, 0.003, 0.003),
                 (RULER_X, 0.05, n * TICK), (0.95, 0.95, 0.95, 1))
    _add_box(mujoco, scene, (0.6, 0.002, 0.002), (0.15, 0.06, crouch_hip), (0.3, 0.8, 1.0, 1))


def _pose(mujoco: Any, model: Any, data: Any, q2: float, foot: float) -> None:
    """The MJCF's joints for a knee angle and foot height: the rail carries the ankle, the
    ankle hinge is -q2/2 (hip over ankle), the knee hinge is q2 (platform_1dof.xml)."""
    names = ("rail", "ankle", "knee")
    for name, value in zip(names, (foot, -0.5 * q2, q2), strict=True):
        j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        data.qpos[model.jnt_qposadr[j]] = value
    mujoco.mj_kinematics(model, data)


def render_frames(platform: Platform, frames: Sequence[Any]) -> list[np.ndarray]:
    """One RGB image (FRAME_H x FRAME_W x 3, uint8) per frame (q2, hip_height, foot_height)."""
    mujoco = _import_for_rendering()
    from .mjcf import build_model

    model = build_model(platform.leg, platform.plant_params, timestep=2e-4)
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), FRAME_W)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), FRAME_H)
    # The floor is a plane: its size only draws it. Shallow, so the slight downward view
    # shows a ground strip, not a wall of floor behind the leg.
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    model.geom_size[floor][:2] = (1.0, 0.25)
    data = mujoco.MjData(model)
    cam = _camera(mujoco, model, frames, platform.leg)
    top = max(f.hip_height for f in frames) + 0.1
    renderer = _renderer(mujoco, model)
    try:
        images = []
        for f in frames:
            _pose(mujoco, model, data, f.q2, f.foot_height)
            renderer.update_scene(data, cam)
            _decorate(mujoco, renderer.scene, top, frames[0].hip_height)
            images.append(np.array(renderer.render(), dtype=np.uint8))
        return images
    finally:
        renderer.close()  # before interpreter exit: its __del__ then fails on a dead GL


def _font(size: int) -> Any:
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow without FreeType: the fixed bitmap font
        return ImageFont.load_default()


def compose(images: Sequence[np.ndarray], labels: Sequence[Sequence[str]], title: str,
            path: Path) -> Path:
    """The frames side by side (frame_box), each under its label lines, a title above."""
    from PIL import Image, ImageDraw

    n = len(images)
    strip = Image.new("RGB", (GAP + n * (FRAME_W + GAP), TITLE_H + LABEL_H + FRAME_H + GAP),
                      BACKGROUND)
    draw = ImageDraw.Draw(strip)
    draw.text((GAP, 6), title, fill=(0, 0, 0), font=_font(15))
    small, big = _font(13), _font(16)
    for i, (img, lines) in enumerate(zip(images, labels, strict=True)):
        x0, y0, _, _ = frame_box(i)
        strip.paste(Image.fromarray(img), (x0, y0))
        y = TITLE_H + 2
        for k, line in enumerate(lines):
            draw.text((x0 + 4, y), line, fill=(0, 0, 0), font=big if k == 0 else small)
            y += 20 if k == 0 else 16
    path.parent.mkdir(parents=True, exist_ok=True)
    strip.save(path)
    return path


def write_filmstrip(platform: Platform, frames: Sequence[Any], path: Path | str,
                    title: str) -> Path:
    """Render `frames` (analysis.frames.Frame) and write the strip as a PNG."""
    images = render_frames(platform, frames)
    labels = [(f.name, f"t = {f.t_s:+.3f} s   phase: {f.phase or 'n/a'}",
               f"q2 = {f.q2:.2f} rad ({math.degrees(f.q2):.0f} deg)",
               f"torso {f.hip_height:.3f} m   foot {f.foot_height:.3f} m")
              for f in frames]
    return compose(images, labels, title, Path(path))
