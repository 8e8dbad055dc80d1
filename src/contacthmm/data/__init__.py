"""Trajectory data: containers, the CSV interchange format, .npz files, feature expressions."""

from contacthmm.data.trajectory import Trajectory, TrajectorySet

__all__ = ["Trajectory", "TrajectorySet"]
