"""Solves of the fit's small linear systems (6x6 and 9x9), by LAPACK's dgesv directly.

numpy.linalg.solve calls the same routine, but for a 6x6 matrix it spent
about 10 us in argument checks and error-state handling around 2.5 us of
LAPACK work (measured, numpy 2.4), and a 20-face fit makes some twenty
solves. The results were bit-identical to numpy.linalg.solve / inv on every
fit of the benchmark's cases and on 3000 random 6x6 and 9x9 systems.
(The eigen-decompositions stay with numpy.linalg: calling dsyevd directly
gave last-bit differences inside fits, which moved full-model fits by
1e-14 and an LM iteration count here and there.)
A singular matrix raises numpy.linalg.LinAlgError, as numpy does.

``eigvalsh`` (dsyevd without vectors) serves only the pass/fail checks on
the samples (planarity, the condition at the start), whose numbers reach no
result: there a last-bit difference cannot move a fit.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

from icocal.calibration.models import FloatArray


def solve(A: FloatArray, b: FloatArray) -> FloatArray:
    """x with A x = b (b a vector or a matrix of right-hand sides)."""
    _, _, x, info = lapack.dgesv(A, b)
    if info != 0:
        raise np.linalg.LinAlgError("Singular matrix")
    return np.asarray(x, dtype=np.float64)


def inv(A: FloatArray) -> FloatArray:
    return solve(A, np.eye(A.shape[0]))


def eigvalsh(A: FloatArray) -> FloatArray:
    """Eigenvalues (ascending) of symmetric A from its lower triangle."""
    values, _, info = lapack.dsyevd(A, compute_v=0, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError("Eigenvalues did not converge")
    return np.asarray(values, dtype=np.float64)
