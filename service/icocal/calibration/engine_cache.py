"""Where the compiled fit engine's machine code is cached, without importing numba.

numba's own cache is keyed on each function's file alone, so a change to a
callee in another module, or to a constant imported from the reference
modules, would leave callers' stale code in place. The cache directory is
therefore named after a hash of every source file of icocal.calibration (and
numba's version): any change there starts a fresh cache. The base directory is
NUMBA_CACHE_DIR (numba's own variable), else $XDG_CACHE_HOME/icocal/numba
(~/.cache by default). The systemd unit and the container image set it
(docs/calibration.md). The daemon asks `is_compiled` at start-up without paying
for numba's import.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
from importlib import metadata
from pathlib import Path

log = logging.getLogger(__name__)

_PACKAGE = Path(__file__).resolve().parent  # icocal/calibration


def source_fingerprint() -> str:
    """Hash of icocal.calibration's sources: the compiled code depends on no others."""
    digest = hashlib.sha256(metadata.version("numba").encode())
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


_KERNELS = _PACKAGE / "compiled"
_MARKER = "compiled.json"


def kernel_stamp() -> list[list[object]]:
    """Path, mtime and size of every kernel source: numba files its cache under the
    sources' directory path and rejects entries whose file changed mtime or size, so
    the marker below must change exactly when those do."""
    stamp: list[list[object]] = []
    for path in sorted(_KERNELS.glob("*.py")):
        status = path.stat()
        stamp.append([str(path.resolve()), status.st_mtime_ns, status.st_size])
    return stamp


def mark_compiled(directory: Path) -> None:
    """Record that every kernel of these sources is in the cache (after a full warm-up)."""
    marker = directory / _MARKER
    partial = marker.with_suffix(".tmp")
    partial.write_text(json.dumps(kernel_stamp()))
    partial.replace(marker)  # atomic: a reader never sees half a marker


def is_compiled(directory: Path | None = None) -> bool:
    """Whether a warm-up filled this cache for these very kernel files (else the first
    fit compiles). directory: the cache directory, usable_cache_directory() by default."""
    where = directory if directory is not None else usable_cache_directory()
    try:
        recorded = json.loads((where / _MARKER).read_text())
    except (OSError, ValueError):
        return False
    return bool(recorded == kernel_stamp())
