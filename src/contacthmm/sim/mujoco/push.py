"""Box pushing on MuJoCo (the ARHMM paper's pushing experiment on a physics engine).

One trial, per sample t (a sample every ``scene.sample_period`` = 0.5 s):

- record the finger's front (``hand``), the box's near face (``box``, the free box's x minus its
  half length), and whether MuJoCo reports a pressing finger-box contact;
- set the actuator's control to the speed of the equilibrium for the next sample,
  ``speed (1 + action_sd z_t)`` (the analytic simulator's execution noise), and run the
  sample's substeps.

The box starts to slide when the finger's push, the actuator force k (e - x_hand) - c v, exceeds
MuJoCo's friction limit mu m g; MuJoCo has one friction coefficient per contact (no separate
kinetic one), so there is no stick-slip jump at the onset, but the spring-mass dynamics after it
(damped oscillation, possible re-sticking) are the engine's.

Modes (``meta:mode``, the mode of the step from row t to row t+1, the last row repeating the one
before): ``slide`` if the box's near face moves forward faster than :data:`SLIP_SPEED` on
average over the step, else ``load`` if MuJoCo reports a pressing finger-box contact at row t,
else ``approach``.
"""

from __future__ import annotations

import numpy as np

from contacthmm.data.trajectory import Trajectory
from contacthmm.errors import DataError
from contacthmm.sim._common import as_rng, check_number, check_steps, fmt, mode_labels
from contacthmm.sim.mujoco._deps import require_mujoco
from contacthmm.sim.mujoco.scenes import PushScene, contact_normal_force, push_mjcf
from contacthmm.sim.noise import MU_STATIC, PushNoise
from contacthmm.sim.push import PUSH_MODES, PUSH_N_STEPS

__all__ = ["SLIP_SPEED", "MUJOCO_PUSH_NOISE", "simulate_push", "run_push"]

#: Speed (m/s) of the box above which a step counts as sliding: 1 mm/s, a twentieth of the
#: desired speed (0.5 mm per sample).  MuJoCo's soft friction lets a box held by static friction
#: creep; with the scene's impedance ratio the creep stays below 0.1 mm per sample (0.2 mm/s) up
#: to the slip onset, a fifth of this threshold.
SLIP_SPEED = 0.001

#: The MuJoCo engine's default noise: the analytic simulator's measurement, execution and
#: placement noise, a trial-to-trial friction spread of 0.03 (11 % of the nominal 0.274), and no
#: along-table variation (MuJoCo's table has one coefficient).
MUJOCO_PUSH_NOISE = PushNoise(friction_trial_sd=0.03, friction_table_sd=0.0)


#: Floor of a trial's friction coefficient as a fraction of the nominal one: MuJoCo needs a
#: positive coefficient, and a draw below the floor (more than 8.7 trial sd below the nominal 0.274
#: at the default spread) is a set-up error, not a table.
MIN_FRICTION_FRACTION = 0.05


def check_push_noise(noise) -> PushNoise:
    if noise is None:
        return PushNoise.none()
    if not isinstance(noise, PushNoise):
        raise DataError(f"noise must be a PushNoise or None, got {type(noise).__name__}")
    if noise.friction_table_sd != 0:
        raise DataError(f"PushNoise.friction_table_sd = {noise.friction_table_sd:g}: the MuJoCo table has one "
                        "friction coefficient; set friction_table_sd=0 (vary the trials with friction_trial_sd)")
    return noise


def run_push(mass: float, friction: float, box_start: float, speeds, *, scene: PushScene = PushScene()) -> dict:
    """Run one push on MuJoCo and return the true trajectory at the samples.

    Parameters
    ----------
    mass : float
        Box mass (kg).
    friction : float
        Friction coefficient of the box on the table.
    box_start : float
        True start of the box's near face (m); the finger's front starts at 0.
    speeds : array, shape (N,)
        Speed (m/s) of the equilibrium during each sample.
    scene : PushScene

    Returns
    -------
    dict
        ``hand``, ``box``, ``equilibrium``, ``finger_force`` (N, the finger-box normal force) and
        ``contact`` (bool), each (N+1,), at the samples.
    """
    mj = require_mujoco()
    model = mj.MjModel.from_xml_string(push_mjcf(scene, mass, friction, box_start))
    data = mj.MjData(model)
    box_x = model.jnt_qposadr[model.joint("box").id]
    finger_q = model.jnt_qposadr[model.joint("finger").id]
    g_finger, g_box = model.geom("finger").id, model.geom("box").id
    n = len(speeds)
    out = {k: np.empty(n + 1) for k in ("hand", "box", "equilibrium", "finger_force")}
    data.ctrl[0] = 0.0
    mj.mj_step(model, data, scene.substeps)  # let the box settle on the table
    for t in range(n + 1):
        out["hand"][t] = data.qpos[finger_q]
        out["box"][t] = data.qpos[box_x] - scene.box_half
        out["equilibrium"][t] = data.act[0]
        out["finger_force"][t] = contact_normal_force(mj, model, data, g_finger, g_box)
        if t < n:
            data.ctrl[0] = speeds[t]
            mj.mj_step(model, data, scene.substeps)
    out["contact"] = out["finger_force"] > 0
    return out


