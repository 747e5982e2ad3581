"""Fuzzing the readers of user files: random bytes and random edits of valid files either read
or raise one of avio's errors (a one-line message naming the file), never anything else."""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers.asl import IMU_YAML, sensor_yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from avio.config_io import load_config, write_config_yaml
from avio.data.calibration import read_camera_calibration
from avio.data.csv_io import read_groundtruth, read_imu_csv, read_imu_noise
from avio.data.images import check_image_file, read_png
from avio.data.sequence import _read_file_list
from avio.errors import AvioError
from avio.vio.visual_inertial import VioConfig

FUZZ = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])

IMU_CSV = "#timestamp [ns],w_x,w_y,w_z,a_x,a_y,a_z\n" + "".join(
    f"{1_000_000_000 + 5_000_000 * i},0.01,-0.02,0.003,0.1,0.2,9.81\n" for i in range(12))
CAM_CSV = "#timestamp [ns],filename\n" + "".join(
    f"{1_000_000_000 + 50_000_000 * i},{1_000_000_000 + 50_000_000 * i}.png\n" for i in range(6))
GT_CSV = "#timestamp,p_x,p_y,p_z,q_w,q_x,q_y,q_z\n" + "".join(
    f"{1_000_000_000 + 5_000_000 * i},{0.1 * i},0,1,1,0,0,0\n" for i in range(6))
TUM = "".join(f"{1.0 + 0.05 * i:.2f} {0.1 * i} 0 1 0 0 0 1\n" for i in range(6))
CAM_YAML = sensor_yaml(64, 48, [51.2, 51.2, 31.5, 23.5], [0.01, -0.01, 0.0, 0.0])
KALIBR = ("cam0:\n  camera_model: pinhole\n  intrinsics: [190.9, 190.9, 254.9, 256.8]\n"
          "  distortion_model: equidistant\n  distortion_coeffs: [0.003, 0.03, -0.03, 0.009]\n"
          "  resolution: [512, 512]\n  T_cam_imu:\n  - [-0.99, 0.04, 0.0, 0.04]\n"
          "  - [0.01, 0.03, -0.99, -0.04]\n  - [-0.04, -0.99, -0.03, -0.06]\n"
          "  - [0.0, 0.0, 0.0, 1.0]\n")
NOISE = "_-,.:;[]{}#%\n\t \"'0123456789eE+nainf"


@st.composite
def mutated(draw: st.DrawFn, text: str) -> bytes:
    """``text`` after a few random edits: cut, insert, replace, duplicate a line, truncate."""
    data = text.encode()
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["cut", "insert", "replace", "dup", "truncate", "bytes"]))
        i = draw(st.integers(0, len(data)))
        j = draw(st.integers(i, min(len(data), i + 20)))
        chunk = draw(st.text(NOISE, max_size=8)).encode()
        if op == "cut":
            data = data[:i] + data[j:]
        elif op == "insert":
            data = data[:i] + chunk + data[i:]
        elif op == "replace":
            data = data[:i] + chunk + data[j:]
        elif op == "dup":
            lines = data.split(b"\n")
            k = draw(st.integers(0, len(lines) - 1))
            data = b"\n".join(lines[: k + 1] + lines[k:])
        elif op == "truncate":
            data = data[:i]
        else:
            data = data[:i] + draw(st.binary(max_size=8)) + data[j:]
    return data


def _reads_or_avio_error(read, path: Path, data: bytes) -> None:  # noqa: ANN001
    path.write_bytes(data)
    try:
        read(path)
    except AvioError as exc:
        assert str(path) in str(exc) or path.name in str(exc)


CSV_READERS = [
    pytest.param(read_imu_csv, IMU_CSV, "imu.csv", id="imu"),
    pytest.param(_read_file_list, CAM_CSV, "data.csv", id="frames"),
    pytest.param(read_groundtruth, GT_CSV, "gt.csv", id="groundtruth"),
    pytest.param(read_groundtruth, TUM, "gt.txt", id="tum"),
]
YAML_READERS = [
    pytest.param(read_camera_calibration, CAM_YAML, id="euroc-camera"),
    pytest.param(read_camera_calibration, KALIBR, id="kalibr-camchain"),
    pytest.param(read_imu_noise, IMU_YAML, id="imu-noise"),
]


@pytest.mark.parametrize(("read", "text", "name"), CSV_READERS)
@FUZZ
@given(data=st.data())
def test_csv_readers_on_edited_files(tmp_path: Path, read, text: str, name: str,  # noqa: ANN001
                                     data: st.DataObject) -> None:
    _reads_or_avio_error(read, tmp_path / name, data.draw(mutated(text)))


@pytest.mark.parametrize(("read", "text", "name"), CSV_READERS)
@FUZZ
@given(raw=st.binary(max_size=300))
def test_csv_readers_on_random_bytes(tmp_path: Path, read, text: str, name: str,  # noqa: ANN001
                                     raw: bytes) -> None:
    _reads_or_avio_error(read, tmp_path / name, raw)


@pytest.mark.parametrize(("read", "text"), YAML_READERS)
@FUZZ
@given(data=st.data())
def test_calibration_readers_on_edited_files(tmp_path: Path, read, text: str,  # noqa: ANN001
                                             data: st.DataObject) -> None:
    _reads_or_avio_error(read, tmp_path / "sensor.yaml", data.draw(mutated(text)))


@pytest.mark.parametrize(("read", "text"), YAML_READERS)
@FUZZ
@given(raw=st.binary(max_size=300))
def test_calibration_readers_on_random_bytes(tmp_path: Path, read, text: str,  # noqa: ANN001
                                             raw: bytes) -> None:
    _reads_or_avio_error(read, tmp_path / "sensor.yaml", raw)


@pytest.fixture(scope="module")
def config_text(tmp_path_factory: pytest.TempPathFactory) -> str:
    path = tmp_path_factory.mktemp("cfg") / "run.yaml"
    write_config_yaml(VioConfig(), path)
    return path.read_text()


@FUZZ
@given(data=st.data())
def test_config_loader_on_edited_files(tmp_path: Path, config_text: str,
                                       data: st.DataObject) -> None:
    _reads_or_avio_error(lambda p: load_config(p, VioConfig), tmp_path / "run.yaml",
                         data.draw(mutated(config_text)))


@FUZZ
@given(raw=st.binary(max_size=300))
def test_config_loader_on_random_bytes(tmp_path: Path, raw: bytes) -> None:
    _reads_or_avio_error(lambda p: load_config(p, VioConfig), tmp_path / "run.yaml", raw)


@FUZZ
@given(raw=st.binary(max_size=200), keep=st.integers(0, 80))
def test_image_checks_on_random_bytes(tmp_path: Path, raw: bytes, keep: int) -> None:
    png = bytes.fromhex("89504e470d0a1a0a0000000d49484452000000040000000408000000008c")
    path = tmp_path / "x.png"
    path.write_bytes(png[:keep] + raw)
    check_image_file(path)  # never raises, whatever the bytes
    _reads_or_avio_error(read_png, path, path.read_bytes())
