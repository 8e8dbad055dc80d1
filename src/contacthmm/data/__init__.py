"""Trajectory data: containers, the CSV interchange format, .npz files, feature expressions."""

from contacthmm.data.csv_format import CSVError, read_csv, read_dataframe, write_csv
from contacthmm.data.feature_expressions import FeatureExpression, FeatureSet
from contacthmm.data.npz_format import load_npz, save_npz
from contacthmm.data.trajectory import Trajectory, TrajectorySet, trajectory_list

__all__ = [
    "CSVError",
    "FeatureExpression",
    "FeatureSet",
    "Trajectory",
    "TrajectorySet",
    "trajectory_list",
    "load_npz",
    "read_csv",
    "read_dataframe",
    "save_npz",
    "write_csv",
]
