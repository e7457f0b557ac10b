"""The package version: its one source (``pyproject.toml`` reads it through hatch's dynamic
version; ``ut3_gym.__version__`` imports it from here). The tables' cell version is
:data:`ut3_gym.replay.tables.CODE_VERSION`, apart from this one, so a release keeps its tables."""

__version__ = "0.2.0"