def simulate_push(mass: float, box_start: float, *, scene: PushScene = PushScene(), mu: float = MU_STATIC,
                  n_steps: int = PUSH_N_STEPS, noise: PushNoise | None = MUJOCO_PUSH_NOISE, rng=None,
                  id: str | None = None, meta: dict | None = None) -> Trajectory:
    """Simulate one push of a box on MuJoCo.

    Parameters
    ----------
    mass : float
        Box mass m (kg), > 0.
    box_start : float
        Nominal start b_0 (m) of the box's near face, >= 0 (the finger's front starts at 0).
    scene : PushScene
        Gain, damping, geometry and integration settings.
    mu : float, default 0.274
        Nominal friction coefficient (the trial's coefficient varies around it).
    n_steps : int, default 120
        Number of actions N (N + 1 samples).
    noise : PushNoise or None, default MUJOCO_PUSH_NOISE
        Noise parameters (``friction_table_sd`` must be 0); None for no noise (the nominal
        friction, exact placement and execution, exact measurements: MuJoCo's physics only).
    rng : numpy Generator, int, or None
        Draw order as the analytic simulator without the table: placement, trial friction,
        N execution draws, N+1 hand draws, N+1 box draws.
    id : str, optional
        Trajectory id; default ``push-m{mass:g}-b{box_start:g}``.
    meta : dict, optional
        Extra ``meta:`` columns.

    Returns
    -------
    Trajectory
        The analytic simulator's columns: states ``hand``, ``box`` (N+1, 2) (measured, m),
        command ``desired`` (N+1, 1) = a t exactly, action ``desired`` (N, 1) = a, ``mass``; meta
        ``box_start``, ``friction`` (the trial's coefficient), ``mode``, ``engine`` (``mujoco``)
        and ``mujoco`` (the MuJoCo version), plus ``meta``.
    """
    from contacthmm.sim.mujoco._deps import mujoco_version

    mass = check_number(mass, "mass", low=0.0, strict=True)
    box_start = check_number(box_start, "box_start", low=0.0)
    mu = check_number(mu, "mu", low=0.0, strict=True)
    n = check_steps(n_steps)
    noise = check_push_noise(noise)
    gen = as_rng(rng)
    z_place = gen.standard_normal()
    z_mu = gen.standard_normal()
    z_act = gen.standard_normal(n)
    z_hand = gen.standard_normal(n + 1)
    z_box = gen.standard_normal(n + 1)

    b0 = max(0.0, box_start + noise.placement_sd * z_place)
    mu_trial = max(MIN_FRICTION_FRACTION * mu, mu + noise.friction_trial_sd * z_mu)
    speeds = scene.speed * (1.0 + noise.action_sd * z_act)
    run = run_push(mass, mu_trial, b0, speeds, scene=scene)
    hands, boxes = run["hand"], run["box"]
    moving = (boxes[1:] - boxes[:-1]) > SLIP_SPEED * scene.sample_period
    modes = mode_labels(moving, run["contact"][:-1], PUSH_MODES)
    states = np.column_stack([hands + noise.hand_sd * z_hand, boxes + noise.box_sd * z_box])
    desired = scene.step * np.arange(n + 1)
    all_meta = {"box_start": fmt(box_start), "friction": repr(float(mu_trial)), "mode": modes, "engine": "mujoco",
                "mujoco": mujoco_version()}
    all_meta.update(meta or {})
    return Trajectory(
        id=id if id is not None else f"push-m{mass:g}-b{box_start:g}",
        states=states, state_names=("hand", "box"),
        actions=np.full((n, 1), scene.step), action_names=("desired",),
        commands=desired[:, None], command_names=("desired",),
        mass=mass, meta=all_meta,
    )
