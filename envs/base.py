"""What every environment module may share without importing the registry (``envs/__init__.py``) back."""

import contextlib
import io
import re
import sys

# MuJoCo MJX's import (brax's too, which imports it) prints these for its optional Warp backend,
# which this project never uses: on every Swimmer run, two lines that read like errors.
_OPTIONAL_BACKEND_NOISE = re.compile(r"^Failed to import (mujoco_)?warp: ")


class EnvWarning(UserWarning):
    """A warning of an environment's own, one line (the command line prints it as one ``warning:`` line)."""


@contextlib.contextmanager
def without_optional_backend_noise():
    """Import inside this block: MJX's "Failed to import warp" lines are dropped, anything else it prints is kept."""
    captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(captured):
            yield
    finally:
        kept = [line for line in captured.getvalue().splitlines(keepends=True) if not _OPTIONAL_BACKEND_NOISE.match(line)]
        sys.stdout.write("".join(kept))
