"""The log-space message-passing engine shared by every model (see ``messages``), EM's fused
sufficient statistics (``em_stats``), and the online half, one forward-filter step
(``filter_step``)."""

from contacthmm.engine.em_stats import EEStatistics, EMStatistics, LaneLayout, ee_em_statistics, em_statistics
from contacthmm.engine.filter_step import filter_step
from contacthmm.engine.messages import (
    DenseTransitions,
    EntryExitTransitions,
    Posterior,
    forward,
    log_likelihood,
    pairwise_marginals,
    smooth,
    split,
    viterbi,
)

__all__ = [
    "DenseTransitions", "EEStatistics", "EMStatistics", "EntryExitTransitions", "LaneLayout", "Posterior",
    "ee_em_statistics", "em_statistics", "filter_step", "forward", "log_likelihood",
    "pairwise_marginals", "smooth", "split", "viterbi",
]
