"""The one place numba is configured: nopython, cached on disk, typed for mypy.

Compiling every kernel takes about 40 s on a 2-core VM, so the machine code
is cached on disk and only the first process after an install or a change
pays for it; later ones load it in about 0.3 s. Where the cache lives, and
why it is keyed on every calibration source: icocal.calibration.engine_cache.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar, cast

import numba
from numba.core import config

from icocal.calibration.engine_cache import usable_cache_directory

F = TypeVar("F", bound=Callable[..., object])

# Before any kernel is decorated: numba picks the cache location at decoration. (This
# sets numba's cache directory for the whole process; icocal is its only user.)
CACHE_DIR = usable_cache_directory()
config.CACHE_DIR = str(CACHE_DIR)  # type: ignore[attr-defined]  # set at runtime


def kernel(function: F) -> F:
    """Compile ``function`` in nopython mode; the signature seen by mypy is unchanged."""
    return cast(F, numba.njit(cache=True, error_model="numpy")(function))
