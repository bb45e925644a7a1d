"""Solves of the fit's small linear systems (6x6 and 9x9), by LAPACK's dgesv directly.

numpy.linalg.solve calls the same routine, but for a 6x6 matrix it spent
about 10 us in argument checks and error-state handling around 2.5 us of
LAPACK work (measured, numpy 2.4), and a 20-face fit makes some twenty
solves. The results were bit-identical to numpy.linalg.solve / inv on every
fit of the benchmark's cases and on 3000 random 6x6 and 9x9 systems.
A singular matrix raises numpy.linalg.LinAlgError, as numpy does.

The eigen-decompositions (``eigh``, ``eigvalsh``) call the gufuncs behind
numpy.linalg.eigh / eigvalsh (numpy.linalg._umath_linalg) without the
wrapper, which spent about 18 us of a 25 us 6x6 eigh in argument checks and
an errstate context (measured, numpy 2.4, busy machine): the same routine on
the same arguments, so the results are numpy's bit for bit. (Calling LAPACK's
dsyevd through scipy instead gave last-bit differences inside fits, which
moved full-model fits by 1e-14 and an LM iteration count here and there.)
Non-convergence, which numpy reports through the invalid-value flag, shows
here as non-finite eigenvalues and raises numpy.linalg.LinAlgError.
``solve_stacked`` is numpy.linalg.solve's gufunc on a stack of systems, for
the least-median search's subsets: a singular one gives a row of NaN instead
of failing the whole stack.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numpy.linalg import _umath_linalg
from numpy.typing import NDArray
from scipy.linalg import lapack

FloatArray = NDArray[np.float64]  # (as icocal.calibration.models, which imports this module)


def solve(A: FloatArray, b: FloatArray) -> FloatArray:
    """x with A x = b (b a vector or a matrix of right-hand sides)."""
    _, _, x, info = lapack.dgesv(A, b)
    if info != 0:
        raise np.linalg.LinAlgError("Singular matrix")
    return np.asarray(x, dtype=np.float64)


@lru_cache(maxsize=4)
def _identity(n: int) -> FloatArray:
    """A read-only n x n identity (dgesv works on its own copy of the right-hand side)."""
    eye = np.eye(n)
    eye.setflags(write=False)
    return eye


def inv(A: FloatArray) -> FloatArray:
    return solve(A, _identity(A.shape[0]))


def eigh(A: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(eigenvalues ascending, eigenvectors as columns) of symmetric A from its lower triangle."""
    with np.errstate(invalid="ignore"):  # (non-convergence: NaN, checked below)
        values, vectors = _umath_linalg.eigh_lo(A, signature="d->dd")
    if not math.isfinite(float(np.add.reduce(values))):
        raise np.linalg.LinAlgError("Eigenvalues did not converge")
    return values, vectors


def eigvalsh(A: FloatArray) -> FloatArray:
    """Eigenvalues (ascending) of symmetric A from its lower triangle."""
    with np.errstate(invalid="ignore"):
        values: FloatArray = _umath_linalg.eigvalsh_lo(A, signature="d->d")
    if not math.isfinite(float(np.add.reduce(values))):
        raise np.linalg.LinAlgError("Eigenvalues did not converge")
    return values


def solve_stacked(A: FloatArray, b: FloatArray) -> FloatArray:
    """x[s] with A[s] x[s] = b[s] for a stack of systems; NaN rows for singular ones."""
    with np.errstate(invalid="ignore"):  # (a singular system's row is NaN)
        x: FloatArray = _umath_linalg.solve(A, b, signature="dd->d")
    return x
