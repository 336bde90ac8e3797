"""magarray: calibration of MEMS magnetometers and magnetometer arrays.

A thin binding of the C++ library (docs/python.md). numpy arrays in and out; each call
hands the whole batch to C++, so there is no per-sample Python loop.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Optional, Union

import numpy as np

from . import _magarray
from ._magarray import Status

__version__: str = _magarray.__version__

__all__ = [
    "AdaptiveKalmanFilter",
    "Bound",
    "Calibration",
    "ConsistentEstimator",
    "MagarrayError",
    "Simulation",
    "Status",
    "StreamSummary",
    "Summary",
    "calibrate",
    "crlb",
    "load_calibration",
    "simulate",
    "__version__",
]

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
    For an array, ``samples`` counts epochs and ``noise_sigma`` is per sensor, as in the
    program's file (the unified average of S sensors has sigma^2 / S).
    """

    status: Status
    method: str
    sensors: int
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
    #: the fit's refusals by reason, as the program's file counts them
    rejected_by_reason: dict = field(default_factory=dict)

    @property
    def rejected(self) -> int:
        """Samples not used, whatever the reason."""
        return self.non_finite + self.out_of_range + self.outlier + self.pinned + self.robust_outliers


class Calibration:
    """A calibration: m = Cinv (m_raw - b), with |m| = field_norm on the ellipsoid.

    ``R`` is the ellipsoid matrix, ``b`` the hard-iron offset (raw units), ``Cinv`` the
    symmetric root of R scaled to F. The arrays are read-only copies.

    ``method``, ``unit`` ("" when unknown), ``noise_sigma`` (per sensor, raw units, or None),
    ``sensors`` and ``field_norm_source`` are what the program's calibration file records;
    ``document`` is the whole file as a dict when the calibration was loaded from one
    (its ``accelerometer`` and ``alignment`` blocks among the rest), else None.
    """

    def __init__(
        self,
        R,
        b,
        Cinv,
        field_norm: float,
        summary: Union[Summary, "StreamSummary", None] = None,
        *,
        method: Optional[str] = None,
        unit: str = "",
        noise_sigma: Optional[float] = None,
        sensors: int = 1,
        field_norm_source: str = "given",
        noise_sigma_source: str = "",
    ):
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
        self.method = method if method is not None else (summary.method if summary else "given")
        self.unit = unit
        self.noise_sigma = noise_sigma
        self.sensors = int(sensors)
        self.field_norm_source = field_norm_source
        self.noise_sigma_source = noise_sigma_source or ("given" if noise_sigma is not None else "")
        self.document: Optional[dict] = None

    def apply(self, samples) -> np.ndarray:
        """The calibrated field of each raw sample: shape (3,) or (N, 3) in, the same out."""
        x = _as_array(samples, "samples")
        one = x.ndim == 1
        if x.ndim == 2 and x.shape == (0, 3):
            return np.empty((0, 3))
        rows = _as_samples(x.reshape(1, -1) if one else x, allow_nan=True, name="samples")
        out = _magarray.apply(self.R, self.b, self.Cinv, self.field_norm, rows)
        return out[0] if one else out

    def save(self, path: Union[str, os.PathLike], unit: Optional[str] = None) -> None:
        """Write the program's calibration file (docs/cli.md), by the program's own writer.

        unit: the data's magnetic unit ("uT", "mG", "G", "nT", ...), which ``magarray
        export`` needs; None keeps ``self.unit``. The file is checked by the program's
        reader first and written atomically: on any error an existing file is left as it was.
        A calibration loaded from a file is written back whole: its ``document``, edits
        included, checked by the reader like any file. Raises MagarrayError for what the
        reader refuses (an unknown unit among them) and OSError when the file cannot be
        written.
        """
        path = os.fspath(path)
        try:
            if self.document is not None:
                doc = dict(self.document)
                if unit is not None:
                    doc["unit"] = unit
                _magarray.write_calibration_json(path, json.dumps(doc))
                return
            unit = self.unit if unit is None else unit
            _magarray.write_calibration(
                path, self.R, self.b, self.Cinv, self.field_norm, unit, self._fit_record()
            )
        except ValueError as e:
            raise MagarrayError(str(e), Status.invalid_argument) from None

    def _fit_record(self):
        r = _magarray.FitRecord()
        r.method = self.method
        r.field_norm_source = self.field_norm_source
        r.sensors = self.sensors
        r.noise_sigma = self.noise_sigma
        r.noise_sigma_source = self.noise_sigma_source
        s = self.summary
        if isinstance(s, StreamSummary):
            rejected = sum(s.rejections.values())
            r.rows, r.used, r.rejected = s.count + rejected, s.count, rejected
            r.rejected_by_reason = dict(s.rejected_by_reason)
        elif s is not None:
            r.rows, r.used, r.rejected = s.samples, s.count, s.rejected
            r.rejected_by_reason = dict(s.rejected_by_reason)
            r.magnitude_rel_std = s.magnitude_rel_std
            r.coverage = s.coverage
            r.fit_condition = s.fit_condition
        return r

    def crlb(self, samples, noise_sigma: Optional[float] = None) -> "Bound":
        """The Cramer-Rao bound of (R, b) at this calibration for these raw samples: the
        least covariance any unbiased estimator can reach from them (docs/design.md §5).
        ``samples`` are the samples the calibration was fitted to: (N, 3), or an array's
        (N, S, 3) epochs, whose average was fitted. The directions are those of the
        calibrated samples. sigma is per sensor (per axis, raw units) and defaults to this
        calibration's ``noise_sigma``; the average of S sensors has sigma / sqrt(S)."""
        sigma = self.noise_sigma if noise_sigma is None else _positive(noise_sigma, "noise_sigma")
        if sigma is None:
            raise MagarrayError("crlb: no noise_sigma known; pass one", Status.invalid_argument)
        x = _as_samples(samples, allow_nan=False, name="samples", allow_array=True)
        if x.ndim == 3:
            if x.shape[1] != self.sensors:
                raise MagarrayError(
                    f"crlb: samples of {x.shape[1]} sensors for a calibration of {self.sensors}",
                    Status.size_mismatch,
                )
            x = x.mean(axis=1)
        m = self.apply(x)
        return crlb(np.linalg.inv(self.Cinv), self.field_norm, m,
                    noise_sigma=sigma / float(np.sqrt(self.sensors)))

    def __repr__(self) -> str:
        return f"Calibration(b={self.b.tolist()}, field_norm={self.field_norm:.6g})"


