"""Canopy cloud service: API, ingest, storage, recipe workflow, CLI."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("canopy")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+source"
