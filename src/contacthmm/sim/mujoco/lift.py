"""Box lifting on MuJoCo (the ARHMM paper's lifting experiment on a physics engine).

One trial: the box rests on its support (the table or a stack of books) with the controller's
equilibrium at the table (0), below the box, so the spring first presses it down; per sample t
(every ``scene.sample_period`` = 0.5 s) record the box bottom's height (``hand``) and whether
MuJoCo reports a pressing box-support contact, then move the equilibrium by
``speed (1 + action_sd z_t)`` over the sample.  The box leaves the support when the actuator's
pull k (e - x_hand) - c v exceeds its weight m g.

Modes (``meta:mode``, the mode of the step from row t to row t+1, the last row repeating the one
before): ``lift`` if MuJoCo reports no pressing box-support contact at row t+1, else ``load``.
"""

from __future__ import annotations

import numpy as np

from contacthmm.data.trajectory import Trajectory
from contacthmm.errors import DataError
from contacthmm.sim._common import as_rng, check_number, check_steps, fmt, mode_labels
from contacthmm.sim.lift import LIFT_MODES, LIFT_N_STEPS
from contacthmm.sim.mujoco._deps import require_mujoco
from contacthmm.sim.mujoco.scenes import LiftScene, contact_normal_force, lift_mjcf
from contacthmm.sim.noise import LiftNoise

__all__ = ["simulate_lift", "run_lift"]


def check_lift_noise(noise) -> LiftNoise:
    if noise is None:
        return LiftNoise.none()
    if not isinstance(noise, LiftNoise):
        raise DataError(f"noise must be a LiftNoise or None, got {type(noise).__name__}")
    return noise


def run_lift(mass: float, support: float, speeds, *, scene: LiftScene = LiftScene()) -> dict:
    """Run one lift on MuJoCo and return the true trajectory at the samples.

    Parameters
    ----------
    mass : float
        Box mass (kg).
    support : float
        True height (m) of the support's top; the box starts resting on it.
    speeds : array, shape (N,)
        Speed (m/s) of the equilibrium during each sample (it starts at 0, the table).
    scene : LiftScene

    Returns
    -------
    dict
        ``hand`` (the box bottom's height), ``equilibrium``, ``support_force`` (N, the box-support
        normal force) and ``contact`` (bool), each (N+1,), at the samples.
    """
    mj = require_mujoco()
    model = mj.MjModel.from_xml_string(lift_mjcf(scene, mass, support))
    data = mj.MjData(model)
    q = model.jnt_qposadr[model.joint("lift").id]
    g_box, g_support = model.geom("box").id, model.geom("support").id
    data.qpos[q] = support
    n = len(speeds)
    out = {k: np.empty(n + 1) for k in ("hand", "equilibrium", "support_force")}
    data.ctrl[0] = 0.0
    mj.mj_step(model, data, scene.substeps)  # let the box settle on its support
    for t in range(n + 1):
        out["hand"][t] = data.qpos[q]
        out["equilibrium"][t] = data.act[0]
        out["support_force"][t] = contact_normal_force(mj, model, data, g_box, g_support)
        if t < n:
            data.ctrl[0] = speeds[t]
            mj.mj_step(model, data, scene.substeps)
    out["contact"] = out["support_force"] > 0
    return out


def simulate_lift(mass: float, height: float, *, scene: LiftScene = LiftScene(), n_steps: int = LIFT_N_STEPS,
                  noise: LiftNoise | None = LiftNoise(), rng=None, id: str | None = None,
                  meta: dict | None = None) -> Trajectory:
    """Simulate one lift of a grasped box off a support on MuJoCo.

    Parameters
    ----------
    mass : float
        Box mass m (kg), > 0.
    height : float
        Nominal support height h (m), >= 0 (the desired height starts at the table, 0).
    scene : LiftScene
        Gain, damping, geometry and integration settings.
    n_steps : int, default 30
        Number of actions N (N + 1 samples).
    noise : LiftNoise or None, default LiftNoise()
        The analytic simulator's noise parameters; None for none (MuJoCo's physics only).
    rng : numpy Generator, int, or None
        Draw order as the analytic simulator: support, N execution draws, N+1 hand draws.
    id : str, optional
        Trajectory id; default ``lift-m{mass:g}-h{height:g}``.
    meta : dict, optional
        Extra ``meta:`` columns.

    Returns
    -------
    Trajectory
        The analytic simulator's columns: state ``hand`` (N+1, 1) (measured, m), command
        ``desired`` (N+1, 1) = a t exactly, action ``desired`` (N, 1) = a, ``mass``; meta ``height``,
        ``mode``, ``engine`` (``mujoco``) and ``mujoco`` (the MuJoCo version), plus ``meta``.
    """
    from contacthmm.sim.mujoco._deps import mujoco_version

    mass = check_number(mass, "mass", low=0.0, strict=True)
    height = check_number(height, "height", low=0.0)
    n = check_steps(n_steps)
    noise = check_lift_noise(noise)
    gen = as_rng(rng)
    z_support = gen.standard_normal()
    z_act = gen.standard_normal(n)
    z_hand = gen.standard_normal(n + 1)

    # the table itself is the reference; only a stack of books above it varies in height
    support = max(0.0, height + noise.support_sd * z_support) if height > 0 else 0.0
    speeds = scene.speed * (1.0 + noise.action_sd * z_act)
    run = run_lift(mass, support, speeds, scene=scene)
    modes = mode_labels(~run["contact"][1:], None, LIFT_MODES)
    desired = scene.step * np.arange(n + 1)
    all_meta = {"height": fmt(height), "mode": modes, "engine": "mujoco", "mujoco": mujoco_version()}
    all_meta.update(meta or {})
    return Trajectory(
        id=id if id is not None else f"lift-m{mass:g}-h{height:g}",
        states=(run["hand"] + noise.hand_sd * z_hand)[:, None], state_names=("hand",),
        actions=np.full((n, 1), scene.step), action_names=("desired",),
        commands=desired[:, None], command_names=("desired",),
        mass=mass, meta=all_meta,
    )