def load_calibration(path: Union[str, os.PathLike]) -> Calibration:
    """Read a calibration file written by ``magarray calibrate`` or :meth:`Calibration.save`.

    The program's own reader validates it; a malformed file raises MagarrayError naming
    the file and the JSON member (or line and column), as the program's exit 2 does, and a
    file that cannot be read raises OSError.
    """
    path = os.fspath(path)
    try:
        d = _magarray.read_calibration(path)
    except ValueError as e:
        raise MagarrayError(str(e), Status.invalid_argument) from None
    doc = json.loads(d["json"])
    c = Calibration(
        d["R"],
        d["b"],
        d["Cinv"],
        d["field_norm"],
        method=d["method"],
        unit=d["unit"],
        noise_sigma=d["noise_sigma"],
        sensors=d["sensors"],
        field_norm_source=doc.get("field_norm_source", ""),
        noise_sigma_source=doc.get("noise_sigma_source", ""),
    )
    c.document = doc
    return c


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _as_array(samples, name: str) -> np.ndarray:
    try:
        return np.asarray(samples)
    except Exception as e:  # ragged lists and the like
        raise MagarrayError(f"{name}: not an array of numbers ({e})", Status.invalid_argument) from None


def _as_samples(samples, allow_nan: bool, name: str, allow_array: bool = False) -> np.ndarray:
    """float64, C-contiguous (N, 3), or (N, S, 3) where allowed: numbers converted,
    anything else refused clearly."""
    x = _as_array(samples, name)
    if x.dtype.kind not in "iuf":  # bool, complex, strings and objects are not readings
        raise MagarrayError(
            f"{name}: dtype {x.dtype} is not a real number type (float or integer)",
            Status.invalid_argument,
        )
    if allow_array and x.ndim == 3:
        if x.shape[2] != 3 or x.shape[1] == 0:
            raise MagarrayError(
                f"{name}: shape {x.shape}, expected (N, S, 3) with S >= 1 sensors", Status.invalid_argument
            )
    elif x.ndim != 2 or x.shape[1] != 3:
        expected = "(N, 3), or (N, S, 3) for an array" if allow_array else "(N, 3)"
        raise MagarrayError(f"{name}: shape {x.shape}, expected {expected}", Status.invalid_argument)
    if x.shape[0] == 0:
        raise MagarrayError(f"{name}: no samples (shape {x.shape})", Status.too_few_samples)
    x = np.ascontiguousarray(x, dtype=np.float64)
    if not allow_nan:
        bad = ~np.isfinite(x.reshape(x.shape[0], -1)).all(axis=1)
        if bad.any():
            row = int(np.argmax(bad))
            raise MagarrayError(
                f"{name}: row {row} is not finite ({x[row].tolist()}); strict=False counts and "
                "skips such rows",
                Status.non_finite_sample,
            )
    return x


