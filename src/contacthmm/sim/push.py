"""Quasi-static box pushing with an impedance-controlled hand (ARHMM paper, Section IV-A).

Physics, 1-D along the push, per step t -> t+1 (closed form, no integration error):

- The controller's equilibrium e_t (the commanded desired position x_des,t plus the
  execution drift, see :class:`~contacthmm.sim.noise.PushNoise`) pulls the hand with the
  spring force F = k (e_{t+1} - x_hand).
- Approach: the hand is free, x_hand = e (quasi-static: a free hand sits at its equilibrium).
- Load: the hand touches the box face b and the box sticks while F = k (e - b) <= mu_s(b) m g;
  the hand is stopped at the face, x_hand = b.
- Slide: once k (e - b) > mu_s(b) m g the box slips and, quasi-statically, moves so that the
  spring balances kinetic friction: b = e - mu_k(b) m g / k (a jump of (mu_s - mu_k) m g / k at
  the slip onset, as in stick-slip), x_hand = b.  It keeps sliding while that puts it ahead
  of where it was; otherwise it sticks again.

``state:box`` is the position of the face the hand touches, so ``box - hand`` is the gap
(0 in contact, up to measurement noise) and ``desired - hand`` is F / k.  The slip onset is
at ``desired - hand`` = mu_s m g / k (:func:`slip_onset_offset`), the sliding offset is
mu_k m g / k (:func:`sliding_offset`).

Modes (``meta:mode``, the mode of the step from row t to row t+1, the last row repeating the
one before): ``slide`` if the box moves during the step, else ``load`` if the hand touches
the box at row t, else ``approach``.
"""

from __future__ import annotations

import math
from typing import Iterable

import numpy as np

from contacthmm.data.trajectory import Trajectory, TrajectorySet
from contacthmm.errors import DataError
from contacthmm.sim._common import as_rng, check_number, check_seed, check_steps, fmt, mode_labels
from contacthmm.sim.noise import GRAVITY, KINETIC_RATIO, MU_STATIC, PushNoise, TableFriction

__all__ = [
    "PUSH_GAIN",
    "PUSH_STEP",
    "PUSH_SPEED",
    "PUSH_MASSES",
    "PUSH_POSITIONS",
    "PUSH_N_STEPS",
    "MIN_SLIDE",
    "PUSH_MODES",
    "slip_onset_offset",
    "sliding_offset",
    "push_steps_needed",
    "noiseless_slip_step",
    "simulate_push",
    "push_dataset",
]

#: Proportional gain (N/m) of the impedance controller along the push (paper: 20 N/m).
PUSH_GAIN = 20.0
#: Shift of the desired position per sample (m): 2 cm/s sampled at 1 cm increments.
PUSH_STEP = 0.01
#: Speed of the desired position (m/s), the paper's 2 cm/s: a sample every step / speed = 0.5 s
#: (2 Hz), the ``time`` column the simulator writes.
PUSH_SPEED = 0.02
#: The five mass settings (kg): the 100 g box plus 0.5 kg steps up to 2.1 kg.
PUSH_MASSES = tuple(round(0.1 + 0.5 * i, 10) for i in range(5))
#: The 25 nominal box start positions (m of the touched face, hand starting at 0): a 48 cm
#: range at 2 cm steps, 5 cm in front of the hand so that every push starts with an approach.
PUSH_POSITIONS = tuple(round(0.05 + 0.02 * i, 10) for i in range(25))
#: Actions per pushing trajectory in the data set (121 samples): the heaviest box placed
#: farthest needs 0.53 + 0.282 + 0.10 m of desired travel to slide 10 cm at the nominal
#: friction; 1.2 m keeps it sliding 22 cm even at a coefficient 4 trial sd (0.24) above it.
PUSH_N_STEPS = 120
#: Sliding distance (m) the default trajectory length guarantees at the nominal friction.
MIN_SLIDE = 0.10
#: Mode names, in task order.
PUSH_MODES = ("approach", "load", "slide")


def slip_onset_offset(mass: float, *, mu_static: float = MU_STATIC, gain: float = PUSH_GAIN,
                      gravity: float = GRAVITY) -> float:
    """Offset ``desired - hand`` (m) at which the box starts to slide: mu_s m g / k."""
    return mu_static * mass * gravity / gain


