"""The ``ut3-gym`` command line (:mod:`~ut3_gym.cli.app`)."""

from ut3_gym.cli.app import main

__all__ = ["main"]
