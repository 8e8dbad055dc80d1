"""The sample rate of timed trajectories, and the check that data match a model's rate.

A model fitted on trajectories with times records their sample rate (Hz); data used with the
model at another rate (each step then spans another duration, so the dynamics per step
differ) gets a :class:`~contacthmm.errors.SampleRateWarning`.
"""

from __future__ import annotations

import warnings

import numpy as np

from contacthmm.errors import SampleRateWarning

__all__ = ["SAMPLE_RATE_TOLERANCE", "sample_rate", "check_sample_rate"]

#: Largest relative difference between the median sample period of the data and the model's
#: (1 / ``sample_rate_``) that passes without a warning: 5 %, above the jitter of a logger's
#: time stamps and well below a different controller rate (a rate off by one step in 20).
SAMPLE_RATE_TOLERANCE = 0.05


def sample_rate(trajectories) -> float | None:
    """The sample rate (Hz) of the trajectories: 1 / the median time between consecutive samples.

    Parameters
    ----------
    trajectories : iterable of Trajectory

    Returns
    -------
    float or None
        ``1 / median(t_{i+1} - t_i)`` over the steps of every trajectory that has times; None
        when none has.
    """
    steps = [np.diff(t.times) for t in trajectories if t.times is not None]
    if not steps:
        return None
    return float(1.0 / np.median(np.concatenate(steps)))


def check_sample_rate(expected_hz: float | None, trajectories, what: str, stacklevel: int = 2) -> None:
    """Warn when the trajectories' sample rate differs from ``expected_hz`` by more than
    :data:`SAMPLE_RATE_TOLERANCE` (relative, on the sample period).

    Nothing is checked when the model recorded no rate or the data have no times.

    Parameters
    ----------
    expected_hz : float or None
        The model's ``sample_rate_``.
    trajectories : iterable of Trajectory
    what : str
        What the data are used for, for the message (``"scoring"``, ``"mass estimation"``).
    """
    if expected_hz is None:
        return
    have = sample_rate(trajectories)
    if have is None:
        return
    off = abs(expected_hz / have - 1.0)  # relative difference of the median sample periods
    if off > SAMPLE_RATE_TOLERANCE:
        warnings.warn(SampleRateWarning(
            f"{what}: the data are sampled at {have:.4g} Hz (median step {1.0 / have:.4g} s) but the model was fitted "
            f"on data at {expected_hz:.4g} Hz ({off:.0%} off, more than {SAMPLE_RATE_TOLERANCE:.0%}): every step spans "
            "another duration, so the model's dynamics per step do not apply; resample the data to the model's rate "
            "or fit a model at this rate"), stacklevel=stacklevel)
