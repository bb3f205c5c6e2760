"""The package's version, in one place (the manifest and the figures' footers quote it)."""

__version__ = "0.1.0"
