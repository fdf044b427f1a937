"""Readers of gyro logs: Gyroflow ``.gcsv``, Sensor Logger CSV, plain CSV, embedded camera telemetry.

Every reader returns ``(t (N,) seconds, rate (N, 3) rad/s in the IMU frame, orientation, format,
info)``; the checks (numbers, NaN, strictly increasing time, enough samples) name the line of
the file they fail on. Embedded telemetry (GoPro GPMF, Sony, Insta360, DJI, ... ) is read with the
``telemetry-parser`` package, whose ``normalized_imu`` already applies the camera's IMU
orientation, so those logs carry the orientation ``XYZ``.
"""
from __future__ import annotations

import csv
import math
import re
from pathlib import Path

import numpy as np

from ..errors import InputError, MissingAssetError

GYRO_UNITS = ("rad/s", "deg/s")
MIN_SAMPLES = 10
MIN_DURATION_S = 0.5
TEXT_SUFFIXES = (".gcsv", ".csv", ".txt")
_TIME_SCALES = {"": 1.0, "s": 1.0, "sec": 1.0, "seconds": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
_DEG_HINT = re.compile(r"deg|dps|°")
_RAD_HINT = re.compile(r"rad")


def read_log(path, units: str | None = None):
    """Dispatch on the content of ``path``; returns (t, rate, orientation, format, info)."""
    path = Path(path)
    if not path.is_file():
        raise MissingAssetError(f"gyro log not found: {path}")
    if units is not None and units not in GYRO_UNITS:
        raise InputError(f"gyro units must be one of {', '.join(GYRO_UNITS)}, got '{units}'")
    head = path.open("rb").read(64)
    if path.suffix.lower() not in TEXT_SUFFIXES and not _looks_like_text(head):
        return read_telemetry(path)
    lines = path.read_text(encoding="utf-8-sig", errors="replace").splitlines()
    if not lines:
        raise InputError(f"{path}: the file is empty")
    first = lines[0].strip().upper()
    if first in ("GYROFLOW IMU LOG", "CAMERA IMU LOG"):
        return read_gcsv(path, lines, units)
    return read_csv_table(path, lines, units)


# ------------------------------------------------------------------------------------ .gcsv


def read_gcsv(path: Path, lines: list[str], units: str | None):
    """Gyroflow's text log: header lines ``key,value``, then ``t,gx,gy,gz[,ax,...]`` and rows."""
    meta: dict[str, str] = {}
    header_line = None
    for number, line in enumerate(lines[1:], start=2):
        cells = [c.strip() for c in line.split(",")]
        if cells and cells[0].lower() == "t":
            header_line = number
            break
        if len(cells) >= 2 and cells[0]:
            meta[cells[0].lower()] = ",".join(cells[1:])
        elif line.strip():
            raise InputError(f"{path}, line {number}: expected 'key,value' metadata or the "
                                  f"'t,gx,gy,gz' header, got {line.strip()[:60]!r}")
    if header_line is None:
        raise InputError(f"{path}: no 't,gx,gy,gz' header line after the metadata")
    columns = [c.strip().lower() for c in lines[header_line - 1].split(",")]
    if columns[:4] != ["t", "gx", "gy", "gz"]:
        raise InputError(f"{path}, line {header_line}: the header must start with t,gx,gy,gz, "
                              f"got {','.join(columns)}")
    tscale = _meta_number(path, meta, "tscale", 1.0)
    gscale = _meta_number(path, meta, "gscale", 1.0)
    orientation = meta.get("orientation", "XYZ").strip() or "XYZ"
    check_orientation(orientation, f"{path}: orientation")
    rows, numbers = _numeric_rows(path, lines, header_line, columns, [0, 1, 2, 3])
    t = rows[:, 0] * tscale
    rate = rows[:, 1:4] * gscale
    if units == "deg/s":  # gscale normally gives rad/s; a user may say otherwise
        rate = np.radians(rate)
    _check_series(path, t, rate, numbers)
    info = {"tscale": tscale, "gscale": gscale,
            **{k: meta[k] for k in ("id", "version", "vendor", "videofilename") if k in meta}}
    if all(c in columns for c in ("ax", "ay", "az")):   # accelerometer: gravity for the world stage
        acc_rows, _ = _numeric_rows(path, lines, header_line, columns, [columns.index(c) for c in ("ax", "ay", "az")])
        if len(acc_rows) == len(t) and np.all(np.isfinite(acc_rows)):
            info["accel"] = acc_rows * _meta_number(path, meta, "ascale", 1.0)
    return t, rate, orientation, "gcsv", info


def _meta_number(path, meta, key, default):
    if key not in meta:
        return default
    try:
        value = float(meta[key])
    except ValueError:
        raise InputError(f"{path}: metadata '{key}' is not a number: {meta[key]!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise InputError(f"{path}: metadata '{key}' must be a positive number, got {meta[key]}")
    return value


# ------------------------------------------------------------------------- CSV tables (phones)


def read_csv_table(path: Path, lines: list[str], units: str | None):
    """Sensor Logger (Android ``time,seconds_elapsed,z,y,x``; iOS ``...GyroX..Z``) or a plain CSV
    ``time,gx,gy,gz`` (a header is optional for plain four-column files)."""
    dialect_delim = ";" if lines[0].count(";") > lines[0].count(",") else ","
    raw = next(csv.reader([lines[0]], delimiter=dialect_delim))
    columns = [c.strip() for c in raw]
    if all(_is_number(c) for c in columns):
        if len(columns) != 4:
            raise InputError(f"{path}, line 1: a CSV without header must have exactly 4 columns "
                                  f"(time, gx, gy, gz), found {len(columns)}")
        layout = _Layout("plain", [0, 1, 2, 3], 1.0, None, [])
        header_line = 0
        columns = ["time", "gx", "gy", "gz"]
    else:
        layout = _identify(path, columns)
        header_line = 1
    rows, numbers = _numeric_rows(path, lines, header_line, columns, layout.indices, dialect_delim)
    t = rows[:, 0] * layout.time_scale
    rate = rows[:, 1:4]
    rate_units = units or layout.units
    info = {"ignored_columns": layout.ignored}
    if rate_units is None:
        # No unit anywhere: radians unless the values are beyond any gyro's range in rad/s.
        rate_units = "deg/s" if np.nanmax(np.abs(rate)) > 35.0 else "rad/s"
        info["units_guessed"] = True
    if rate_units == "deg/s":
        rate = np.radians(rate)
    info["units"] = rate_units
    if t.size > 1 and layout.kind == "plain" and np.median(np.diff(t)) > 0.5:
        raise InputError(f"{path}: samples are {np.median(np.diff(t)):.3g} time units apart; "
                              f"if time is in ms/us/ns, name the column time_ms / time_us / time_ns")
    t = t - t[0] if layout.kind == "sensorlogger-android-epoch" else t
    _check_series(path, t, rate, numbers)
    return t, rate, "XYZ", layout.kind, info


class _Layout:
    def __init__(self, kind, indices, time_scale, units, ignored):
        self.kind, self.indices, self.time_scale = kind, indices, time_scale
        self.units, self.ignored = units, ignored


def _identify(path, columns: list[str]) -> _Layout:
    """Find the time and the three gyro columns by name; say what was expected otherwise."""
    low = [c.lower().replace(" ", "") for c in columns]

    def find(*names):
        for name in names:
            for i, col in enumerate(low):
                if re.fullmatch(name, col):
                    return i
        return None

    # iOS layouts: GyroX / gyro_x / rotationRateX
    gx, gy, gz = (find(rf"gyro_?{a}(\(.*\)|\[.*\])?", rf"rotationrate_?{a}") for a in "xyz")
    kind = "sensorlogger-ios" if None not in (gx, gy, gz) else None
    if kind is None:  # plain: gx, gy, gz (with optional unit suffixes)
        gx, gy, gz = (find(rf"g{a}([_\[(].*)?", rf"w{a}([_\[(].*)?", rf"omega_?{a}") for a in "xyz")
        kind = "plain" if None not in (gx, gy, gz) else None
    if kind is None:  # Android Sensor Logger Gyroscope.csv: time,seconds_elapsed,z,y,x
        gx, gy, gz = (find(a) for a in "xyz")
        kind = "sensorlogger-android" if None not in (gx, gy, gz) else None
    if kind is None:
        raise InputError(f"{path}, line 1: unknown columns {','.join(columns)}; expected a gyro "
                              f"log with time and gx,gy,gz (plain), x,y,z (Sensor Logger Android) or "
                              f"GyroX..Z (iOS) columns")
    time_scale, ti = 1.0, None
    if kind == "sensorlogger-android":
        ti = find("seconds_elapsed")
        if ti is None:
            ti = find("time")
            time_scale, kind = 1e-9, "sensorlogger-android-epoch"
    if ti is None:
        for i, col in enumerate(low):
            m = re.fullmatch(r"(t|time|timestamp|samplingtime|seconds|sec)(?:[_\[(]?(s|sec|ms|us|ns)[\])]?)?", col)
            if m:
                ti, time_scale = i, _TIME_SCALES[m.group(2) or ""]
                break
    if ti is None:
        raise InputError(f"{path}, line 1: no time column among {','.join(columns)} "
                              f"(expected t, time, timestamp, SamplingTime or seconds_elapsed)")
    gyro_names = " ".join(low[i] for i in (gx, gy, gz))
    units = "deg/s" if _DEG_HINT.search(gyro_names) else ("rad/s" if _RAD_HINT.search(gyro_names) else None)
    if kind.startswith("sensorlogger") and units is None:
        units = "rad/s"  # both apps export rad/s
    used = {ti, gx, gy, gz}
    ignored = [columns[i] for i in range(len(columns)) if i not in used]
    return _Layout(kind, [ti, gx, gy, gz], time_scale, units, ignored)


# ------------------------------------------------------------------------- embedded telemetry


def read_telemetry(path: Path):
    """Gyro samples embedded in a camera file (GoPro, Sony, Insta360, DJI, BRAW, ...)."""
    try:
        import telemetry_parser
    except ImportError as exc:
        raise MissingAssetError("reading gyro data embedded in camera files needs the "
                                "'telemetry-parser' package (pip install telemetry-parser)") from exc
    try:
        parser = telemetry_parser.Parser(str(path))
        samples = parser.normalized_imu()
    except Exception as exc:  # the Rust parser raises plain Exceptions with its own message
        raise InputError(f"{path}: no readable gyro telemetry ({exc})") from exc
    samples = [s for s in samples if s.get("gyro") is not None]
    if len(samples) < MIN_SAMPLES:
        raise InputError(f"{path}: the file holds {len(samples)} gyro samples; this camera or "
                              f"mode may not record motion data (need at least {MIN_SAMPLES})")
    t = np.array([s["timestamp_ms"] for s in samples], np.float64) * 1e-3
    rate = np.radians(np.array([s["gyro"] for s in samples], np.float64))
    _check_series(path, t, rate, np.arange(1, len(t) + 1), what="sample")
    info = {"camera": str(getattr(parser, "camera", "")), "model": str(getattr(parser, "model", "")),
            "embedded": True}
    return t, rate, "XYZ", "telemetry", info


# ------------------------------------------------------------------------- shared checks


def check_orientation(orientation: str, where: str = "orientation") -> str:
    """Validate a Gyroflow orientation string such as ``YxZ`` (lowercase = inverted axis)."""
    if (not isinstance(orientation, str) or len(orientation) != 3
            or sorted(orientation.lower()) != ["x", "y", "z"]):
        raise InputError(f"{where}: '{orientation}' is not an IMU orientation; use three letters "
                              f"x, y, z each once, uppercase or lowercase (inverted), e.g. 'YxZ'")
    return orientation


def _numeric_rows(path, lines, header_line: int, columns, indices, delimiter=","):
    """Float rows of the chosen columns and their 1-based line numbers; errors name the line."""
    rows, numbers = [], []
    for number, line in enumerate(lines[header_line:], start=header_line + 1):
        if not line.strip():
            continue
        cells = [c.strip() for c in line.split(delimiter)]
        if len(cells) < max(indices) + 1:
            raise InputError(f"{path}, line {number}: {len(cells)} values, expected at least "
                                  f"{max(indices) + 1} ({','.join(columns)})")
        row = []
        for i in indices:
            try:
                value = float(cells[i])
            except ValueError:
                raise InputError(f"{path}, line {number}: column '{columns[i]}' value "
                                      f"{cells[i]!r} is not a number") from None
            if not math.isfinite(value):
                raise InputError(f"{path}, line {number}: column '{columns[i]}' is {cells[i]} "
                                      f"(NaN or infinite values are not allowed)")
            row.append(value)
        rows.append(row)
        numbers.append(number)
    if not rows:
        raise InputError(f"{path}: the log has a header but no samples")
    return np.array(rows, np.float64), np.array(numbers)


# Plausibility bounds of a log's values: gyroscopes saturate at a few thousand deg/s, and a value
# such as 1e308 overflowed the integration downstream instead of being reported.
MAX_ABS_RATE = 1.0e4
MAX_ABS_TIME_S = 1.0e10


def _check_series(path, t, rate, numbers, what="line"):
    if len(t) < MIN_SAMPLES or t[-1] - t[0] < MIN_DURATION_S:
        raise InputError(f"{path}: the log is too short ({len(t)} samples over "
                              f"{max(t[-1] - t[0], 0.0):.3f} s, ending at {what} {numbers[-1]}); "
                              f"need at least {MIN_SAMPLES} samples covering {MIN_DURATION_S} s")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise InputError(f"{path}, {what} {numbers[i]}: time {t[i]:.6f} s is not after the "
                              f"previous sample ({t[i - 1]:.6f} s at {what} {numbers[i - 1]}); "
                              f"time must increase strictly")
    if not np.all(np.isfinite(rate)):
        i = int(np.flatnonzero(~np.all(np.isfinite(rate), axis=1))[0])
        raise InputError(f"{path}, {what} {numbers[i]}: gyro value is NaN or infinite")
    rate = np.asarray(rate, np.float64).reshape(len(t), -1)
    big = np.flatnonzero(np.abs(rate).max(axis=1) > MAX_ABS_RATE) if rate.size else []
    if len(big):
        i = int(big[0])
        raise InputError(f"{path}, {what} {numbers[i]}: gyro value {np.abs(rate[i]).max():.6g} is "
                              f"beyond any gyroscope (|rate| ≤ {MAX_ABS_RATE:g} in deg/s or rad/s); "
                              "the log is damaged or not a gyro log")
    if np.abs(t).max() > MAX_ABS_TIME_S:
        i = int(np.argmax(np.abs(t)))
        raise InputError(f"{path}, {what} {numbers[i]}: time {t[i]:.6g} s is not plausible "
                              f"(|t| ≤ {MAX_ABS_TIME_S:g} s)")


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _looks_like_text(head: bytes) -> bool:
    try:
        head.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return b"\x00" not in head