def _as_mounting(mounting, sensors: int) -> Optional[np.ndarray]:
    if mounting is None:
        return None
    m = _as_array(mounting, "mounting")
    if m.dtype.kind not in "iuf" or m.shape != (sensors, 3, 3):
        raise MagarrayError(
            f"mounting: expected {sensors} rotations of shape ({sensors}, 3, 3) (board -> sensor), "
            f"found dtype {m.dtype}, shape {m.shape}",
            Status.invalid_argument,
        )
    m = np.ascontiguousarray(m, dtype=np.float64)
    if not np.isfinite(m).all():
        raise MagarrayError("mounting: not finite", Status.invalid_argument)
    return m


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
    mounting=None,
) -> Calibration:
    """Calibrate raw magnetometer samples, as ``magarray calibrate`` does (docs/cli.md).

    samples: (N, 3) raw readings of one sensor, or (N, S, 3): N epochs of an array of S
        sensors (at most 64), fitted as the unified model (docs/arrays.md): each epoch's
        readings averaged, the average calibrated. Any real dtype (converted to float64).
    method: "consistent" (default), "ls" or "akf".
    field_norm: F in the samples' units; None keeps the raw scale (det Cinv = 1).
    noise_sigma: per-axis noise sigma, raw units, if known (consistent only); else estimated.
    sensor_range: full scale, raw units: samples at or beyond it are refused as saturated.
    strict: a non-finite row (an epoch with any non-finite reading) is an error; by
        default it is counted and skipped.
    mounting: for an array, the sensors' nominal mountings, (S, 3, 3) rotations from the
        board frame to each sensor's; None: all aligned with the board.

    Raises MagarrayError, carrying the library's Status, when the input is bad or the data
    do not determine a calibration (too few samples, weak excitation, ...).
    """
    if method not in _METHODS:
        raise MagarrayError(f"method: unknown method {method!r} ({', '.join(_METHODS)})", Status.invalid_argument)
    x = _as_samples(samples, allow_nan=not strict, name="samples", allow_array=True)
    if x.ndim == 2 and mounting is not None:
        raise MagarrayError("mounting: only for an array's (N, S, 3) samples", Status.invalid_argument)
    mounts = _as_mounting(mounting, x.shape[1]) if x.ndim == 3 else None
    F = 0.0 if field_norm is None else _positive(field_norm, "field_norm")
    sigma = None if noise_sigma is None else _positive(noise_sigma, "noise_sigma", allow_zero=True)
    rng = 0.0 if sensor_range is None else _positive(sensor_range, "sensor_range")
    try:
        if x.ndim == 3:
            d = _magarray.calibrate_array(x, mounts, method, F, sigma, rng)
        else:
            d = _magarray.calibrate(x, method, F, sigma, rng)
    except ValueError as e:
        raise MagarrayError(str(e), Status.invalid_argument) from None
    fields = {k: d[k] for k in Summary.__dataclass_fields__ if k in d}
    for k in ("sensors", "samples", "count", "non_finite", "out_of_range", "outlier", "pinned", "robust_outliers"):
        fields[k] = int(fields[k])
    summary = Summary(**fields)
    if summary.status != Status.ok:
        raise MagarrayError(
            f"calibration refused: {_magarray.status_text(summary.status)} "
            f"({summary.count} of {summary.samples} samples used)",
            summary.status,
            summary,
        )
    # sigma as the program's file records it: given, estimated, or the fit's residual.
    if sigma is not None:
        noise, source = sigma, "given"
    elif summary.noise_sigma is not None:
        noise, source = summary.noise_sigma, "estimated"
    elif summary.residual_sigma is not None:
        noise, source = summary.residual_sigma * float(np.sqrt(summary.sensors)), "residual"
    else:
        noise, source = None, ""
    return Calibration(
        d["R"],
        d["b"],
        d["Cinv"],
        d["field_norm"],
        summary,
        noise_sigma=noise,
        sensors=summary.sensors,
        field_norm_source="unit determinant" if field_norm is None else "given",
        noise_sigma_source=source,
    )


