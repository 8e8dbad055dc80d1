"""Importers: a lab's recordings (LeRobot datasets, robomimic HDF5 files, ROS bags) as
trajectories, by an import map (``MAP.toml``, :mod:`contacthmm.io.mapping`).

The readers need the optional ``io`` extra (``pip install 'contacthmm[io]'``, from a clone
``pip install '.[io]'``: pyarrow, h5py, rosbags, and mcap + mcap-ros2-support for single
``.mcap`` files), imported only when a reader runs.  ``docs/importing.md`` shows one map per format.
"""

from contacthmm.io._deps import MissingDependencyError
from contacthmm.io.lerobot import read_lerobot
from contacthmm.io.mapping import ImportMap, MapError, load_map
from contacthmm.io.robomimic import read_robomimic
from contacthmm.io.rosbag import read_rosbag

__all__ = [
    "ImportMap",
    "MapError",
    "MissingDependencyError",
    "load_map",
    "read_lerobot",
    "read_robomimic",
    "read_rosbag",
]
