"""A rendered GIF of a recorded walk: `mujoco.Renderer` offscreen, frames written with Pillow.

MuJoCo picks its OpenGL backend when ``mujoco`` is first imported, from ``MUJOCO_GL``; on a
machine without a display set ``MUJOCO_GL=egl`` (Mesa's software renderer works without a GPU)
before anything imports mujoco: ``hexapod eval`` does so itself (see `envs.gym_env`).
"""

from __future__ import annotations

import mujoco
import numpy as np

from hexapod_mjx.eval.walk import WalkSeries


def render_frames(
    model: mujoco.MjModel,
    series: WalkSeries,
    robot: int = 0,
    fps: float = 10.0,
    seconds: float | None = None,
    size: tuple[int, int] = (240, 320),
    dt: float = 0.004,
) -> list[np.ndarray]:
    """Frames (height, width, 3) uint8 of one robot of `series`, `fps` per second of the walk,
    from a camera that follows the torso (1.3 m away, 135 deg azimuth, 25 deg from above).

    Raises:
        ValueError: for a robot index outside the batch or fps <= 0.
    """
    ticks, batch = series.base.shape[:2]
    if not 0 <= robot < batch:
        raise ValueError(f"robot = {robot}; allowed range: 0 <= robot < batch = {batch}")
    if not fps > 0:
        raise ValueError(f"fps = {fps}; allowed range: > 0")
    step = max(1, int(round(1.0 / (fps * dt))))
    last = ticks if seconds is None else min(ticks, int(round(seconds / dt)))
    data = mujoco.MjData(model)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.distance, camera.azimuth, camera.elevation = 1.3, 135.0, -25.0
    frames = []
    with mujoco.Renderer(model, *size) as renderer:
        for t in range(0, last, step):
            data.qpos[:7] = series.base[t, robot]
            data.qpos[7:] = series.joints[t, robot]
            mujoco.mj_forward(model, data)
            camera.lookat[:] = series.base[t, robot, :3]
            renderer.update_scene(data, camera)
            frames.append(renderer.render().copy())
    return frames


def write_gif(frames: list[np.ndarray], path: str, fps: float = 10.0, colors: int = 64) -> None:
    """Writes frames as a looping GIF with an adaptive palette of `colors` (small files)."""
    from PIL import Image

    if not frames:
        raise ValueError("frames: allowed: a non-empty list of images")
    images = [Image.fromarray(f).quantize(colors=colors, method=Image.Quantize.MEDIANCUT) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(round(1000 / fps)), loop=0)
