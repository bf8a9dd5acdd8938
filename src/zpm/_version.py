"""The version of zpm, declared once: the package metadata (pyproject.toml) reads it here."""

__version__ = "0.1.0"
