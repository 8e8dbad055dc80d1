"""Simulators of the ARHMM paper's two experiments, their cross-validation splits, data plots.

- :mod:`contacthmm.sim.push`: quasi-static box pushing (Section IV-A), :func:`simulate_push`,
  :func:`push_dataset`;
- :mod:`contacthmm.sim.lift`: quasi-static box lifting (Section IV-C), :func:`simulate_lift`,
  :func:`lift_dataset`;
- :mod:`contacthmm.sim.noise`: the noise parameters and every calibratable default;
- :mod:`contacthmm.sim.splits`: :func:`push_cv_splits`, :func:`lift_cv_splits`;
- :mod:`contacthmm.sim.plot`: :func:`plot_dataset` (imports matplotlib only when called);
- :mod:`contacthmm.sim.mujoco`: the same two experiments on the MuJoCo physics engine (the
  optional ``mujoco`` package; imported only from there).

The output is exactly the CSV contract's layout (``write_csv`` writes it as is), with the
true mode of every sample in ``meta:mode``.
"""

from contacthmm.sim.lift import (
    LIFT_GAIN, LIFT_HEIGHTS, LIFT_MASSES, LIFT_MODES, LIFT_N_STEPS, LIFT_REPETITIONS, LIFT_SPEED, LIFT_STEP,
    MASS10_OFFSET,
    lift_dataset, liftoff_offset, noiseless_liftoff_step, simulate_lift,
)
from contacthmm.sim.noise import GRAVITY, KINETIC_RATIO, MU_STATIC, LiftNoise, PushNoise, TableFriction
from contacthmm.sim.plot import plot_dataset
from contacthmm.sim.push import (
    MIN_SLIDE, PUSH_GAIN, PUSH_MASSES, PUSH_MODES, PUSH_N_STEPS, PUSH_POSITIONS, PUSH_SPEED, PUSH_STEP,
    noiseless_slip_step,
    push_dataset, push_steps_needed, simulate_push, slip_onset_offset, sliding_offset,
)
from contacthmm.sim.splits import lift_cv_splits, push_cv_splits

__all__ = [
    "GRAVITY", "MU_STATIC", "KINETIC_RATIO", "PushNoise", "LiftNoise", "TableFriction",
    "PUSH_GAIN", "PUSH_STEP", "PUSH_SPEED", "PUSH_MASSES", "PUSH_POSITIONS", "PUSH_N_STEPS", "MIN_SLIDE", "PUSH_MODES",
    "slip_onset_offset", "sliding_offset", "push_steps_needed", "noiseless_slip_step", "simulate_push",
    "push_dataset",
    "LIFT_GAIN", "LIFT_STEP", "LIFT_SPEED",
    "LIFT_N_STEPS", "LIFT_MASSES", "LIFT_HEIGHTS", "LIFT_REPETITIONS", "MASS10_OFFSET",
    "LIFT_MODES", "liftoff_offset", "noiseless_liftoff_step", "simulate_lift", "lift_dataset",
    "push_cv_splits", "lift_cv_splits", "plot_dataset",
]
