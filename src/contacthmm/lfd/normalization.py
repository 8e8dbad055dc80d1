"""Min-max normalisation of demonstrations to [0, 1] (Huang & Bajcsy 2020, Section IV-B).

    z_d = (x_d - min_d) / scale_d,        scale_d = max_d - min_d

fitted on all the demonstrations' samples, kept in the model, applied to inputs on the way in
and undone on outputs on the way out.  A column that is constant in the demonstrations
(scale_d not above :data:`CONSTANT_COLUMN_RTOL` times its magnitude) gets ``scale_d = 1``:
it maps to x_d - min_d (0 on the demonstrations) instead of dividing by zero.
"""

from __future__ import annotations

import numpy as np

from contacthmm.errors import DataError, ModelFileError
from contacthmm.parts.base import as_array

#: A column whose range max - min is at most this fraction of max(|min|, |max|) is constant
#: (rounding noise of a value read back from text is ~1e-16 relative).
CONSTANT_COLUMN_RTOL = 1e-12


class MinMaxScaler:
    """Per-dimension affine map of the demonstrations onto [0, 1].

    Attributes
    ----------
    data_min_ : array (D,)
    scale_ : array (D,)
        max - min of every dimension (1 for constant dimensions, see the module docstring).
    """

    kind = "min-max"

    def __init__(self, data_min=None, scale=None):
        self.data_min_ = None if data_min is None else np.asarray(data_min, float).copy()
        self.scale_ = None if scale is None else np.asarray(scale, float).copy()
        if self.data_min_ is not None:
            self._check()

    def _check(self) -> None:
        if (self.data_min_.ndim != 1 or self.scale_ is None or self.scale_.shape != self.data_min_.shape):
            raise DataError("a scaler needs 1-D data_min and scale of equal length")
        if not (np.all(np.isfinite(self.data_min_)) and np.all(np.isfinite(self.scale_))
                and np.all(self.scale_ > 0)):
            raise DataError("a scaler's minima must be finite and its scales finite and > 0")

    @classmethod
    def identity(cls, n_dims: int) -> "MinMaxScaler":
        """The scaler that changes nothing (min 0, scale 1): used when normalisation is off."""
        return cls(np.zeros(int(n_dims)), np.ones(int(n_dims)))

    def fit(self, X: np.ndarray) -> "MinMaxScaler":
        """Fit the minima and ranges on all samples X (n, D); returns self."""
        X = np.asarray(X, float)
        if X.ndim != 2 or X.shape[0] < 1:
            raise DataError(f"the scaler needs a (n, D) array of samples, got shape {X.shape}")
        lo, hi = X.min(axis=0), X.max(axis=0)
        rng = hi - lo
        constant = rng <= CONSTANT_COLUMN_RTOL * np.maximum(np.abs(lo), np.abs(hi))
        self.data_min_ = lo
        self.scale_ = np.where(constant, 1.0, rng)
        self._check()
        return self

    @property
    def n_dims(self) -> int:
        return int(self.data_min_.shape[0])

    def _dims(self, dims):
        if self.data_min_ is None:
            raise DataError("the scaler is not fitted")
        if dims is None:
            return self.data_min_, self.scale_
        dims = np.asarray(dims, dtype=np.int64)
        return self.data_min_[dims], self.scale_[dims]

    def transform(self, X: np.ndarray, dims=None) -> np.ndarray:
        """z = (x - min) / scale of the dimensions ``dims`` (all by default); X (..., len(dims))."""
        lo, sc = self._dims(dims)
        Z = np.subtract(np.asarray(X, float), lo)  # one new array, not two
        Z /= sc
        return Z

    @property
    def is_identity(self) -> bool:
        """Whether the map changes nothing (min 0, scale 1: ``normalize=False``)."""
        return bool(np.all(self.data_min_ == 0.0) and np.all(self.scale_ == 1.0))

    def transform_without_copy(self, X: np.ndarray, dims=None, overwrite: bool = False) -> np.ndarray:
        """:meth:`transform` without the copies a model does not need: ``X`` itself when the map
        is the identity of those dimensions (x - 0) / 1 = x, ``X`` overwritten when
        ``overwrite`` (the caller owns it), else one new array.  The values equal
        :meth:`transform`'s bit for bit."""
        lo, sc = self._dims(dims)
        if np.all(lo == 0.0) and np.all(sc == 1.0):
            return X
        if not overwrite:
            return self.transform(X, dims)
        X -= lo
        X /= sc
        return X

    def inverse_transform(self, Z: np.ndarray, dims=None) -> np.ndarray:
        """x = z * scale + min of the dimensions ``dims`` (all by default)."""
        lo, sc = self._dims(dims)
        return np.asarray(Z, float) * sc + lo

    def inverse_transform_covariance(self, C: np.ndarray, dims=None) -> np.ndarray:
        """diag(scale) C diag(scale): a covariance (..., d, d) back in original units."""
        _, sc = self._dims(dims)
        return np.asarray(C, float) * sc[:, None] * sc[None, :]

    def log_det_jacobian(self, dims=None) -> float:
        """sum_d log(1 / scale_d): log|dz/dx| of one sample (adds to a density of z to give one of x)."""
        _, sc = self._dims(dims)
        return float(-np.sum(np.log(sc)))

    def to_dict(self) -> dict:
        return {"kind": self.kind, "data_min": self.data_min_.tolist(), "scale": self.scale_.tolist()}

    @classmethod
    def from_dict(cls, d: dict, n_dims: int | None = None) -> "MinMaxScaler":
        shape = None if n_dims is None else (int(n_dims),)
        lo = as_array(d, "data_min", shape, "scaler")
        sc = as_array(d, "scale", lo.shape, "scaler")
        try:
            return cls(lo, sc)
        except DataError as exc:
            raise ModelFileError(f"scaler: {exc}") from None

    def __repr__(self) -> str:
        return f"MinMaxScaler(n_dims={None if self.data_min_ is None else self.n_dims})"