@dataclass(frozen=True)
class StreamSummary:
    """What a streaming estimator's solve() reports (docs/design.md §8).

    ``count``: samples accepted; ``rejections``: refused samples by reason
    (``non_finite``, ``out_of_range``, ``outlier``); ``covariance_b``: Cov(b), raw units^2,
    under the estimator's own model; ``noise_sigma``: the consistent estimator's sigma
    (given or estimated), ``lam``: the AKF's Lambda (raw units^4).
    """

    status: Status
    method: str
    count: int
    rejections: dict
    least_spread: float
    covariance_b: Optional[np.ndarray] = None
    noise_sigma: Optional[float] = None
    lam: Optional[float] = None
    #: the refusals by reason, as the program's file counts them
    rejected_by_reason: dict = field(default_factory=dict)
    #: noise_sigma was given (not estimated)
    noise_sigma_given: bool = False


class _Stream:
    """The library's streaming contract in Python: add, solve, count, rejections, save and
    restore (and merge where the estimator has it). Each add() is one call into C++."""

    _method = ""

    def __init__(self, core, unit_determinant: bool, sigma_given: bool = False):
        self._core = core
        self._unit_determinant = unit_determinant
        self._sigma_given = sigma_given

    def add(self, samples) -> int:
        """Feed samples in order: one (3,) or many (N, 3), any real dtype. Returns how many
        were accepted; the refused ones (NaN, saturated, outliers) are counted by reason in
        :meth:`rejections` and leave the estimator's state as it was."""
        x = _as_array(samples, "samples")
        if x.ndim == 1:
            x = x.reshape(1, -1)
        if x.ndim == 2 and x.shape == (0, 3):
            return 0
        rows = _as_samples(x, allow_nan=True, name="samples")
        return int(self._core.add(rows))

    @property
    def count(self) -> int:
        """Samples accepted so far."""
        return int(self._core.count())

    def rejections(self) -> dict:
        """Refused samples by reason: non_finite, out_of_range, outlier."""
        return {k: int(v) for k, v in self._core.rejections().items()}

    def _summary(self, d) -> StreamSummary:
        cov = d.get("covariance_b")
        var = d.get("noise_variance")
        return StreamSummary(
            status=d["status"],
            method=self._method,
            count=int(d["count"]),
            rejections=self.rejections(),
            least_spread=float(d["least_spread"]),
            covariance_b=None if cov is None else _frozen(np.array(cov)),
            noise_sigma=None if var is None else float(np.sqrt(max(var, 0.0))),
            lam=d.get("lambda"),
            rejected_by_reason=dict(d["rejected_by_reason"]),
            noise_sigma_given=self._sigma_given,
        )

    def solve(self) -> Calibration:
        """The calibration of the samples so far, with a :class:`StreamSummary`; raises
        MagarrayError (its status: too_few_samples, weak_excitation, ...) when the samples
        do not determine one yet."""
        d = self._core.solve(self._unit_determinant)
        summary = self._summary(d)
        if summary.status != Status.ok:
            raise MagarrayError(
                f"calibration refused: {_magarray.status_text(summary.status)} "
                f"({summary.count} samples accepted)",
                summary.status,
                summary,
            )
        return Calibration(
            d["R"],
            d["b"],
            d["Cinv"],
            d["field_norm"],
            summary,
            method=self._method,
            noise_sigma=summary.noise_sigma,
            field_norm_source="unit determinant" if self._unit_determinant else "given",
            noise_sigma_source=""
            if summary.noise_sigma is None
            else ("given" if summary.noise_sigma_given else "estimated"),
        )

    def calibration(self) -> Optional[Calibration]:
        """solve() as an optional: None while the samples do not determine a calibration."""
        try:
            return self.solve()
        except MagarrayError:
            return None

    def save(self) -> bytes:
        """The whole state, options included: the library's versioned, CRC-32 protected blob."""
        return self._core.save()

    def restore(self, blob: bytes) -> None:
        """Restore a state from save(). A damaged or foreign blob raises MagarrayError
        (corrupt_state, version_mismatch, size_mismatch) and leaves this estimator as it was."""
        if not isinstance(blob, (bytes, bytearray, memoryview)):
            raise MagarrayError("restore: expected bytes from save()", Status.invalid_argument)
        st = self._core.restore(bytes(blob))
        if st != Status.ok:
            raise MagarrayError(f"restore refused: {_magarray.status_text(st)}", st)

    def reset(self) -> None:
        """Forget every sample and the rejection counts; the options are kept."""
        self._core.reset()