def sliding_offset(mass: float, *, mu_kinetic: float = KINETIC_RATIO * MU_STATIC, gain: float = PUSH_GAIN,
                   gravity: float = GRAVITY) -> float:
    """Offset ``desired - hand`` (m) while the box slides: mu_k m g / k."""
    return mu_kinetic * mass * gravity / gain


def push_steps_needed(mass: float, box_start: float, *, gain: float = PUSH_GAIN, mu_static: float = MU_STATIC,
                      step: float = PUSH_STEP, hand_start: float = 0.0, min_slide: float = MIN_SLIDE) -> int:
    """Number of actions after which a noiseless push has slid the box at least ``min_slide``.

    N = ceil((b_0 - x_0 + mu_s m g / k + min_slide) / step): the desired travels to the box,
    loads the spring to the slip threshold, then slides ``min_slide`` further (the slip jump
    of (mu_s - mu_k) m g / k only adds to that, so this is conservative).
    """
    travel = box_start - hand_start + slip_onset_offset(mass, mu_static=mu_static, gain=gain) + min_slide
    return max(1, int(math.ceil(travel / step)))


def noiseless_slip_step(mass: float, box_start: float, *, gain: float = PUSH_GAIN, mu_static: float = MU_STATIC,
                        step: float = PUSH_STEP, hand_start: float = 0.0) -> int:
    """Index t of the first ``slide`` row of a noiseless push (the box first moves from t to t+1).

    The box slips in the first step whose new desired x_0 + (t+1) step satisfies
    k (x_des - b_0) > mu_s m g, so t = min {t : x_0 + (t+1) step - b_0 > mu_s m g / k} (the row
    index counts from 0).
    """
    step = check_number(step, "step", low=0.0, strict=True)
    offset = slip_onset_offset(mass, mu_static=mu_static, gain=gain)
    t = 0
    while hand_start + step * (t + 1) - box_start <= offset:
        t += 1
    return t


