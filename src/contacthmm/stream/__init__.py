"""Data sets larger than memory, read chunk by chunk (``docs/scaling.md``).

* :mod:`contacthmm.stream.chunks`: chunked sources (LeRobot, robomimic, ROS bags, trajectory
  files, trajectories in Python), every chunk whole episodes, described by picklable chunk
  descriptors that a worker opens itself;
* :mod:`contacthmm.stream.prepass`: the whole-data passes (layout check, the transition
  features' standardisation, the min-max scaler, the mass settings) in one pass over chunks;
* :mod:`contacthmm.stream.statistics`: EM's E-step statistics summed chunk by chunk;
* :mod:`contacthmm.stream.fit` (``fit_stream``) and :mod:`contacthmm.stream.fit_gaussian`
  (``fit_stream_hmm``): streamed EM on the package's EM driver, with
  :mod:`contacthmm.stream.newton` (the STARHMMs' Newton passes over chunks) and
  :mod:`contacthmm.stream.executor` (serial, or on Dask workers);
* :mod:`contacthmm.stream.segment` (``segment_stream``): a fitted model's segmentation written
  chunk by chunk.
"""

from contacthmm.stream.chunks import (
    DEFAULT_CHUNK_FRAMES,
    ChunkDescriptor,
    ChunkedSource,
    LeRobotSource,
    RobomimicSource,
    RosbagSource,
    TrajectoryChunks,
    TrajectoryFiles,
    open_source,
)

__all__ = ["DEFAULT_CHUNK_FRAMES", "ChunkDescriptor", "ChunkedSource", "LeRobotSource", "RobomimicSource",
           "RosbagSource", "TrajectoryChunks", "TrajectoryFiles", "open_source"]