def _options_error(e: ValueError) -> MagarrayError:
    text = str(e)
    status = Status.invalid_field_norm if "invalid field norm" in text else Status.invalid_argument
    return MagarrayError(text, status)


class ConsistentEstimator(_Stream):
    """The streaming consistent estimator (consistent.hpp): 35 monomial sums, O(1) memory,
    bias-corrected for the noise (docs/consistent.md).

    field_norm: F in the samples' units. Required: the estimator's checks (the weak-motion
        threshold, a fraction of F) are in its scale. When F is not known, give the field's
        rough size in the samples' units and ``unit_determinant=True``.
    noise_sigma: per-axis sigma, raw units, if known; else estimated from the data.
    sensor_range: full scale; samples at or beyond it are refused (out_of_range).
    unit_determinant: solve() keeps the raw scale (det Cinv = 1), as the program does with F
        unknown.
    """

    _method = "consistent"

    def __init__(self, field_norm: float, noise_sigma: Optional[float] = None,
                 sensor_range: Optional[float] = None, unit_determinant: bool = False):
        F = _positive(field_norm, "field_norm")
        sigma = None if noise_sigma is None else _positive(noise_sigma, "noise_sigma", allow_zero=True)
        rng = 0.0 if sensor_range is None else _positive(sensor_range, "sensor_range")
        try:
            core = _magarray.new_consistent(F, sigma, rng)
        except ValueError as e:
            raise _options_error(e) from None
        super().__init__(core, bool(unit_determinant), sigma is not None)

    def merge(self, other: "ConsistentEstimator") -> None:
        """Add another estimator's samples, as if they had followed this one's: equal to one
        pass over both streams up to rounding."""
        if not isinstance(other, ConsistentEstimator):
            raise MagarrayError("merge: expected a ConsistentEstimator", Status.invalid_argument)
        st = self._core.merge(other._core)
        if st != Status.ok:
            raise MagarrayError(f"merge refused: {_magarray.status_text(st)}", st)


class AdaptiveKalmanFilter(_Stream):
    """The paper's adaptive Kalman filter (akf.hpp), sample by sample.

    field_norm: F in the samples' units. Required: the filter's gates (a sample farther than
        8 F from its centre is an outlier) are in its scale. When F is not known, give the
        field's rough size in the samples' units and ``unit_determinant=True``.
    sensor_range: full scale (out_of_range refusals). outlier_gate: the innovation gate in
    standard deviations (default 10; 0: off). forgetting: the forgetting factor (1: none).
    unit_determinant: solve() keeps the raw scale (det Cinv = 1).
    """

    _method = "akf"

    def __init__(self, field_norm: float, sensor_range: Optional[float] = None,
                 outlier_gate: float = 10.0, forgetting: float = 1.0, unit_determinant: bool = False):
        F = _positive(field_norm, "field_norm")
        rng = 0.0 if sensor_range is None else _positive(sensor_range, "sensor_range")
        gate = _positive(outlier_gate, "outlier_gate", allow_zero=True)
        lam = _positive(forgetting, "forgetting")
        try:
            core = _magarray.new_akf(F, rng, gate, lam)
        except ValueError as e:
            raise _options_error(e) from None
        super().__init__(core, bool(unit_determinant))


@dataclass(frozen=True)
class Bound:
    """A Cramer-Rao bound of (R, b): ``covariance`` is 12x12 over [vec R (column-major); b],
    R dimensionless (F in raw units), b in raw units. ``rms_R`` and ``rms_b`` are the RMS
    of the paper's metrics e_R = |vec(R_hat - R)| and e_b = |b_hat - b| / F it allows."""

    covariance: np.ndarray
    field_norm: float

    @property
    def cov_R(self) -> np.ndarray:
        return self.covariance[:9, :9]

    @property
    def cov_b(self) -> np.ndarray:
        return self.covariance[9:, 9:]

    @property
    def rms_R(self) -> float:
        return float(np.sqrt(np.trace(self.cov_R)))

    @property
    def rms_b(self) -> float:
        return float(np.sqrt(np.trace(self.cov_b)) / self.field_norm)


