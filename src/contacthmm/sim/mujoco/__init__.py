"""The ARHMM paper's pushing and lifting experiments on the MuJoCo physics engine.

Needs the optional ``mujoco`` package (``pip install 'contacthmm[mujoco]'``); without it every
simulation raises :class:`MujocoMissingError` saying how to install it.

- :mod:`.scenes`: :class:`PushScene`, :class:`LiftScene` and their MJCF (built in code);
- :mod:`.push`: :func:`simulate_push` (one trial), :data:`SLIP_SPEED`, :data:`MUJOCO_PUSH_NOISE`;
- :mod:`.lift`: :func:`simulate_lift`;
- :mod:`.datasets`: :func:`push_dataset`, :func:`lift_dataset` (parallel over trials, cached);
- :mod:`.cache`: where the simulated data sets are cached.

The data have the analytic simulators' columns (:mod:`contacthmm.sim.push`,
:mod:`contacthmm.sim.lift`), so every model, split and command takes them alike.
"""

from contacthmm.sim.mujoco._deps import INSTALL_HINT, MujocoMissingError, mujoco_version, require_mujoco
from contacthmm.sim.mujoco.cache import CACHE_ENV, default_cache_dir
from contacthmm.sim.mujoco.datasets import lift_dataset, push_dataset
from contacthmm.sim.mujoco.lift import simulate_lift
from contacthmm.sim.mujoco.push import MUJOCO_PUSH_NOISE, SLIP_SPEED, simulate_push
from contacthmm.sim.mujoco.scenes import SCENE_VERSION, LiftScene, PushScene

__all__ = ["push_dataset", "lift_dataset", "simulate_push", "simulate_lift", "PushScene", "LiftScene",
           "SLIP_SPEED", "MUJOCO_PUSH_NOISE", "SCENE_VERSION", "MujocoMissingError", "INSTALL_HINT",
           "require_mujoco", "mujoco_version", "CACHE_ENV", "default_cache_dir"]
