"""pipeline package."""

__version__ = "0.1.0"
"""The project's version, the one source (``pyproject.toml`` reads it: ``[tool.setuptools.dynamic]``)."""
