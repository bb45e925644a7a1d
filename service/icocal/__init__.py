"""icocal: calibrate many MPU-9255 IMUs at once on an icosahedron fixture.

Data flows one way: bus -> driver -> segmenter -> session -> fit -> store -> API.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("icocal")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
