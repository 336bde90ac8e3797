"""Raw magnetometer readings from flight logs: PX4 ULog (pyulog) and ArduPilot DataFlash
(pymavlink), ready for :func:`magarray.calibrate` (docs/python.md, "Log readers").

Both readers return a :class:`Log`: every magnetometer as a :class:`Sensor` of raw readings
(uncalibrated, the autopilot's board frame), and the accelerometers where the log has them.
``pyulog`` and ``pymavlink`` are imported only when a reader needs them
(``pip install magarray[logs]``).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple, Union

import numpy as np

from . import MagarrayError, Status

__all__ = ["Log", "Sensor", "read_dataflash", "read_log", "read_ulog"]

PathLike = Union[str, "os.PathLike[str]"]


@dataclass
class Sensor:
    """One sensor's readings in time order.

    ``t``: seconds since the autopilot booted; ``xyz``: (N, 3) readings in ``unit``;
    ``frame``: the axes they are in; ``instance``: the log's instance number;
    ``device_id``: the autopilot's device id (None when the log does not say);
    ``notes``: what the reader could not do for some rows (those rows are NaN).
    """

    name: str
    instance: int
    device_id: Optional[int]
    t: np.ndarray
    xyz: np.ndarray
    unit: str
    frame: str
    notes: List[str] = field(default_factory=list)


@dataclass
class Log:
    """What a log holds for calibration: ``magnetometers`` (raw) and ``accelerometers``,
    each a list of :class:`Sensor`; ``source`` is "px4-ulog" or "ardupilot-dataflash"."""

    source: str
    magnetometers: List[Sensor]
    accelerometers: List[Sensor]
    parameters: Dict[str, float] = field(default_factory=dict)


def _missing(module: str, exc: ImportError) -> MagarrayError:
    return MagarrayError(
        f"reading this log needs {module} (pip install 'magarray[logs]'): {exc}", Status.invalid_argument
    )


def _not_a_log(path: str, what: str, exc: Exception) -> MagarrayError:
    return MagarrayError(f"{path}: not a readable {what} ({type(exc).__name__}: {exc})", Status.invalid_argument)


# --- PX4 ULog -----------------------------------------------------------------------------

#: The ULog topic of the raw magnetometer: each driver publishes it in gauss, before any
#: calibration, in the frame of the board the chip sits on (the driver's chip rotation
#: applied), before PX4 turns it into the vehicle frame (SENS_BOARD_ROT for an internal
#: sensor, CAL_MAGn_ROT for an external one). vehicle_magnetometer is the calibrated,
#: selected field and is not read.
PX4_RAW_MAG_TOPIC = "sensor_mag"
PX4_RAW_ACCEL_TOPIC = "sensor_accel"


def read_ulog(path: PathLike) -> Log:
    """Every raw magnetometer (``sensor_mag``, gauss) and accelerometer (``sensor_accel``,
    m/s^2, the specific force) of a PX4 ULog, one :class:`Sensor` per topic instance.

    Raises MagarrayError when the file is not a ULog, or when it has no ``sensor_mag`` (PX4
    logs the calibrated ``vehicle_magnetometer`` by default: add ``sensor_mag`` to the
    logger's topics to record the raw readings).
    """
    path = os.fspath(path)
    try:
        from pyulog import ULog
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise _missing("pyulog", e) from None
    try:
        ulog = ULog(path, [PX4_RAW_MAG_TOPIC, PX4_RAW_ACCEL_TOPIC, "vehicle_magnetometer"])
    except Exception as e:  # pyulog raises several types for a damaged file
        raise _not_a_log(path, "PX4 ULog", e) from None

    def sensors(topic: str, unit: str) -> List[Sensor]:
        out = []
        for d in sorted((d for d in ulog.data_list if d.name == topic), key=lambda d: d.multi_id):
            cols = d.data
            stamp = cols["timestamp_sample"] if "timestamp_sample" in cols else cols["timestamp"]
            ids = np.unique(cols["device_id"]) if "device_id" in cols else np.array([])
            xyz = np.column_stack([cols["x"], cols["y"], cols["z"]]).astype(np.float64)
            out.append(
                Sensor(
                    name=f"{topic}[{d.multi_id}]",
                    instance=int(d.multi_id),
                    device_id=int(ids[0]) if len(ids) == 1 else None,
                    t=np.asarray(stamp, dtype=np.float64) * 1e-6,
                    xyz=xyz,
                    unit=unit,
                    frame="the sensor's board (driver's chip rotation applied), before "
                    "SENS_BOARD_ROT or CAL_MAGn_ROT",
                    notes=[] if len(ids) <= 1 else [f"device_id changes within the topic: {ids.tolist()}"],
                )
            )
        return out

    mags = sensors(PX4_RAW_MAG_TOPIC, "G")
    if not mags:
        has_cal = any(d.name == "vehicle_magnetometer" for d in ulog.data_list)
        raise MagarrayError(
            f"{path}: no {PX4_RAW_MAG_TOPIC} topic"
            + (
                " (only vehicle_magnetometer, which is already calibrated); add sensor_mag to the "
                "logger's topics to log the raw readings"
                if has_cal
                else ""
            ),
            Status.too_few_samples,
        )
    params = {k: float(v) for k, v in ulog.initial_parameters.items()}
    return Log("px4-ulog", mags, sensors(PX4_RAW_ACCEL_TOPIC, "m/s^2"), params)


# --- ArduPilot DataFlash ------------------------------------------------------------------

#: ArduPilot's range for COMPASS_SCALE: outside it the scale factor is not applied
#: (Compass::have_scale_factor, with CompassCalibrator's COMPASS_MAX_SCALE_FACTOR 1.5).
ARDUPILOT_SCALE_RANGE = (1.0 / 1.5, 1.5)


def _compass_suffix(n: int) -> str:
    return "" if n == 0 else str(n + 1)


def _state_of_priority(params: Dict[str, float], i: int) -> int:
    """The parameter set (COMPASS_..., COMPASS_...2, ...3) of the compass logged as instance i:
    the one whose COMPASS_DEV_ID<n> is COMPASS_PRIO<i+1>_ID when the log has both, else i."""
    prio = params.get(f"COMPASS_PRIO{i + 1}_ID")
    if prio:
        for n in range(3):
            if params.get(f"COMPASS_DEV_ID{_compass_suffix(n)}") == prio:
                return n
    return i


def _correction(params: Dict[str, float], n: int) -> Tuple[np.ndarray, float]:
    """ArduPilot's soft-iron matrix and scale factor of parameter set n (docs/python.md):
    field = M (k (raw + offsets)) + motor offsets."""
    s = _compass_suffix(n)
    dia = np.array([params.get(f"COMPASS_DIA{s}_{a}", 0.0) for a in "XYZ"])
    odi = np.array([params.get(f"COMPASS_ODI{s}_{a}", 0.0) for a in "XYZ"])
    if not dia.any():
        dia = np.ones(3)  # ArduPilot's rule: all-zero diagonals mean none
    M = np.array([[dia[0], odi[0], odi[1]], [odi[0], dia[1], odi[2]], [odi[1], odi[2], dia[2]]])
    k = params.get(f"COMPASS_SCALE{s}", 0.0)
    lo, hi = ARDUPILOT_SCALE_RANGE
    return M, (k if lo <= k <= hi else 1.0)


def read_dataflash(path: PathLike) -> Log:
    """Every magnetometer of an ArduPilot DataFlash log (``.bin``), with the calibration
    that ArduPilot applied to the logged ``MAG`` messages undone, and the accelerometers
    (``IMU``, m/s^2, as logged: already calibrated by ArduPilot's INS_ACC* parameters).

    ``MAG`` holds the corrected field, field = M (k (raw + ofs)) + mot, in milligauss,
    truncated to int16. The offsets ``ofs`` are ``COMPASS_OFS*`` (the message's own
    ``OfsX..Z``, truncated, when the parameters are not in the log), M comes from
    ``COMPASS_DIA*`` and ``COMPASS_ODI*`` and k from ``COMPASS_SCALE*``, as the ``PARM``
    messages set them before each row (rows logged before the parameters take their first
    logged values). The raw readings are M^-1 field / k - ofs, in the board frame after
    ArduPilot's orientation (COMPASS_ORIENT*, AHRS_ORIENTATION), to the log's precision: the
    field's truncation, up to 1 mG per axis, times |M^-1|/k.

    Rows with motor compensation active (``MOX..MOZ`` nonzero) are NaN and said in
    ``notes``: each logged field averages samples compensated with the throttle or current
    of their own instant, and the message holds only the last compensation, so the raw
    readings of those rows cannot be recovered.
    """
    path = os.fspath(path)
    try:
        from pymavlink import DFReader
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise _missing("pymavlink", e) from None
    try:
        reader = DFReader.DFReader_binary(path, zero_time_base=False)
    except Exception as e:
        raise _not_a_log(path, "ArduPilot DataFlash log", e) from None

    params: Dict[str, float] = {}
    version = 0  # bumped whenever a COMPASS_ parameter changes
    snapshots: Dict[int, Dict[str, float]] = {0: {}}
    mag_rows: Dict[int, list] = {}
    imu_rows: Dict[int, list] = {}
    wanted = ["PARM", "MAG", "MAG2", "MAG3", "IMU", "IMU2", "IMU3"]
    while True:
        m = reader.recv_match(type=wanted)
        if m is None:
            break
        kind = m.get_type()
        if kind == "PARM":
            name, value = str(m.Name), float(m.Value)
            if params.get(name) != value:
                params[name] = value
                if name.startswith("COMPASS_"):
                    version += 1
                    snapshots[version] = dict(params)
        elif kind.startswith("MAG"):
            i = int(getattr(m, "I", 0 if kind == "MAG" else int(kind[3:]) - 1))
            mag_rows.setdefault(i, []).append(
                (m.TimeUS, m.MagX, m.MagY, m.MagZ, m.OfsX, m.OfsY, m.OfsZ, m.MOX, m.MOY, m.MOZ, version)
            )
        else:
            i = int(getattr(m, "I", 0 if kind == "IMU" else int(kind[3:]) - 1))
            imu_rows.setdefault(i, []).append((m.TimeUS, m.AccX, m.AccY, m.AccZ))
    if not mag_rows:
        raise MagarrayError(f"{path}: no MAG messages (no magnetometer logged)", Status.too_few_samples)
    # Rows logged before a parameter's first PARM message take that first value: ArduPilot
    # interleaves its startup parameter dump with the other messages.
    first: Dict[str, float] = {}
    for v in sorted(snapshots):
        for name, value in snapshots[v].items():
            first.setdefault(name, value)
    effective = {v: {**first, **snap} for v, snap in snapshots.items()}

    mags = []
    for i in sorted(mag_rows):
        a = np.array(mag_rows[i], dtype=np.float64)
        field_mg, ofs, mot, ver = a[:, 1:4], a[:, 4:7], a[:, 7:10], a[:, 10].astype(int)
        raw = np.full_like(field_mg, np.nan)
        notes = []
        for v in np.unique(ver):
            p = effective[int(v)]
            n = _state_of_priority(p, i)
            rows = ver == v
            # The parameter set must be this compass's: the logged offsets are its COMPASS_OFS*
            # truncated to int16 mG. Otherwise its DIA/ODI/SCALE would be another compass's.
            ofs_param = [p.get(f"COMPASS_OFS{_compass_suffix(n)}_{a}") for a in "XYZ"]
            offsets = ofs[rows]
            if None not in ofs_param:
                exact = np.array(ofs_param)
                if np.abs(ofs[rows] - np.trunc(exact)).max() > 0.5:
                    notes.append(
                        f"{int(rows.sum())} rows: the logged offsets differ from "
                        f"COMPASS_OFS{_compass_suffix(n)}: which parameters belong to this compass "
                        "is unknown, so its rows are NaN"
                    )
                    continue
                offsets = np.broadcast_to(exact, offsets.shape)
            else:
                notes.append(
                    f"{int(rows.sum())} rows: no COMPASS_OFS{_compass_suffix(n)} in the log; the "
                    "logged offsets OfsX..Z (truncated to 1 mG) are used"
                )
            M, k = _correction(p, n)
            raw[rows] = np.linalg.solve(M, field_mg[rows].T).T / k - offsets
        compensated = np.any(mot != 0, axis=1)
        raw[compensated] = np.nan
        if compensated.any():
            notes.append(
                f"{int(compensated.sum())} of {len(a)} rows have motor compensation active "
                "(MOX..MOZ nonzero): their raw readings cannot be recovered and are NaN (the logged "
                "field averages samples compensated at their own instants)"
            )
        p = effective[int(ver[-1])]
        dev = p.get(f"COMPASS_DEV_ID{_compass_suffix(_state_of_priority(p, i))}")
        mags.append(
            Sensor(
                name=f"MAG[{i}]",
                instance=i,
                device_id=int(dev) if dev else None,
                t=a[:, 0] * 1e-6,
                xyz=raw,
                unit="mG",
                frame="board FRD (x forward, y right, z down), after COMPASS_ORIENT/AHRS_ORIENTATION",
                notes=notes,
            )
        )
    accs = []
    for i in sorted(imu_rows):
        a = np.array(imu_rows[i], dtype=np.float64)
        accs.append(
            Sensor(
                name=f"IMU[{i}]",
                instance=i,
                device_id=None,
                t=a[:, 0] * 1e-6,
                xyz=a[:, 1:4],
                unit="m/s^2",
                frame="board FRD (x forward, y right, z down)",
                notes=["as logged: already calibrated by ArduPilot (INS_ACCOFFS, INS_ACCSCAL)"],
            )
        )
    return Log("ardupilot-dataflash", mags, accs, params)


def read_log(path: PathLike) -> Log:
    """:func:`read_ulog` or :func:`read_dataflash`, chosen by the file's first bytes."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            head = f.read(7)
    except OSError as e:
        raise MagarrayError(f"{path}: cannot open file for reading ({e.strerror})", Status.invalid_argument) from None
    if head == b"ULog\x01\x12\x35":
        return read_ulog(path)
    if head[:2] == b"\xa3\x95":
        return read_dataflash(path)
    raise MagarrayError(
        f"{path}: neither a PX4 ULog nor an ArduPilot DataFlash log (first bytes {head!r})",
        Status.invalid_argument,
    )
