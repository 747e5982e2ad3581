"""Trajectories and TUM files: they live in :mod:`avio.data.trajectory` (the adaptive mode in
``avio.vio`` writes them too); re-exported here, where the evaluation code has always read them."""

from avio.data.trajectory import Trajectory, check_poses, read_tum, write_tum

__all__ = ["Trajectory", "check_poses", "read_tum", "write_tum"]
