"""Gyro log readers: each format round-trips its values; malformed logs name the failing line."""
from __future__ import annotations

import numpy as np
import pytest

from wham_blender.camera import gyro
from wham_blender.camera.gyro import load_gyro_log
from wham_blender.errors import InputError

RNG = np.random.default_rng(5)
T = np.round(np.arange(0, 2.0, 0.005), 6)           # 400 samples at 200 Hz
RATE = RNG.normal(0, 0.5, (len(T), 3))              # rad/s


def write_gcsv(path, orientation="YxZ", rows=None, tscale=0.001, gscale=0.0001):
    rows = rows if rows is not None else [(round(t / tscale), *np.round(r / gscale).astype(int), 0, 0, 1000)
                                         for t, r in zip(T, RATE)]
    lines = ["GYROFLOW IMU LOG", "version,1.3", "id,unit_test", f"orientation,{orientation}",
             "vendor,tests", f"tscale,{tscale}", f"gscale,{gscale}", "ascale,0.001", "t,gx,gy,gz,ax,ay,az"]
    lines += [",".join(str(v) for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_gcsv_values_orientation_and_scales(tmp_path):
    log = load_gyro_log(write_gcsv(tmp_path / "clip.gcsv"))
    assert log.source_format == "gcsv" and log.orientation == "YxZ"
    assert np.allclose(log.t, T, atol=1e-9)
    assert np.allclose(log.rate, RATE, atol=1e-4)
    assert log.sample_rate == pytest.approx(200.0, rel=1e-6)


def test_gcsv_agrees_with_telemetry_parser(tmp_path):
    """telemetry-parser applies the orientation; our matrix must do the same."""
    telemetry_parser = pytest.importorskip("telemetry_parser")
    path = write_gcsv(tmp_path / "clip.gcsv", orientation="zXy")
    ours = load_gyro_log(path)
    theirs = telemetry_parser.Parser(str(path)).normalized_imu()
    gyro_tp = np.radians(np.array([s["gyro"] for s in theirs]))
    t_tp = np.array([s["timestamp_ms"] for s in theirs]) / 1000
    assert np.allclose(t_tp, ours.t, atol=1e-6)
    assert np.allclose(gyro_tp, ours.rate @ gyro.orientation_matrix("zXy").T, atol=1e-6)


def test_sensor_logger_android(tmp_path):
    t0 = 1_700_000_000_000_000_000
    lines = ["time,seconds_elapsed,z,y,x"]
    lines += [f"{t0 + int(t * 1e9)},{t:.6f},{r[2]:.6f},{r[1]:.6f},{r[0]:.6f}" for t, r in zip(T, RATE)]
    (tmp_path / "Gyroscope.csv").write_text("\n".join(lines))
    log = load_gyro_log(tmp_path / "Gyroscope.csv")
    assert log.source_format == "sensorlogger-android"
    assert np.allclose(log.rate, RATE, atol=1e-6) and np.allclose(log.t, T, atol=1e-6)
    assert log.info["ignored_columns"] == ["time"]


def test_sensor_logger_android_epoch_only(tmp_path):
    t0 = 1_700_000_000_000_000_000
    lines = ["time,z,y,x"] + [f"{t0 + int(round(t * 1e9))},{r[2]},{r[1]},{r[0]}" for t, r in zip(T, RATE)]
    (tmp_path / "g.csv").write_text("\n".join(lines))
    log = load_gyro_log(tmp_path / "g.csv")
    assert np.allclose(log.t, T - T[0], atol=1e-6)


def test_ios_layout(tmp_path):
    lines = ["SamplingTime,AccelerationX,AccelerationY,AccelerationZ,GyroX,GyroY,GyroZ"]
    lines += [f"{t},0,0,-1,{r[0]},{r[1]},{r[2]}" for t, r in zip(T, RATE)]
    (tmp_path / "ios.csv").write_text("\n".join(lines))
    log = load_gyro_log(tmp_path / "ios.csv")
    assert log.source_format == "sensorlogger-ios"
    assert np.allclose(log.rate, RATE)


@pytest.mark.parametrize("header,scale,units", [("time,gx,gy,gz", 1.0, None),
                                                ("t,gx,gy,gz", np.degrees(1.0), "deg/s"),
                                                ("time_ms,gx_dps,gy_dps,gz_dps", np.degrees(1.0), None),
                                                (None, 1.0, "rad/s")])
def test_plain_csv_units(tmp_path, header, scale, units):
    tcol = T * (1000 if header and header.startswith("time_ms") else 1)
    lines = ([header] if header else []) + [f"{t},{r[0]},{r[1]},{r[2]}" for t, r in zip(tcol, RATE * scale)]
    (tmp_path / "g.csv").write_text("\n".join(lines))
    log = load_gyro_log(tmp_path / "g.csv", units=units)
    assert np.allclose(log.rate, RATE) and np.allclose(log.t, T)


def _plain(tmp_path, rows):
    (tmp_path / "g.csv").write_text("\n".join(["t,gx,gy,gz"] + rows))
    return tmp_path / "g.csv"


def _rows(n=50):
    return [f"{i * 0.02:.3f},0.1,0.2,0.3" for i in range(n)]


def test_non_monotonic_time_names_the_line(tmp_path):
    rows = _rows()
    rows[20] = "0.100,0.1,0.2,0.3"           # file line 22 goes back in time
    with pytest.raises(InputError, match=r"line 22: time 0\.100000 s is not after"):
        load_gyro_log(_plain(tmp_path, rows))


def test_nan_names_the_line(tmp_path):
    rows = _rows()
    rows[7] = "0.140,0.1,nan,0.3"
    with pytest.raises(InputError, match=r"line 9: column 'gy' is nan"):
        load_gyro_log(_plain(tmp_path, rows))


def test_text_value_names_the_line(tmp_path):
    rows = _rows()
    rows[3] = "0.060,0.1,abc,0.3"
    with pytest.raises(InputError, match=r"line 5: column 'gy' value 'abc' is not a number"):
        load_gyro_log(_plain(tmp_path, rows))


def test_too_short_log(tmp_path):
    with pytest.raises(InputError, match="too short"):
        load_gyro_log(_plain(tmp_path, _rows(5)))


def test_unknown_columns(tmp_path):
    (tmp_path / "g.csv").write_text("a,b,c\n1,2,3\n")
    with pytest.raises(InputError, match=r"line 1: unknown columns a,b,c"):
        load_gyro_log(tmp_path / "g.csv")


def test_gcsv_bad_orientation_and_header(tmp_path):
    with pytest.raises(InputError, match="orientation"):
        load_gyro_log(write_gcsv(tmp_path / "a.gcsv", orientation="XYY"))
    bad = tmp_path / "b.gcsv"
    bad.write_text("GYROFLOW IMU LOG\nversion,1.3\nt,x,y,z\n0,1,2,3\n")
    with pytest.raises(InputError, match=r"line 3: the header must start with t,gx,gy,gz"):
        load_gyro_log(bad)


def test_bad_units_and_missing_file(tmp_path):
    with pytest.raises(InputError, match="units"):
        load_gyro_log(_plain(tmp_path, _rows()), units="rpm")
    with pytest.raises(FileNotFoundError):
        load_gyro_log(tmp_path / "absent.csv")


def test_binary_file_without_telemetry(tmp_path):
    path = tmp_path / "clip.mp4"
    path.write_bytes(bytes(range(256)) * 40)
    with pytest.raises(InputError, match="telemetry"):
        load_gyro_log(path)
