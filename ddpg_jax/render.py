"""Videos of a trained actor, drawn by its environment's renderer in :data:`envs.REGISTRY`.

    python -m ddpg_jax.render RUN_DIR --member K [--out FILE.gif|.mp4] [--steps N] [--seed S] [--actor final|best]

The actor runs in our JAX environment (the same dynamics as Gymnasium's, tested).
MountainCar is drawn as a car on its hill; the Swimmer by ``mujoco.Renderer`` through
whichever headless OpenGL backend is there: ``MUJOCO_GL`` if set, else EGL or OSMesa,
whichever's library loads (``apt-get install libosmesa6`` on a CPU machine). GIFs need only Pillow; MP4 needs ``imageio[ffmpeg]``.
(``--policy`` is the old name of ``--actor``, still accepted.)
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs import render as env_render
from envs.render import swimmer as swimmer_frames  # noqa: F401  (the notebooks draw the Swimmer with it)

VIDEO_FILE = "member_{member}.gif"  # the default --out, in the run directory
VIDEO_FORMATS = (".gif", ".mp4")
RUN_DIR_PATTERNS = (rf"member_\d+({'|'.join(map(re.escape, VIDEO_FORMATS))})",)  # a video of a member, by default or --out (see run_dir.RUN_PATHS)


def rollout(trainer, actor_params, steps: int, seed: int = 0):
    """One deterministic episode (at most ``steps`` steps): the env states and the return."""
    env, params = trainer.env, trainer.env_params
    obs, state = env.reset(jax.random.PRNGKey(seed), params)
    step = jax.jit(lambda s, a: env.step_env(jax.random.PRNGKey(0), s, a, params))
    act = jax.jit(trainer.act)
    states, total = [state], 0.0
    for _ in range(min(steps, int(params.max_steps_in_episode))):
        obs, state, reward, terminated, _ = step(state, act(actor_params, obs))
        states.append(state)
        total += float(reward)
        if bool(terminated):
            break
    return states, total


def mountain_car_frames(states, width: int = 480, height: int = 320) -> list[np.ndarray]:
    """The MountainCar drawing of ``states`` (:func:`envs.render.mountain_car`, which needs no env)."""
    return env_render.mountain_car(None, states, width, height)


# The shared libraries PyOpenGL loads for each of MuJoCo's headless backends.
GL_LIBRARIES = {"egl": ("libEGL.so.1", "libEGL.so"), "osmesa": ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so")}


def _loads(names: Sequence[str]) -> bool:
    import ctypes

    for name in names:
        try:
            ctypes.CDLL(name)
            return True
        except OSError:
            pass
    return False


def default_gl_backend() -> str | None:
    """MUJOCO_GL if set; else EGL or OSMesa, whichever's library loads (EGL first where an
    NVIDIA device exists); None when neither does.

    Probing matters: with ``MUJOCO_GL=egl`` and no libEGL, ``import mujoco`` itself fails,
    and with it the Swimmer (either physics), rendering or not (GPU machines without a GL stack).
    """
    if "MUJOCO_GL" in os.environ:
        return os.environ["MUJOCO_GL"]
    order = ("egl", "osmesa") if Path("/dev/nvidia0").exists() else ("osmesa", "egl")
    return next((backend for backend in order if _loads(GL_LIBRARIES[backend])), None)


def use_gl_backend() -> str | None:
    """Point MuJoCo (and PyOpenGL) at :func:`default_gl_backend`, before mujoco is imported.

    Returns the backend, or None where no headless OpenGL exists: then nothing is set,
    mujoco imports and simulates as usual, and only ``mujoco.Renderer`` will fail.
    """
    backend = default_gl_backend()
    if backend is not None:
        os.environ.setdefault("MUJOCO_GL", backend)
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend


def write_video(frames: Sequence[np.ndarray], path: str | Path, fps: int = 30) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    elif path.suffix.lower() == ".mp4":
        import imageio.v2 as imageio  # imageio[ffmpeg]

        imageio.mimwrite(path, list(frames), fps=fps)
    else:
        raise ValueError(f"unsupported video format {path.suffix!r}: use {' or '.join(VIDEO_FORMATS)}")
    return path


def render_member(run_dir, member: int, out=None, steps: int = 1000, seed: int = 0, every: int = 2,
                  actor: str = "final"):
    """Render member ``member`` of a finished run to ``out`` (default RUN_DIR/member_K.gif).

    ``actor``: ``"final"`` or ``"best"`` (the actor of the member's best in-JAX evaluation)."""
    from ddpg_jax.evaluate import load_actor
    from ddpg_jax.run_spec import read_run_dir
    from ddpg_jax.train import make_train

    spec, _ = read_run_dir(run_dir)
    size = spec.population().size
    if not 0 <= member < size:
        raise ValueError(f"member {member} does not exist (the run has members 0..{size - 1})")
    env_spec = envs.REGISTRY.get(spec.config.env)
    if env_spec is None or env_spec.render is None:
        drawable = [s.id for s in envs.REGISTRY.values() if s.render]
        raise ValueError(f"rendering {spec.config.env!r} is not supported ({', '.join(drawable)})")
    trainer = make_train(spec.config)
    params = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[member]), load_actor(run_dir, actor, trainer.algorithm))
    states, total = rollout(trainer, params, steps, seed)
    frames = env_spec.render(trainer.env, states[::every])
    out = Path(out) if out else Path(run_dir) / VIDEO_FILE.format(member=member)
    return write_video(frames, out, fps=max(1, env_spec.fps // every) if every > 1 else env_spec.fps), total


def main(argv: Sequence[str] | None = None) -> int:
    from ddpg_jax.evaluate import add_actor_argument

    parser = argparse.ArgumentParser(prog="python -m ddpg_jax.render", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir")
    parser.add_argument("--member", type=int, default=0, help="which member to render (default 0)")
    parser.add_argument("--out", help="output .gif or .mp4 (default RUN_DIR/member_K.gif)")
    parser.add_argument("--steps", type=int, default=1000, help="at most this many steps")
    parser.add_argument("--seed", type=int, default=0, help="seed of the episode's reset")
    parser.add_argument("--every", type=int, default=2, help="draw every n-th step (default 2)")
    add_actor_argument(parser, best="the actor of the member's best in-JAX evaluation")
    args = parser.parse_args(argv)
    use_gl_backend()
    from ddpg_jax import paths
    from ddpg_jax.run_spec import UsageError

    try:
        run_dir = paths.check_path(args.run_dir, "run directory", directory=True, must_exist=True, access=paths.READ)
        out = Path(args.out) if args.out else run_dir / VIDEO_FILE.format(member=args.member)
        paths.check_path(out, "--out" if args.out else "the video", directory=False, access=paths.WRITE)
        path, total = render_member(run_dir, args.member, out, args.steps, args.seed, args.every, args.actor)
    except (UsageError, ValueError, FileNotFoundError, RuntimeError, ImportError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path} (episode return {total:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