def crlb(C, field_norm: float, directions, noise_sigma: Optional[float] = None,
         noise_covariance=None) -> Bound:
    """The Cramer-Rao bound of (vec R, b) for a sensor m_raw = C F u + b + noise seen from
    the body-frame field directions u (rows of ``directions``, any length: normalized), with
    per-axis noise sigma (``noise_sigma``) or a full covariance in the raw frame
    (``noise_covariance``, 3x3), raw units (crlb.hpp, docs/design.md §5). Raises
    MagarrayError when the bound does not exist: too few or too clustered directions, a
    singular C, a bad sigma."""
    try:
        Cm = np.array(C, dtype=np.float64).reshape(3, 3)
    except (TypeError, ValueError):
        raise MagarrayError("crlb: C must be 3x3", Status.invalid_argument) from None
    F = _positive(field_norm, "field_norm")
    if (noise_sigma is None) == (noise_covariance is None):
        raise MagarrayError("crlb: give one of noise_sigma and noise_covariance", Status.invalid_argument)
    sigma = None if noise_sigma is None else _positive(noise_sigma, "noise_sigma")
    cov = None
    if noise_covariance is not None:
        try:
            cov = np.array(noise_covariance, dtype=np.float64).reshape(3, 3)
        except (TypeError, ValueError):
            raise MagarrayError("crlb: noise_covariance must be 3x3", Status.invalid_argument) from None
    u = _as_samples(directions, allow_nan=False, name="directions")
    c = _magarray.crlb(Cm, F, sigma, cov, u)
    if c is None:
        raise MagarrayError(
            "crlb: no bound: the directions do not determine the ellipsoid (too few or too "
            "clustered), or C, F or the noise is not usable",
            Status.singular,
        )
    return Bound(_frozen(np.array(c)), F)


@dataclass(frozen=True)
class Simulation:
    """A run of the paper's scenario (sim/scenario.hpp), as ``magarray simulate`` writes it.

    ``readings``: (N, S, 3) raw readings of S sensors, mG; ``field_body``: (N, 3) the
    noise-free board-frame field, mG; ``t``: (N,) seconds. The truth: per sensor ``C``
    (S, 3, 3) soft iron, ``b`` (S, 3) hard iron, ``mounting`` (S, 3, 3) the true board-to-
    sensor rotation; the unified model's ``C_bar``, ``b_bar``, ``R_bar``; ``field_norm`` F.
    """

    readings: np.ndarray
    field_body: np.ndarray
    t: np.ndarray
    C: np.ndarray
    b: np.ndarray
    mounting: np.ndarray
    C_bar: np.ndarray
    b_bar: np.ndarray
    R_bar: np.ndarray
    field_nav: np.ndarray
    field_norm: float

    def sensor(self, i: int) -> np.ndarray:
        """Sensor i's (N, 3) readings (i = 0 is the paper's sensor #1)."""
        return self.readings[:, i, :]


def simulate(
    scenario: str = "paper",
    sensors: int = 32,
    samples: int = 3000,
    seed: int = 1,
    noise_sigma: float = 1.0,
    soft_iron_std: float = 0.0,
    mounting_std_deg: float = 0.1,
    tilt_amplitude_deg: float = 20.0,
    field_norm: float = 491.682,
    bias_std: float = 490.0,
    rate_hz: float = 50.0,
) -> Simulation:
    """The paper's scenario ("paper": +-20 deg tilt, one turn of yaw) or its full-sphere
    variant ("full-sphere"), with the program's defaults (``magarray simulate``, docs/cli.md):
    the same seed gives the same numbers as the program."""
    for name, v in (("sensors", sensors), ("samples", samples), ("seed", seed)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise MagarrayError(f"{name}: expected an integer, got {v!r}", Status.invalid_argument)
    if not 1 <= sensors <= 64:
        raise MagarrayError(f"sensors: {sensors}; 1 to 64", Status.invalid_argument)
    if samples < 1 or seed < 0:
        raise MagarrayError("samples must be at least 1 and seed non-negative", Status.invalid_argument)
    try:
        d = _magarray.simulate(scenario, int(sensors), int(samples), int(seed), float(noise_sigma),
                               float(soft_iron_std), float(mounting_std_deg), float(tilt_amplitude_deg),
                               float(field_norm), float(bias_std), float(rate_hz))
    except (TypeError, ValueError) as e:
        raise MagarrayError(str(e), Status.invalid_argument) from None
    return Simulation(**{k: (_frozen(np.asarray(v)) if k != "field_norm" else float(v)) for k, v in d.items()})
