"""Data layer: ASL folders and ROS1 / ROS 2 bags as calibrated, undistorted frame streams with IMU.

Entry point: :func:`open_sequence`. Records: ``avio.data.types``.
"""

from avio.data.calibration import (
    CameraCalibration,
    read_camera_calibration,
    read_euroc_camera,
    read_kalibr_camchain,
)
from avio.data.csv_io import read_groundtruth, read_imu_csv, read_imu_noise
from avio.data.imu_interp import imu_between, interpolate_imu
from avio.data.sequence import Sequence, open_sequence, path_length
from avio.data.types import Frame, GroundTruth, ImuNoise, ImuSamples, PinholeCamera
from avio.data.undistort import Undistorter

__all__ = [
    "CameraCalibration",
    "Frame",
    "GroundTruth",
    "ImuNoise",
    "ImuSamples",
    "PinholeCamera",
    "Sequence",
    "Undistorter",
    "imu_between",
    "interpolate_imu",
    "open_sequence",
    "path_length",
    "read_camera_calibration",
    "read_euroc_camera",
    "read_groundtruth",
    "read_imu_csv",
    "read_imu_noise",
    "read_kalibr_camchain",
]
