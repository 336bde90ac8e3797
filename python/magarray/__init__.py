"""magarray: calibration of MEMS magnetometers and magnetometer arrays.

A thin binding of the C++ library (docs/python.md). numpy arrays in and out; each call
hands the whole batch to C++, so there is no per-sample Python loop.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from . import _magarray
from ._magarray import Status

__version__: str = _magarray.__version__

__all__ = ["Calibration", "MagarrayError", "Status", "Summary", "calibrate", "__version__"]

_METHODS = ("consistent", "ls", "akf")


class MagarrayError(ValueError):
    """Every refusal of magarray: bad input, or a calibration the data does not determine.

    ``status`` is the library's reason (a :class:`Status`); ``summary`` is the
    :class:`Summary` of the fit when one ran, else None.
    """

    def __init__(self, message: str, status: Status, summary: Optional["Summary"] = None):
        super().__init__(message)
        self.status = status
        self.summary = summary


@dataclass(frozen=True)
class Summary:
    """What the fit found: the counts and quality figures the program prints (docs/cli.md).

    Units are the samples' (raw units). ``coverage`` is the share of 288 equal-area
    direction bins visited; ``magnitude_rel_std`` the relative std of |m| after calibration.
    """

    status: Status
    method: str
    samples: int
    count: int
    non_finite: int
    out_of_range: int
    outlier: int
    pinned: int
    robust_outliers: int
    robust_sigma: Optional[float]
    fit_field_norm: float
    noise_sigma: Optional[float]
    least_spread: float
    condition: float
    magnitude_rel_std: Optional[float] = None
    magnitude_rms_error: Optional[float] = None
    coverage: Optional[float] = None
    fit_condition: Optional[float] = None
    residual_sigma: Optional[float] = None

    @property
    def rejected(self) -> int:
        """Samples not used, whatever the reason."""
        return self.non_finite + self.out_of_range + self.outlier + self.pinned + self.robust_outliers


class Calibration:
    """A calibration: m = Cinv (m_raw - b), with |m| = field_norm on the ellipsoid.

    ``R`` is the ellipsoid matrix, ``b`` the hard-iron offset (raw units), ``Cinv`` the
    symmetric root of R scaled to F. The arrays are read-only copies.
    """

    def __init__(self, R, b, Cinv, field_norm: float, summary: Optional[Summary] = None):
        try:
            self.R = _frozen(np.array(R, dtype=np.float64).reshape(3, 3))
            self.b = _frozen(np.array(b, dtype=np.float64).reshape(3))
            self.Cinv = _frozen(np.array(Cinv, dtype=np.float64).reshape(3, 3))
        except (TypeError, ValueError) as e:
            raise MagarrayError(
                f"Calibration: R and Cinv must be 3x3 and b 3 numbers ({e})", Status.invalid_argument
            ) from None
        self.field_norm = _positive(field_norm, "field_norm")
        self.summary = summary

    def apply(self, samples) -> np.ndarray:
        """The calibrated field of each raw sample: shape (3,) or (N, 3) in, the same out."""
        x = _as_array(samples, "samples")
        one = x.ndim == 1
        if x.ndim == 2 and x.shape == (0, 3):
            return np.empty((0, 3))
        rows = _as_samples(x.reshape(1, -1) if one else x, allow_nan=True, name="samples")
        out = _magarray.apply(self.R, self.b, self.Cinv, self.field_norm, rows)
        return out[0] if one else out

    def __repr__(self) -> str:
        return f"Calibration(b={self.b.tolist()}, field_norm={self.field_norm:.6g})"


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _as_array(samples, name: str) -> np.ndarray:
    try:
        return np.asarray(samples)
    except Exception as e:  # ragged lists and the like
        raise MagarrayError(f"{name}: not an array of numbers ({e})", Status.invalid_argument) from None


def _as_samples(samples, allow_nan: bool, name: str) -> np.ndarray:
    """float64, C-contiguous (N, 3): numbers converted, anything else refused clearly."""
    x = _as_array(samples, name)
    if x.dtype.kind not in "iuf":  # bool, complex, strings and objects are not readings
        raise MagarrayError(
            f"{name}: dtype {x.dtype} is not a real number type (float or integer)",
            Status.invalid_argument,
        )
    if x.ndim == 3:
        raise MagarrayError(
            f"{name}: shape {x.shape}: arrays of sensors (N, S, 3) are not bound yet; "
            "pass the unified average or one sensor's (N, 3) samples",
            Status.invalid_argument,
        )
    if x.ndim != 2 or x.shape[1] != 3:
        raise MagarrayError(f"{name}: shape {x.shape}, expected (N, 3)", Status.invalid_argument)
    if x.shape[0] == 0:
        raise MagarrayError(f"{name}: no samples (shape {x.shape})", Status.too_few_samples)
    x = np.ascontiguousarray(x, dtype=np.float64)
    if not allow_nan:
        bad = ~np.isfinite(x).all(axis=1)
        if bad.any():
            row = int(np.argmax(bad))
            raise MagarrayError(
                f"{name}: row {row} is not finite ({x[row].tolist()}); strict=False counts and "
                "skips such rows",
                Status.non_finite_sample,
            )
    return x


def _positive(value, name: str, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise MagarrayError(f"{name}: {value!r} is not a number", Status.invalid_argument) from None
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise MagarrayError(f"{name}: {v} must be finite and positive", Status.invalid_argument)
    return v


def calibrate(
    samples,
    method: str = "consistent",
    field_norm: Optional[float] = None,
    noise_sigma: Optional[float] = None,
    sensor_range: Optional[float] = None,
    strict: bool = False,
) -> Calibration:
    """Calibrate raw magnetometer samples, as ``magarray calibrate`` does (docs/cli.md).

    samples: (N, 3) raw readings of one sensor, any real dtype (converted to float64).
    method: "consistent" (default), "ls" or "akf".
    field_norm: F in the samples' units; None keeps the raw scale (det Cinv = 1).
    noise_sigma: per-axis noise sigma, raw units, if known (consistent only); else estimated.
    sensor_range: full scale, raw units: samples at or beyond it are refused as saturated.
    strict: a non-finite row is an error; by default it is counted and skipped.

    Raises MagarrayError, carrying the library's Status, when the input is bad or the data
    do not determine a calibration (too few samples, weak excitation, ...).
    """
    if method not in _METHODS:
        raise MagarrayError(f"method: unknown method {method!r} ({', '.join(_METHODS)})", Status.invalid_argument)
    x = _as_samples(samples, allow_nan=not strict, name="samples")
    F = 0.0 if field_norm is None else _positive(field_norm, "field_norm")
    sigma = None if noise_sigma is None else _positive(noise_sigma, "noise_sigma", allow_zero=True)
    rng = 0.0 if sensor_range is None else _positive(sensor_range, "sensor_range")
    d = _magarray.calibrate(x, method, F, sigma, rng)
    fields = {k: d[k] for k in Summary.__dataclass_fields__ if k in d}
    for k in ("samples", "count", "non_finite", "out_of_range", "outlier", "pinned", "robust_outliers"):
        fields[k] = int(fields[k])
    summary = Summary(**fields)
    if summary.status != Status.ok:
        raise MagarrayError(
            f"calibration refused: {_magarray.status_text(summary.status)} "
            f"({summary.count} of {summary.samples} samples used)",
            summary.status,
            summary,
        )
    return Calibration(d["R"], d["b"], d["Cinv"], d["field_norm"], summary)
