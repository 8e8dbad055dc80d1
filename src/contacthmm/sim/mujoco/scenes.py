"""The two MuJoCo scenes of the ARHMM paper's experiments, built in code as MJCF strings.

Both scenes drive the hand by a compliant, damped position actuator whose set-point moves at a
constant speed: an integrator actuator (``dyntype="integrator"``) whose activation is the
controller's equilibrium e (its control is the set-point's speed), with the force

    F = k (e - q) - c dq/dt

on the hand's joint q (stiffness k, damping c).  So one control value per sample moves the
equilibrium smoothly, as the paper's robots' desired trajectories did, and MuJoCo runs a whole
sample in one ``mj_step(model, data, nstep)`` call.

Contacts use the elliptic friction cone (``cone="elliptic"``) with ``impratio`` = 10: MuJoCo's
friction is a soft constraint that lets a loaded contact creep; a higher impedance ratio makes
the frictional dimensions stiffer than the normal one, which keeps the creep of a box held by
static friction below a tenth of a millimetre per sample (the slip threshold of
:data:`~contacthmm.sim.mujoco.push.SLIP_SPEED` is 0.5 mm per sample, five times that).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from contacthmm.errors import DataError
from contacthmm.sim.lift import LIFT_GAIN, LIFT_STEP
from contacthmm.sim.noise import GRAVITY
from contacthmm.sim.push import PUSH_GAIN, PUSH_STEP

__all__ = ["PushScene", "LiftScene", "push_mjcf", "lift_mjcf", "SCENE_VERSION"]

#: Bumped whenever a scene or the simulation loop changes what a seed produces (part of the
#: data cache's key, with the MuJoCo version).
SCENE_VERSION = 1

#: Speed (m/s) of the desired hand position: the paper's pushing trajectory moved at 2 cm/s and was
#: sampled at 1 cm increments (0.5 s per sample); the lifting rate is not given, the same is used.
DESIRED_SPEED = 0.02


def _check_positive(obj) -> None:
    for name, value in asdict(obj).items():
        v = float(value)
        if not v > 0 or v != v or v == float("inf"):
            raise DataError(f"{type(obj).__name__}.{name} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class PushScene:
    """The pushing scene: a box on a table, pushed along x by a finger on a compliant actuator.

    The finger is a sphere on a slide joint along x at the height of the box's centre, its contact
    with the box frictionless (only the push force acts); the box is a free body (it may slide,
    yaw or tip, as MuJoCo decides) on a table plane with the trial's friction coefficient.

    Parameters
    ----------
    gain : float, default 20.0
        Actuator stiffness k (N/m): the paper's impedance gain along the push.
    damping : float, default 5.0
        Actuator damping c (N s/m).  A free hand following the desired at speed v lags it by
        c v / k (5 mm at the defaults); with the heaviest box the damping ratio is about 0.4.
    finger_mass : float, default 0.1
        Mass (kg) of the finger.
    box_half : float, default 0.1
        Half the box's length and width (m).
    box_half_height : float, default 0.05
        Half the box's height (m); the finger pushes at this height, the box's centre, so a push
        of mu m g cannot tip it (that would need mu > box_half / box_half_height).
    timestep : float, default 0.004
        MuJoCo's integration step (s); 125 substeps per sample.
    impratio : float, default 10.0
        Frictional-to-normal impedance ratio of the elliptic cones.
    speed : float, default 0.02
        Speed (m/s) of the desired position.
    step : float, default 0.01
        Desired travel (m) per sample: a sample every ``step / speed`` seconds.
    """

    gain: float = PUSH_GAIN
    damping: float = 5.0
    finger_mass: float = 0.1
    box_half: float = 0.1
    box_half_height: float = 0.05
    timestep: float = 0.004
    impratio: float = 10.0
    speed: float = DESIRED_SPEED
    step: float = PUSH_STEP

    def __post_init__(self):
        _check_positive(self)

    @property
    def sample_period(self) -> float:
        """Seconds between two samples, step / speed."""
        return self.step / self.speed

    @property
    def substeps(self) -> int:
        """MuJoCo steps per sample (the sample period rounded to whole time steps)."""
        return max(1, int(round(self.sample_period / self.timestep)))


@dataclass(frozen=True)
class LiftScene:
    """The lifting scene: a box held from the top by a firm grasp on a compliant vertical actuator.

    The grasp is rigid (as the paper's "firm grasp"): the box is the hand's payload on a vertical
    slide joint, so the joint's position is the height of the box's bottom, the simulators'
    ``hand`` coordinate.  It rests on a support (the table or a stack of books) whose top is at
    the support height.

    Parameters
    ----------
    gain : float, default 80.0
        Actuator stiffness k (N/m), the analytic simulator's vertical gain.
    damping : float, default 5.0
        Actuator damping c (N s/m).
    box_half : float, default 0.06
        Half the box's length and width (m).
    box_half_height : float, default 0.05
        Half the box's height (m).
    timestep, impratio, speed, step
        As :class:`PushScene`.
    """

    gain: float = LIFT_GAIN
    damping: float = 5.0
    box_half: float = 0.06
    box_half_height: float = 0.05
    timestep: float = 0.004
    impratio: float = 10.0
    speed: float = DESIRED_SPEED
    step: float = LIFT_STEP

    def __post_init__(self):
        _check_positive(self)

    sample_period = PushScene.sample_period
    substeps = PushScene.substeps


def _header(timestep: float, impratio: float) -> str:
    return (f'<option timestep="{timestep!r}" cone="elliptic" impratio="{impratio!r}" integrator="implicitfast" '
            f'gravity="0 0 {-GRAVITY!r}"/>')


def _actuator(joint: str, gain: float, damping: float) -> str:
    # force = gain * act - gain * q - damping * dq/dt; act (the equilibrium) integrates the control
    return (f'<actuator><general name="hand" joint="{joint}" dyntype="integrator" gaintype="fixed" '
            f'gainprm="{gain!r}" biastype="affine" biasprm="0 {-gain!r} {-damping!r}"/></actuator>')


def push_mjcf(scene: PushScene, mass: float, friction: float, box_start: float) -> str:
    """The pushing scene's MJCF: the finger's front at x = 0 (q = 0), the box's near face at
    ``box_start``, the box of ``mass`` (kg) and the table's friction coefficient ``friction``.

    Box and table share the coefficient (MuJoCo takes the larger of the two geoms'); the finger
    has the higher contact priority and ``condim`` 1, so its contact with the box is frictionless.
    """
    s = scene
    hx, hz = s.box_half, s.box_half_height
    fr = f'{friction!r} 0.005 0.0001'
    return f"""<mujoco model="contacthmm-push">
 {_header(s.timestep, s.impratio)}
 <worldbody>
  <geom name="table" type="plane" size="5 1 0.1" friction="{fr}" condim="3"/>
  <body name="box" pos="{box_start + hx!r} 0 {hz!r}">
   <freejoint name="box"/>
   <geom name="box" type="box" size="{hx!r} {hx!r} {hz!r}" mass="{mass!r}" friction="{fr}" condim="3"/>
  </body>
  <body name="finger" pos="0 0 {hz!r}">
   <joint name="finger" type="slide" axis="1 0 0"/>
   <geom name="finger" type="sphere" size="0.01" pos="-0.01 0 0" mass="{s.finger_mass!r}" condim="1"
         priority="1" friction="0 0 0"/>
  </body>
 </worldbody>
 {_actuator("finger", s.gain, s.damping)}
</mujoco>"""


def lift_mjcf(scene: LiftScene, mass: float, support: float) -> str:
    """The lifting scene's MJCF: the box's bottom at height q (its joint position), resting on a
    support whose top is at ``support`` (m), the box of ``mass`` (kg)."""
    s = scene
    hx, hz = s.box_half, s.box_half_height
    return f"""<mujoco model="contacthmm-lift">
 {_header(s.timestep, s.impratio)}
 <worldbody>
  <geom name="support" type="box" pos="0 0 {support - 0.05!r}" size="0.2 0.2 0.05" condim="3"/>
  <body name="box" pos="0 0 {hz!r}">
   <joint name="lift" type="slide" axis="0 0 1"/>
   <geom name="box" type="box" size="{hx!r} {hx!r} {hz!r}" mass="{mass!r}" condim="3"/>
  </body>
 </worldbody>
 {_actuator("lift", s.gain, s.damping)}
</mujoco>"""


def contact_normal_force(mj, model, data, geom_a: int, geom_b: int) -> float:
    """Total normal force (N) of the active contacts between two geoms (0 when they do not touch).

    ``mj`` is the ``mujoco`` module; a contact counts when MuJoCo reports it and its normal force
    is positive (a contact found within the margin but not pressing carries none).
    """
    import numpy as np

    total = 0.0
    f6 = np.zeros(6)
    pair = {geom_a, geom_b}
    for i in range(data.ncon):
        c = data.contact[i]
        if {int(c.geom1), int(c.geom2)} == pair:
            mj.mj_contactForce(model, data, i, f6)
            if f6[0] > 0:
                total += float(f6[0])
    return total
