"""The package version: its one source (``pyproject.toml`` reads it through hatch's dynamic
version; ``ut3_gym.__version__`` and the table code version import it from here)."""

__version__ = "0.1.0"
