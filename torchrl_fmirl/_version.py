"""The package version, in a module of its own so that subpackages can read it without
importing the package root (pyproject.toml reads it too: ``[tool.setuptools.dynamic]``)."""
__version__ = "0.1.0"
