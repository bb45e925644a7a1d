"""Sensor models in the paper's convention: calibrated = K (raw + b).

Peng et al. 2022, eq. 4-5: K scales, b is *added* to the raw reading. Two shapes:

- ``diagonal``: K = diag(s), parameters theta = (s_x, s_y, s_z, b_x, b_y, b_z);
- ``full``: K symmetric (soft iron / misalignment), parameters
  theta = (k_xx, k_yy, k_zz, k_xy, k_xz, k_yz, b_x, b_y, b_z).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icocal.calibration import small_linalg
from icocal.vocabulary import MODEL_KINDS, ModelKind

FloatArray = NDArray[np.float64]

PARAMETER_NAMES: dict[ModelKind, tuple[str, ...]] = {
    "diagonal": ("s_x", "s_y", "s_z", "b_x", "b_y", "b_z"),
    "full": ("k_xx", "k_yy", "k_zz", "k_xy", "k_xz", "k_yz", "b_x", "b_y", "b_z"),
}
# Index pairs of the unique entries of symmetric K, in theta order.
K_ENTRIES: dict[ModelKind, tuple[tuple[int, int], ...]] = {
    "diagonal": ((0, 0), (1, 1), (2, 2)),
    "full": ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)),
}


def parameter_count(kind: ModelKind) -> int:
    return len(PARAMETER_NAMES[kind])


# Where each entry of K sits in theta (index n_k points at a zero appended to theta).
_K_INDEX: dict[ModelKind, NDArray[np.intp]] = {
    "diagonal": np.array([[0, 3, 3], [3, 1, 3], [3, 3, 2]]),
    "full": np.array([[0, 3, 4], [3, 1, 5], [4, 5, 2]]),
}


def k_from_theta(theta: FloatArray, kind: ModelKind) -> FloatArray:
    if kind == "full":
        # (the index table only reaches theta[:6]: no slice needed)
        full: FloatArray = np.asarray(theta, dtype=np.float64)[_K_INDEX["full"]]
        return full
    padded = np.zeros(4)
    padded[:3] = theta[:3]
    diagonal: FloatArray = padded[_K_INDEX["diagonal"]]
    return diagonal


def theta_from(K: FloatArray, b: FloatArray, kind: ModelKind) -> FloatArray:
    k_part = [K[i, j] for i, j in K_ENTRIES[kind]]
    return np.array([*k_part, *b], dtype=np.float64)


_OFF_DIAGONAL = ~np.eye(3, dtype=bool)


def _is_positive_definite(K: FloatArray) -> bool:
    """Whether symmetric K is positive definite (Sylvester's criterion, in floats: for
    nine numbers an eigen-decomposition costs far more than this arithmetic). Rounding
    can only misjudge a K with an eigenvalue within about 1e-16 of its norm from 0,
    whose root by either route is then K to that absolute accuracy."""
    (a, d, e), (_, b, f), (_, _, c) = K.tolist()
    minor = a * b - d * d
    det = a * (b * c - f * f) - d * (d * c - e * f) + e * (d * f - b * e)
    return bool(a > 0.0 and minor > 0.0 and det > 0.0)


def positive_root(K: FloatArray) -> FloatArray:
    """The symmetric positive-definite K' with K'^2 = K K^T.

    The cost only sees K^T K, so any K with the same square fits equally well;
    the positive root is the physically meaningful one (no axis flips).
    """
    if not K[_OFF_DIAGONAL].any():  # diagonal K: the root is |K| (no eigh needed)
        diagonal: FloatArray = np.abs(K)
        return diagonal
    if _is_positive_definite(K):  # (the usual fit: K is its own positive root, exactly)
        return K
    values, vectors = small_linalg.eigh(K @ K.T)
    root: FloatArray = (vectors * np.sqrt(np.maximum(values, 0.0))) @ vectors.T
    return root


@dataclass(frozen=True)
class SensorModel:
    """calibrated = K (raw + b); K is 3x3 (diagonal or symmetric), b has shape (3,)."""

    K: FloatArray
    b: FloatArray
    kind: ModelKind = "diagonal"

    def __post_init__(self) -> None:
        K = np.array(self.K, dtype=np.float64)
        b = np.array(self.b, dtype=np.float64).reshape(-1)
        if K.shape != (3, 3) or b.shape != (3,):
            raise ValueError(f"K must be 3x3 and b of length 3, got {K.shape} and {b.shape}")
        if self.kind not in MODEL_KINDS:
            raise ValueError(f"unknown model kind {self.kind!r}; expected one of {MODEL_KINDS}")
        K.setflags(write=False)
        b.setflags(write=False)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "b", b)

    @classmethod
    def identity(cls, kind: ModelKind = "diagonal") -> SensorModel:
        return cls(np.eye(3), np.zeros(3), kind)

    @classmethod
    def from_theta(cls, theta: FloatArray, kind: ModelKind) -> SensorModel:
        n_k = len(K_ENTRIES[kind])
        return cls(k_from_theta(theta[:n_k], kind), np.asarray(theta[n_k:]), kind)

    @property
    def theta(self) -> FloatArray:
        return theta_from(self.K, self.b, self.kind)

    def apply(self, raw: FloatArray) -> FloatArray:
        """Calibrate raw samples, shape (3,) or (N, 3)."""
        calibrated: FloatArray = (np.asarray(raw, dtype=np.float64) + self.b) @ self.K.T
        return calibrated

    def invert(self, calibrated: FloatArray) -> FloatArray:
        """The raw reading that calibrates to ``calibrated``: raw = K^-1 x - b."""
        x = np.asarray(calibrated, dtype=np.float64)
        raw: FloatArray = np.linalg.solve(self.K, x.T).T - self.b
        return raw

    def to_offset_matrix(self) -> tuple[FloatArray, FloatArray]:
        """The (offset, matrix) form of most tools: calibrated = matrix @ (raw - offset)."""
        return -self.b.copy(), self.K.copy()