def simulate_push(mass: float, box_start: float, *, gain: float = PUSH_GAIN, mu_static: float = MU_STATIC,
                  mu_kinetic: float | None = None, n_steps: int | None = None, step: float = PUSH_STEP,
                  hand_start: float = 0.0, noise: PushNoise | None = PushNoise(), rng=None,
                  table: TableFriction | None = None, id: str | None = None,
                  meta: dict | None = None, speed: float = PUSH_SPEED) -> Trajectory:
    """Simulate one push of a box by an impedance-controlled hand.

    Parameters
    ----------
    mass : float
        Box mass m (kg), >= 0.
    box_start : float
        Nominal start position b_0 (m) of the box face the hand touches, >= ``hand_start``.
    gain : float, default 20.0
        Controller gain k (N/m) along the push.
    mu_static : float, default 0.274
        Nominal static friction coefficient mu_s (the trial's coefficient varies around it).
    mu_kinetic : float, optional
        Nominal kinetic coefficient mu_k <= mu_s; default ``KINETIC_RATIO * mu_static``.  The
        trial keeps the ratio mu_k / mu_s.
    n_steps : int, optional
        Number of actions N (the trajectory has N + 1 samples); default
        :func:`push_steps_needed` for this box.
    step : float, default 0.01
        Shift a of the desired position per action (m), > 0.
    hand_start : float, default 0.0
        Start of the hand and of the desired position (m).
    noise : PushNoise or None, default PushNoise()
        Noise parameters; None (or ``PushNoise.none()``) simulates the closed form exactly.
    rng : numpy Generator, int, or None
        Source of the noise (an int seeds ``np.random.default_rng``; None draws fresh entropy).
        Draw order: table (if ``table`` is None), placement, trial friction, N execution
        draws, N+1 hand draws, N+1 box draws.
    table : TableFriction, optional
        The table's friction variation delta(x); default: one drawn from ``rng`` (flat when
        ``noise`` is None).
    id : str, optional
        Trajectory id; default ``push-m{mass:g}-b{box_start:g}``.
    speed : float, default 0.02
        Speed of the desired position (m/s), > 0; sample t is at time t * step / speed (s).
    meta : dict, optional
        Extra ``meta:`` columns (constant values or (N+1,) arrays).

    Returns
    -------
    Trajectory
        states ``hand``, ``box`` (N+1, 2) (measured, m); command ``desired`` (N+1, 1) =
        x_0 + a t exactly; action ``desired`` (N, 1) = a; ``mass``; meta ``box_start``
        (nominal b_0), ``friction`` (the trial's static coefficient at the true start,
        mu_trial + delta(b_0)), ``mode`` (true mode per row, ``approach``/``load``/``slide``),
        plus ``meta``; ``times`` t * step / speed (s).
    """
    mass = check_number(mass, "mass", low=0.0)
    box_start = check_number(box_start, "box_start")
    gain = check_number(gain, "gain", low=0.0, strict=True)
    mu_static = check_number(mu_static, "mu_static", low=0.0)
    mu_kinetic = KINETIC_RATIO * mu_static if mu_kinetic is None else check_number(mu_kinetic, "mu_kinetic", low=0.0)
    if mu_kinetic > mu_static:
        raise DataError(f"mu_kinetic ({mu_kinetic:g}) must not exceed mu_static ({mu_static:g}): "
                        "kinetic friction is at most static friction")
    step = check_number(step, "step", low=0.0, strict=True)
    speed = check_number(speed, "speed", low=0.0, strict=True)
    hand_start = check_number(hand_start, "hand_start")
    if box_start < hand_start:
        raise DataError(f"box_start ({box_start:g} m) is behind hand_start ({hand_start:g} m): "
                        "place the box in front of the hand")
    if n_steps is None:
        n_steps = push_steps_needed(mass, box_start, gain=gain, mu_static=mu_static, step=step, hand_start=hand_start)
    n = check_steps(n_steps)
    ratio = mu_kinetic / mu_static if mu_static > 0 else 0.0

    if noise is None:
        noise = PushNoise.none()
    if not isinstance(noise, PushNoise):
        raise DataError(f"noise must be a PushNoise or None, got {type(noise).__name__}")
    gen = as_rng(rng)
    if table is None:
        table = TableFriction.draw(noise, gen)
    z_place = gen.standard_normal()
    z_mu = gen.standard_normal()
    z_act = gen.standard_normal(n)
    z_hand = gen.standard_normal(n + 1)
    z_box = gen.standard_normal(n + 1)

    b0 = max(hand_start, box_start + noise.placement_sd * z_place)  # a hand cannot start inside the box
    mu_trial = mu_static + noise.friction_trial_sd * z_mu
    desired = hand_start + step * np.arange(n + 1)
    drift = step * noise.action_sd * np.concatenate(([0.0], np.cumsum(z_act)))
    equilibrium = (desired + drift).tolist()

    hands, boxes = _push_physics(equilibrium, hand_start, b0, mass * GRAVITY / gain, mu_trial, ratio, table)
    moving = boxes[1:] > boxes[:-1]
    contact = hands[:-1] >= boxes[:-1]
    modes = mode_labels(moving, contact, PUSH_MODES)

    states = np.column_stack([hands + noise.hand_sd * z_hand, boxes + noise.box_sd * z_box])
    all_meta = {"box_start": fmt(box_start), "friction": repr(max(0.0, mu_trial + float(table(b0)))), "mode": modes}
    all_meta.update(meta or {})
    return Trajectory(
        id=id if id is not None else f"push-m{mass:g}-b{box_start:g}",
        states=states, state_names=("hand", "box"),
        actions=np.full((n, 1), step), action_names=("desired",),
        commands=desired[:, None], command_names=("desired",),
        mass=mass, meta=all_meta, times=np.arange(n + 1) * (step / speed),
    )


