"""The package version (its own module, so code below the front door can read it without importing the package)."""

__version__ = "0.1.0"
