"""aerialvla-data: auditable VLA training data from drone flight recordings (TravelUAV layout)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("aerialvla-data")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"
