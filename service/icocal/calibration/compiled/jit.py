"""The one place numba is configured: nopython, cached on disk, typed for mypy.

Compiling every kernel takes about 40 s on a 2-core VM, so the machine code
is cached on disk and only the first process after an install or a change
pays for it; later ones load it in about 0.3 s.

Where: numba's own cache is keyed on each function's file alone, so a change
to a callee in another module, or to a constant imported from the reference
modules, would leave callers' stale code in place. The cache directory is
therefore named after a hash of every source file of icocal.calibration
(and numba's version): any change there starts a fresh cache. The base
directory is NUMBA_CACHE_DIR (numba's own variable), else
$XDG_CACHE_HOME/icocal/numba (~/.cache by default). The systemd unit and the
container image set it (docs/calibration.md).
"""

from __future__ import annotations

import hashlib
import logging
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar, cast

import numba
from numba.core import config

F = TypeVar("F", bound=Callable[..., object])
log = logging.getLogger(__name__)

_PACKAGE = Path(__file__).resolve().parent.parent  # icocal/calibration


def source_fingerprint() -> str:
    """Hash of icocal.calibration's sources: the compiled code depends on no others."""
    digest = hashlib.sha256(numba.__version__.encode())
    for path in sorted(_PACKAGE.rglob("*.py")):
        digest.update(path.relative_to(_PACKAGE).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def cache_directory() -> Path:
    """The preferred cache directory: NUMBA_CACHE_DIR or the user cache, plus the hash."""
    base = os.environ.get("NUMBA_CACHE_DIR")
    if not base:
        xdg = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        base = str(Path(xdg) / "icocal" / "numba")
    return Path(base) / source_fingerprint()


def _writable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            return True
    except OSError:
        return False


def usable_cache_directory() -> Path:
    """cache_directory(), or a per-user directory under the system temp dir if that one
    cannot be written (numba would otherwise fall back, silently, to its own per-file
    cache beside the sources: the stale-code risk this module avoids)."""
    preferred = cache_directory()
    if _writable(preferred):
        return preferred
    fallback = Path(tempfile.gettempdir()) / f"icocal-numba-{os.getuid()}" / preferred.name
    log.warning(
        "fit engine cache %s is not writable; using %s (compiled again after a reboot)",
        preferred,
        fallback,
    )
    if not _writable(fallback):
        raise OSError(f"neither {preferred} nor {fallback} can hold the fit engine's cache")
    return fallback


# Before any kernel is decorated: numba picks the cache location at decoration. (This
# sets numba's cache directory for the whole process; icocal is its only user.)
CACHE_DIR = usable_cache_directory()
config.CACHE_DIR = str(CACHE_DIR)  # type: ignore[attr-defined]  # set at runtime


def kernel(function: F) -> F:
    """Compile ``function`` in nopython mode; the signature seen by mypy is unchanged."""
    return cast(F, numba.njit(cache=True, error_model="numpy")(function))
