"""Tools that edit this repository (not installed with the package)."""
