"""Drawings of environment states, one RGB frame each: the renderers of :data:`envs.REGISTRY`.

A renderer is ``render(env, states) -> list of [height, width, 3] uint8 frames``, where
``states`` are the env states of one episode (``ddpg_jax.render.rollout`` collects them).
"""

from __future__ import annotations

import numpy as np


def mountain_car(env, states, width: int = 480, height: int = 320) -> list[np.ndarray]:
    """Draw the hill y = 0.45 sin(3x) + 0.55, the flag and the car, one RGB frame per state (``env`` is not needed)."""
    from PIL import Image, ImageDraw

    xs = np.linspace(-1.2, 0.6, 200)
    scale = width / 1.8

    def to_px(x, y):
        return (x + 1.2) * scale, height - 20 - y * scale * 0.9

    hill = [to_px(x, 0.45 * np.sin(3 * x) + 0.55) for x in xs]
    frames = []
    for s in states:
        img = Image.new("RGB", (width, height), (255, 255, 255))
        draw = ImageDraw.Draw(img)
        draw.line(hill, fill=(40, 40, 40), width=3)
        fx, fy = to_px(0.45, 0.45 * np.sin(3 * 0.45) + 0.55)
        draw.line([(fx, fy), (fx, fy - 40)], fill=(0, 0, 0), width=2)
        draw.polygon([(fx, fy - 40), (fx + 25, fy - 33), (fx, fy - 26)], fill=(230, 180, 0))
        x = float(s.position)
        cx, cy = to_px(x, 0.45 * np.sin(3 * x) + 0.55)
        # The car sits on the slope: rotate its body by the hill's angle in pixel space.
        angle = np.arctan(0.45 * 3 * np.cos(3 * x) * 0.9)
        c, sn = np.cos(angle), np.sin(angle)
        body = [(-20, 0), (20, 0), (20, 16), (-20, 16)]  # (along the slope, up from it)
        draw.polygon([(cx + u * c - v * sn, cy - (u * sn + v * c)) for u, v in body], fill=(60, 90, 200))
        draw.text((8, 8), f"x={x:+.3f}  v={float(s.velocity):+.4f}  t={int(s.time)}", fill=(0, 0, 0))
        frames.append(np.asarray(img))
    return frames


def swimmer(env, states, width: int = 480, height: int = 320) -> list[np.ndarray]:
    """MuJoCo's own rendering of the Swimmer from the tracking camera, one frame per state.

    MuJoCo picks its OpenGL backend when it is first imported: set ``MUJOCO_GL`` (or let
    ``python -m ddpg_jax.render`` set it,
    :func:`ddpg_jax.render.use_gl_backend`) before anything imports mujoco.
    """
    import mujoco

    model = env.mj_model
    data = mujoco.MjData(model)
    frames = []
    with mujoco.Renderer(model, height, width) as renderer:
        for s in states:
            data.qpos[:] = np.asarray(s.data.qpos, np.float64)
            data.qvel[:] = np.asarray(s.data.qvel, np.float64)
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera="track")
            frames.append(renderer.render().copy())
    return frames
