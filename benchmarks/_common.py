"""Shared helpers for the benchmarks: timing, versions, table printing."""

from __future__ import annotations

import datetime
import platform
import time

import jax


def describe_device() -> str:
    d = jax.devices()[0]
    return f"{d.platform}:{getattr(d, 'device_kind', '?')} x{jax.device_count()}"


def versions() -> str:
    import importlib.metadata as md

    names = ["jax", "jaxlib", "flax", "optax", "mujoco", "mujoco-mjx", "gymnax", "gymnasium", "brax"]
    found = []
    for n in names:
        try:
            found.append(f"{n} {md.version(n)}")
        except md.PackageNotFoundError:
            pass
    return f"python {platform.python_version()}, " + ", ".join(found)


def header(title: str) -> None:
    print(f"# {title}")
    print(f"# date {datetime.date.today()}  device {describe_device()}  matmul precision {jax.config.jax_default_matmul_precision or 'default'}")
    print(f"# {versions()}")


def timed(fn, *args, repeats: int = 3):
    """Median wall time of ``fn(*args)`` after one warm-up call, blocking on the result."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t)
    times.sort()
    return times[len(times) // 2]


def print_table(rows: list[dict]) -> None:
    if not rows:
        return
    cols = list(rows[0])
    widths = {c: max(len(c), *(len(_fmt(r[c])) for r in rows)) for c in cols}
    print("| " + " | ".join(c.ljust(widths[c]) for c in cols) + " |")
    print("| " + " | ".join("-" * widths[c] for c in cols) + " |")
    for r in rows:
        print("| " + " | ".join(_fmt(r[c]).rjust(widths[c]) for c in cols) + " |")


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:,.0f}" if abs(v) >= 100 else f"{v:.3g}"
    return str(v)