def _push_physics(equilibrium: list, hand: float, box: float, weight_over_gain: float, mu_trial: float,
                  ratio: float, table: TableFriction) -> tuple[np.ndarray, np.ndarray]:
    """True hand and box positions, shape (N+1,) each, for the equilibria e_0 ... e_N.

    ``weight_over_gain`` is m g / k; the friction coefficient at box position b is
    mu_s(b) = max(0, mu_trial + delta(b)) and mu_k(b) = ratio mu_s(b).
    """
    # plain floats and math.cos: this loop runs 12 500 times for the paper's data set
    sd = table.sd
    if sd:
        amp = sd * math.sqrt(2.0 / len(table.wavelengths))
        comps = [(2.0 * math.pi / lam, phi) for lam, phi in zip(table.wavelengths.tolist(), table.phases.tolist())]

        def mu_s(b):
            return max(0.0, mu_trial + amp * sum(math.cos(w * b + p) for w, p in comps))
    else:
        def mu_s(b):
            return max(0.0, mu_trial)

    hands = [hand]
    boxes = [box]
    sliding = False
    for e in equilibrium[1:]:
        threshold = mu_s(box) * weight_over_gain  # static friction limit of e - b, i.e. mu_s m g / k
        if sliding:
            target = e - ratio * threshold
            if target > box:
                box = target
            else:  # the spring no longer overcomes kinetic friction: the box sticks again
                sliding = False
        elif e - box > threshold:
            sliding = True
            box = max(box, e - ratio * threshold)
        hand = min(e, box)
        hands.append(hand)
        boxes.append(box)
    return np.asarray(hands), np.asarray(boxes)


def push_dataset(seed: int = 0, *, masses: Iterable[float] = PUSH_MASSES, positions: Iterable[float] = PUSH_POSITIONS,
                 gain: float = PUSH_GAIN, mu_static: float = MU_STATIC, mu_kinetic: float | None = None,
                 n_steps: int | None = None, step: float = PUSH_STEP, noise: PushNoise | None = None,
                 speed: float = PUSH_SPEED, **noise_overrides) -> TrajectorySet:
    """The pushing data set of the ARHMM paper: every mass at every start position.

    Parameters
    ----------
    seed : int, default 0
        The same seed gives the same data set.  One table (:class:`TableFriction`) is drawn
        for the whole set from ``default_rng([seed, 0])``; trajectory (i_mass, i_position)
        draws its noise from ``default_rng([seed, 1, i_mass, i_position])`` (indices into
        ``masses`` and ``positions``), so the first few masses or positions give the same
        trajectories as the full set.
    masses : sequence of float, default (0.1, 0.6, 1.1, 1.6, 2.1)
    positions : sequence of float, default 0.05, 0.07, ..., 0.53 (25 positions)
    gain, mu_static, mu_kinetic, step, speed
        As :func:`simulate_push`.
    n_steps : int, optional
        Actions per trajectory (all equal); default the larger of 100 and
        :func:`push_steps_needed` for the heaviest mass at the farthest position.
    noise : PushNoise, optional
        Base noise parameters, default ``PushNoise()``; ``PushNoise.none()`` for noiseless data.
    **noise_overrides
        Fields of :class:`PushNoise` to replace, e.g. ``friction_trial_sd=0.02``.

    Returns
    -------
    TrajectorySet
        len(masses) * len(positions) trajectories ordered by mass then position, ids
        ``push-m{mass:g}-p{i:02d}``, with meta ``box_start``, ``position_index``,
        ``mass_index``, ``friction`` and ``mode`` (see :func:`simulate_push`).
    """
    seed = check_seed(seed)
    masses = [check_number(m, "mass", low=0.0) for m in masses]
    positions = [check_number(p, "position") for p in positions]
    if not masses or not positions:
        raise DataError("push_dataset needs at least one mass and one start position")
    base = PushNoise() if noise is None else noise
    noise = base.with_overrides(**noise_overrides)
    if n_steps is None:
        n_steps = max(PUSH_N_STEPS, push_steps_needed(max(masses), max(positions), gain=gain, mu_static=mu_static,
                                                      step=step))
    table = TableFriction.draw(noise, as_rng([seed, 0]))
    out = []
    for mi, m in enumerate(masses):
        for pi, p in enumerate(positions):
            out.append(simulate_push(
                m, p, gain=gain, mu_static=mu_static, mu_kinetic=mu_kinetic, n_steps=n_steps, step=step,
                noise=noise, rng=as_rng([seed, 1, mi, pi]), table=table, id=f"push-m{m:g}-p{pi:02d}", speed=speed,
                meta={"position_index": str(pi), "mass_index": str(mi)},
            ))
    return TrajectorySet(out)
