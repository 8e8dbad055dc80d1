"""A small pushing data set (several masses, unequal lengths) and its splits into chunks."""

import numpy as np

from contacthmm.data.trajectory import TrajectorySet
from contacthmm.stream import TrajectoryChunks

CHUNK_COUNTS = (1, 3, 7)


def pushes(n=21, seed=0) -> TrajectorySet:
    from contacthmm.sim.push import simulate_push

    rng = np.random.default_rng(seed)
    return TrajectorySet([simulate_push(mass=[0.1, 0.6, 1.1][k % 3], box_start=0.1 + 0.01 * (k % 4),
                                        n_steps=int(rng.integers(25, 60)), rng=rng, id=f"p{k:02d}")
                          for k in range(n)])


def split(data: TrajectorySet, n_chunks: int) -> TrajectoryChunks:
    """``data`` as ``n_chunks`` contiguous chunks of whole trajectories."""
    cuts = np.array_split(np.arange(len(data)), n_chunks)
    return TrajectoryChunks([data[int(c[0]):int(c[-1]) + 1] for c in cuts])
