"""Quasi-static lifting of a grasped box with a vertical impedance controller (ARHMM paper, IV-C).

Physics, vertical, closed form at every sample: the hand holds the box from the top; the hand
coordinate is the height of the box's bottom (the hand's height minus the constant box
height), so a box resting on a support of height h has x_hand = h.  The controller's
equilibrium e_t (commanded desired position plus execution drift, see
:class:`~contacthmm.sim.noise.LiftNoise`) starts at the table (0), below the hand: the spring
force k (e - x_hand) then presses the box onto its support, and the box stays while
k (e - h) < m g (load).  From k (e - h) >= m g on, the box hangs on the spring and the
quasi-static balance k (e - x_hand) = m g gives

    x_hand = max(h, e - m g / k)

(lift).  Lift-off is therefore at ``desired - hand`` = m g / k above the support
(:func:`liftoff_offset`).

Modes (``meta:mode``, the mode of the step from row t to row t+1, the last row repeating the
one before): ``lift`` if the box is off its support at row t+1, else ``load``.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from contacthmm.data.trajectory import Trajectory, TrajectorySet
from contacthmm.errors import DataError
from contacthmm.sim._common import as_rng, check_number, check_seed, check_steps, fmt, lift_trials, mode_labels
from contacthmm.sim.noise import GRAVITY, LiftNoise

__all__ = [
    "LIFT_GAIN",
    "LIFT_STEP",
    "LIFT_SPEED",
    "LIFT_N_STEPS",
    "LIFT_MASSES",
    "LIFT_HEIGHTS",
    "LIFT_REPETITIONS",
    "MASS10_OFFSET",
    "LIFT_MODES",
    "liftoff_offset",
    "noiseless_liftoff_step",
    "simulate_lift",
    "lift_dataset",
]

#: Proportional gain (N/m) of the vertical impedance controller (paper: 80 N/m).
LIFT_GAIN = 80.0
#: Rise of the desired height per sample (m).
LIFT_STEP = 0.01
#: Speed of the desired height (m/s), for the ``time`` column (a sample every step / speed =
#: 0.5 s).  The paper states no speed for lifting; the pushing task's 2 cm/s is assumed.
LIFT_SPEED = 0.02
#: Actions per lifting trajectory: 30 cm in 1 cm steps (31 samples).
LIFT_N_STEPS = 30
#: The five mass settings (kg): 0.114 kg plus 0.206 kg steps up to 0.938 kg.
LIFT_MASSES = tuple(round(0.114 + 0.206 * i, 10) for i in range(5))
#: Support heights (m): the table, and stacks of books of 3.5, 6.0 and 9.5 cm.
LIFT_HEIGHTS = (0.0, 0.035, 0.06, 0.095)
#: Repetitions of every (mass, height) combination.
LIFT_REPETITIONS = 3
#: The "Mass10" extension: one more trajectory per height at each mass + 0.103 kg.
MASS10_OFFSET = 0.103
#: Mode names, in task order.
LIFT_MODES = ("load", "lift")


def liftoff_offset(mass: float, *, gain: float = LIFT_GAIN, gravity: float = GRAVITY) -> float:
    """Offset ``desired - hand`` (m) at which the box leaves its support: m g / k."""
    return mass * gravity / gain


def noiseless_liftoff_step(mass: float, height: float, *, gain: float = LIFT_GAIN, step: float = LIFT_STEP,
                           desired_start: float = 0.0) -> int:
    """Index t of the first ``lift`` row of a noiseless lift (the box is off its support at t+1).

    t = min {t : x_0 + (t+1) step - h > m g / k}; at equality the balance x_hand = e - m g / k
    still equals h, so the box has not moved.
    """
    step = check_number(step, "step", low=0.0, strict=True)
    offset = liftoff_offset(mass, gain=gain)
    t = 0
    while desired_start + step * (t + 1) - height <= offset:
        t += 1
    return t


def simulate_lift(mass: float, height: float, *, gain: float = LIFT_GAIN, n_steps: int = LIFT_N_STEPS,
                  step: float = LIFT_STEP, desired_start: float = 0.0, noise: LiftNoise | None = LiftNoise(),
                  rng=None, id: str | None = None, meta: dict | None = None,
                  speed: float = LIFT_SPEED) -> Trajectory:
    """Simulate one lift of a grasped box off a support.

    Parameters
    ----------
    mass : float
        Box mass m (kg), >= 0.
    height : float
        Nominal support height h (m) >= ``desired_start``; the hand starts at the (true) h.
    gain : float, default 80.0
        Controller gain k (N/m).
    n_steps : int, default 30
        Number of actions N (N + 1 samples).
    step : float, default 0.01
        Rise a of the desired height per action (m), > 0.
    desired_start : float, default 0.0
        Start of the desired height (m): the table.
    noise : LiftNoise or None, default LiftNoise()
        Noise parameters; None (or ``LiftNoise.none()``) simulates the closed form exactly.
    rng : numpy Generator, int, or None
        Source of the noise (draw order: support, N execution draws, N+1 hand draws).
    id : str, optional
        Trajectory id; default ``lift-m{mass:g}-h{height:g}``.
    meta : dict, optional
        Extra ``meta:`` columns.
    speed : float, default 0.02
        Speed of the desired height (m/s), > 0; sample t is at time t * step / speed (s).

    Returns
    -------
    Trajectory
        state ``hand`` (N+1, 1) (measured, m); command ``desired`` (N+1, 1) = x_0 + a t
        exactly; action ``desired`` (N, 1) = a; ``mass``; meta ``height`` (nominal h) and
        ``mode`` (true mode per row, ``load``/``lift``), plus ``meta``; ``times`` t * step / speed (s).
    """
    mass = check_number(mass, "mass", low=0.0)
    height = check_number(height, "height")
    gain = check_number(gain, "gain", low=0.0, strict=True)
    step = check_number(step, "step", low=0.0, strict=True)
    speed = check_number(speed, "speed", low=0.0, strict=True)
    desired_start = check_number(desired_start, "desired_start")
    n = check_steps(n_steps)
    if height < desired_start:
        raise DataError(f"height ({height:g} m) is below desired_start ({desired_start:g} m): the desired "
                        "height starts at the table, at or below the support")
    if noise is None:
        noise = LiftNoise.none()
    if not isinstance(noise, LiftNoise):
        raise DataError(f"noise must be a LiftNoise or None, got {type(noise).__name__}")
    gen = as_rng(rng)
    z_support = gen.standard_normal()
    z_act = gen.standard_normal(n)
    z_hand = gen.standard_normal(n + 1)

    # the table itself is the reference; only a stack of books above it varies in height
    support = max(desired_start, height + noise.support_sd * z_support) if height > desired_start else height
    desired = desired_start + step * np.arange(n + 1)
    equilibrium = desired + step * noise.action_sd * np.concatenate(([0.0], np.cumsum(z_act)))
    hand = np.maximum(support, equilibrium - liftoff_offset(mass, gain=gain))
    modes = mode_labels(hand[1:] > support, None, LIFT_MODES)

    all_meta = {"height": fmt(height), "mode": modes}
    all_meta.update(meta or {})
    return Trajectory(
        id=id if id is not None else f"lift-m{mass:g}-h{height:g}",
        states=(hand + noise.hand_sd * z_hand)[:, None], state_names=("hand",),
        actions=np.full((n, 1), step), action_names=("desired",),
        commands=desired[:, None], command_names=("desired",),
        mass=mass, meta=all_meta, times=np.arange(n + 1) * (step / speed),
    )


def lift_dataset(seed: int = 0, *, mass10: bool = False, masses: Iterable[float] = LIFT_MASSES,
                 heights: Iterable[float] = LIFT_HEIGHTS, repetitions: int = LIFT_REPETITIONS,
                 mass10_offset: float = MASS10_OFFSET, gain: float = LIFT_GAIN, n_steps: int = LIFT_N_STEPS,
                 step: float = LIFT_STEP, noise: LiftNoise | None = None, speed: float = LIFT_SPEED,
                 **noise_overrides) -> TrajectorySet:
    """The lifting data set of the ARHMM paper: every mass at every height, ``repetitions`` times.

    Parameters
    ----------
    seed : int, default 0
        Trajectory (i_height, i_mass, repetition) draws its noise from
        ``default_rng([seed, 0, i_height, i_mass, repetition])``, a Mass10 trajectory from
        ``default_rng([seed, 1, i_height, i_mass, 0])``, so the base set is the same with or
        without ``mass10``.
    mass10 : bool, default False
        Add, for each height, one trajectory at each mass + ``mass10_offset`` (the paper's
        "Mass10" extension: 20 more).
    masses, heights, repetitions
        Settings; default the paper's 5 masses, 4 heights and 3 repetitions (60 trajectories).
    mass10_offset : float, default 0.103
    gain, n_steps, step, speed
        As :func:`simulate_lift`.
    noise : LiftNoise, optional
        Base noise parameters, default ``LiftNoise()``; ``LiftNoise.none()`` for noiseless data.
    **noise_overrides
        Fields of :class:`LiftNoise` to replace, e.g. ``hand_sd=0.002``.

    Returns
    -------
    TrajectorySet
        Ordered by height, then mass (Mass10 masses in their place between the base masses),
        then repetition; ids ``lift-m{mass:g}-h{height:g}-r{rep}``; meta ``height``,
        ``mass_index`` (of the base mass, also for a Mass10 trajectory), ``repetition``,
        ``mass10`` (0/1) and ``mode``.
    """
    seed = check_seed(seed)
    masses = [check_number(m, "mass", low=0.0) for m in masses]
    heights = [check_number(h, "height") for h in heights]
    reps = check_steps(repetitions, "repetitions")
    mass10_offset = check_number(mass10_offset, "mass10_offset", low=0.0, strict=True)
    if not masses or not heights:
        raise DataError("lift_dataset needs at least one mass and one height")
    base = LiftNoise() if noise is None else noise
    noise = base.with_overrides(**noise_overrides)
    out = []
    for hi, h, m, mi, r, x, tid, meta in lift_trials(heights, masses, reps, mass10, mass10_offset):
        out.append(simulate_lift(m, h, gain=gain, n_steps=n_steps, step=step, noise=noise,
                                 rng=as_rng([seed, x, hi, mi, r]), speed=speed, id=tid, meta=meta))
    return TrajectorySet(out)
