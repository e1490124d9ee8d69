"""piezolab backend: the FastAPI orchestrator in front of the bus (REST now; WebSockets, runs later)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("piezolab")
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0.0.0"
