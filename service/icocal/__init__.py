"""icocal: calibrate many MPU-9255 IMUs at once on an icosahedron fixture.

Data flows one way: bus -> driver -> segmenter -> session -> fit -> store -> API.
"""

from typing import TYPE_CHECKING

__all__ = ["__version__"]

if TYPE_CHECKING:
    __version__: str
else:

    def __getattr__(name: str) -> str:
        # The version is looked up on first use (PEP 562): importlib.metadata's import
        # would otherwise be paid by every process that imports icocal, `icocal fit` too.
        if name != "__version__":
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
        from importlib.metadata import PackageNotFoundError, version  # noqa: PLC0415

        try:
            found = version("icocal")
        except PackageNotFoundError:  # running from a source tree that was never installed
            found = "0.0.0+unknown"
        globals()["__version__"] = found
        return found
