"""Small logs in the autopilots' real formats, for the readers' round trips.

pyulog writes a ULog only from one it has read, and pymavlink writes no DataFlash log, so
these write the bytes from the formats' documentation: the ULog file format (PX4 developer
guide, "ULog File Format") and ArduPilot's DataFlash (FMT-described binary messages).
"""
import struct

# --- ULog ---------------------------------------------------------------------------------

_ULOG_TYPES = {"uint64_t": "Q", "uint32_t": "I", "float": "f", "uint8_t": "B"}

SENSOR_MAG = [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"), ("uint32_t", "device_id"),
              ("float", "x"), ("float", "y"), ("float", "z"), ("float", "temperature"),
              ("uint32_t", "error_count")]
SENSOR_ACCEL = [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"), ("uint32_t", "device_id"),
                ("float", "x"), ("float", "y"), ("float", "z"), ("float", "temperature"),
                ("uint32_t", "error_count")]
VEHICLE_MAG = [("uint64_t", "timestamp"), ("uint32_t", "device_id"), ("float", "x"), ("float", "y"),
               ("float", "z")]


def _ulog_msg(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def write_ulog(path, topics):
    """topics: list of (name, fields, multi_id, rows); rows are tuples in field order."""
    out = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0))
    out += _ulog_msg("B", bytes(16) + struct.pack("<3Q", 0, 0, 0))  # flag bits: none
    seen = set()
    for name, fields, _, _ in topics:
        if name not in seen:
            seen.add(name)
            text = name + ":" + "".join(f"{t} {n};" for t, n in fields)
            out += _ulog_msg("F", text.encode())
    for msg_id, (name, _, multi_id, _) in enumerate(topics):
        out += _ulog_msg("A", struct.pack("<BH", multi_id, msg_id) + name.encode())
    for msg_id, (_, fields, _, rows) in enumerate(topics):
        fmt = "<" + "".join(_ULOG_TYPES[t] for t, _ in fields)
        for row in rows:
            out += _ulog_msg("D", struct.pack("<H", msg_id) + struct.pack(fmt, *row))
    with open(path, "wb") as f:
        f.write(out)


# --- DataFlash ----------------------------------------------------------------------------

_FMT_ID = 0x80
_FORMATS = {
    # name: (id, format characters, columns)
    "PARM": (64, "QNf", "TimeUS,Name,Value"),
    "MAG": (65, "QBhhhhhhhhhBI", "TimeUS,I,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOX,MOY,MOZ,Health,S"),
    "IMU": (66, "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
}
_DF_STRUCT = {"Q": "Q", "B": "B", "h": "h", "I": "I", "f": "f", "N": "16s", "n": "4s", "Z": "64s"}


def _df_struct(chars: str) -> str:
    return "<" + "".join(_DF_STRUCT[c] for c in chars)


def _df_msg(msg_id: int, chars: str, values) -> bytes:
    values = [v.encode() if isinstance(v, str) else v for v in values]
    return bytes([0xA3, 0x95, msg_id]) + struct.pack(_df_struct(chars), *values)


def write_dataflash(path, params, mags, imus=()):
    """params: [(time_us, name, value)]; mags: [(time_us, instance, field3, ofs3, mot3)] with
    the field, offsets and motor offsets as int16 mG; imus: [(time_us, instance, acc3)]."""
    out = bytearray()
    fmt_chars = "BBnNZ"
    out += _df_msg(_FMT_ID, fmt_chars, [_FMT_ID, 89, "FMT", fmt_chars, "Type,Length,Name,Format,Columns"])
    for name, (msg_id, chars, cols) in _FORMATS.items():
        length = 3 + struct.calcsize(_df_struct(chars))
        out += _df_msg(_FMT_ID, fmt_chars, [msg_id, length, name, chars, cols])
    items = [(t, _df_msg(64, "QNf", [t, name, value])) for t, name, value in params]
    for t, i, f, o, mo in mags:
        items.append((t, _df_msg(65, _FORMATS["MAG"][1], [t, i, *f, *o, *mo, 1, 0])))
    for t, i, acc in imus:
        items.append((t, _df_msg(66, _FORMATS["IMU"][1], [t, i, 0.0, 0.0, 0.0, *acc])))
    items.sort(key=lambda x: x[0])
    for _, b in items:
        out += b
    with open(path, "wb") as f:
        f.write(out)
