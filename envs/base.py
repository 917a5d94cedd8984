"""What every environment module may share without importing the registry (``envs/__init__.py``) back."""


class EnvWarning(UserWarning):
    """A warning of an environment's own, one line (the command line prints it as one ``warning:`` line)."""
