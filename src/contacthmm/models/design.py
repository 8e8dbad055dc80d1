"""How trajectories become model inputs: emission targets and regressors, transition features.

For a trajectory with N actions the model has N modes rho_1..rho_N.  Step t (0-based row t)
holds

* target  y_t = s_t+1 - s_t over the ``state:`` dimensions (``command:`` ones are known),
* regressors x_t = [m, a_t, 1] by default; ``emission_inputs`` chooses among ``"mass"``,
  ``"actions"`` and ``"state"`` (s_t, a full AR model); the constant 1 is always last,
* features phi_t = the user's feature expressions evaluated at s_t and m (the transition
  rho_t -> rho_t+1 uses phi_t+1; the first mode uses phi_1).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from contacthmm.data.csv_format import MAX_ABS_VALUE, check_model_range
from contacthmm.data.trajectory import Trajectory
from contacthmm.errors import DataError, ModelError, ModelFileError
from contacthmm.parts.base import Batch

EMISSION_INPUTS = ("mass", "actions", "state")
DEFAULT_EMISSION_INPUTS = ("mass", "actions")


def _within_model_range(arr: np.ndarray) -> bool:
    """|x| <= MAX_ABS_VALUE for every entry (NaN fails too: the caller then searches the
    trajectories one by one, which reports only values out of range)."""
    return arr.size == 0 or bool(arr.max() <= MAX_ABS_VALUE and arr.min() >= -MAX_ABS_VALUE)


class Design:
    """The data layout a model was trained on and how it turns trajectories into a Batch.

    Parameters
    ----------
    state_names, command_names, action_names : sequences of str
        The layout (as in the CSV file).
    emission_inputs : sequence of {"mass", "actions", "state"}
        Regressors of the emission besides the constant.
    features : FeatureSet, str, sequence of str, or None
        Transition features (STARHMMs only), e.g. ``"box-hand, desired-hand, mass"``.
    """

    def __init__(self, state_names: Sequence[str], command_names: Sequence[str], action_names: Sequence[str],
                 emission_inputs: Sequence[str] = DEFAULT_EMISSION_INPUTS, features=None):
        from contacthmm.data.feature_expressions import FeatureSet

        self.state_names = tuple(state_names)
        self.command_names = tuple(command_names)
        self.action_names = tuple(action_names)
        inputs = tuple(emission_inputs)
        bad = [i for i in inputs if i not in EMISSION_INPUTS]
        if bad:
            raise ModelError(f"unknown emission input {bad[0]!r}; choose among {', '.join(EMISSION_INPUTS)}")
        self.emission_inputs = tuple(i for i in EMISSION_INPUTS if i in inputs)
        if features is None or (isinstance(features, (list, tuple)) and not features):
            self.features = None
        elif isinstance(features, FeatureSet):
            self.features = features
        else:
            self.features = FeatureSet.parse(features)
        if self.features is not None:
            known = set(self.state_names) | set(self.command_names) | {"mass"}
            for expr in self.features.expressions:
                for _, name in expr.terms:
                    if name not in known:
                        raise DataError(
                            f"feature {str(expr)!r} uses {name!r}, which is not a state or command of the data "
                            f"(states: {', '.join(self.state_names)}; commands: {', '.join(self.command_names) or 'none'})"
                        )

    # -- construction -------------------------------------------------------------------
    @classmethod
    def from_trajectories(cls, trajectories, emission_inputs=DEFAULT_EMISSION_INPUTS, features=None) -> "Design":
        trajs = list(trajectories)
        if not trajs:
            raise DataError("no trajectories given")
        t0 = trajs[0]
        return cls(t0.state_names, t0.command_names, t0.action_names, emission_inputs, features)

    # -- names --------------------------------------------------------------------------
    @property
    def uses_mass(self) -> bool:
        return "mass" in self.emission_inputs or (self.features is not None and self.features.uses_mass)

    @property
    def regressor_names(self) -> list[str]:
        names = []
        if "mass" in self.emission_inputs:
            names.append("mass")
        if "actions" in self.emission_inputs:
            names += [f"action:{a}" for a in self.action_names]
        if "state" in self.emission_inputs:
            names += [f"state:{s}" for s in self.state_names]
        return names + ["1"]

    @property
    def feature_names(self) -> list[str]:
        return [] if self.features is None else list(self.features.names)

    @property
    def command_action_index(self) -> list[int]:
        """For every command dimension, the column of the action that advances it."""
        return [self.action_names.index(c) for c in self.command_names]

    @property
    def n_targets(self) -> int:
        return len(self.state_names)

    @property
    def n_regressors(self) -> int:
        return len(self.regressor_names)

    @property
    def n_features(self) -> int:
        """Number of raw transition features F (0 without features)."""
        return len(self.feature_names)

    # -- building arrays ----------------------------------------------------------------
    def check(self, traj: Trajectory) -> None:
        for attr in ("state_names", "command_names", "action_names"):
            if tuple(getattr(traj, attr)) != getattr(self, attr):
                raise DataError(
                    f"trajectory {traj.id!r} has {attr.replace('_', ' ')} {list(getattr(traj, attr))}, but the model "
                    f"was trained on {list(getattr(self, attr))}"
                )

    def regressors(self, states: np.ndarray, actions: np.ndarray, mass: np.ndarray) -> np.ndarray:
        """x_t for n samples: states (n, D), actions (n, A), mass (n,) -> (n, R)."""
        cols = []
        if "mass" in self.emission_inputs:
            cols.append(np.asarray(mass, float)[:, None])
        if "actions" in self.emission_inputs:
            cols.append(actions)
        if "state" in self.emission_inputs:
            cols.append(states)
        out = np.empty((len(states), sum(c.shape[1] for c in cols) + 1))
        j = 0
        for c in cols:  # filled in place: one array instead of the pieces and their hstack
            out[:, j:j + c.shape[1]] = c
            j += c.shape[1]
        out[:, j] = 1.0
        return out

    def features_at(self, states: np.ndarray, commands: np.ndarray, mass: np.ndarray) -> np.ndarray | None:
        """phi for n samples: states (n, D), commands (n, C), mass (n,) -> (n, F), or None."""
        if self.features is None:
            return None
        cols = {n: states[:, i] for i, n in enumerate(self.state_names)}
        cols.update({n: commands[:, i] for i, n in enumerate(self.command_names)})
        return self.features.evaluate_columns(cols, mass)

    def batch(self, trajectories, mass=None) -> Batch:
        """Prepare trajectories for a model.

        Parameters
        ----------
        trajectories : sequence of Trajectory
        mass : None, float, or array (S,)
            Mass to use instead of the trajectories' own (mass estimation evaluates candidates).

        The arrays are built on the concatenation of all trajectories (a fixed number of numpy
        calls, not a dozen per trajectory), and the value range is checked there with two
        reductions per array; only when that fails is each trajectory searched, so the error
        names the trajectory, step and column as :func:`check_model_range` does.
        """
        trajs = list(trajectories)
        if not trajs:
            raise DataError("no trajectories given")
        try:
            for t in trajs:
                self.check(t)
        except DataError:
            check_model_range(trajs)  # a value out of range is reported before a layout mismatch
            raise
        states = np.concatenate([t.states for t in trajs])        # (T_total + S, D): s_0..s_N of each
        commands = np.concatenate([t.commands for t in trajs])    # (T_total + S, C)
        actions = np.concatenate([t.actions for t in trajs])      # (T_total, A)
        own = np.array([np.nan if t.mass is None else t.mass for t in trajs], float)
        if not (_within_model_range(states) and _within_model_range(commands) and _within_model_range(actions)
                and not np.any(np.abs(own) > MAX_ABS_VALUE)):
            # beyond the range squares overflow: a DataError naming the value, not NaN later
            check_model_range(trajs)
        if mass is None:
            masses = own
        else:
            masses = np.broadcast_to(np.asarray(mass, float), (len(trajs),)).copy()
            if np.any(np.abs(masses) > MAX_ABS_VALUE):
                raise DataError(f"mass {float(masses[np.abs(masses) > MAX_ABS_VALUE][0])!r} is outside the range a model "
                                f"can compute with (|x| <= {MAX_ABS_VALUE:g})")
        if self.uses_mass and np.any(~np.isfinite(masses)):
            bad = trajs[int(np.flatnonzero(~np.isfinite(masses))[0])].id
            raise DataError(
                f"trajectory {bad!r} has no mass, but this model uses the mass (in its emission or features); "
                "give the mass in the data, or estimate it with estimate-mass"
            )
        lengths = np.fromiter((t.n_steps for t in trajs), dtype=np.int64, count=len(trajs))
        # row of s_t (t = 0..N-1) of every model step in the concatenated states: each
        # trajectory's s_N has no step of its own
        rows = np.arange(int(lengths.sum())) + np.repeat(np.arange(len(trajs)), lengths)
        s_t = states[rows]
        mass_rows = np.repeat(masses, lengths)
        return Batch(
            lengths=lengths,
            targets=states[rows + 1] - s_t,
            regressors=self.regressors(s_t, actions, mass_rows),
            features=self.features_at(s_t, commands[rows], mass_rows),
            mass=masses, ids=[t.id for t in trajs],
        )

    # -- files --------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"state_names": list(self.state_names), "command_names": list(self.command_names),
                "action_names": list(self.action_names), "emission_inputs": list(self.emission_inputs),
                "features": None if self.features is None else self.features.to_json()}

    @classmethod
    def from_dict(cls, d: dict) -> "Design":
        try:
            from contacthmm.data.feature_expressions import FeatureSet
            feats = None if d.get("features") is None else FeatureSet.from_json(d["features"])
            return cls(d["state_names"], d["command_names"], d["action_names"], d["emission_inputs"], feats)
        except KeyError as exc:
            raise ModelFileError(f"model file: design misses field {exc}") from None
        except (DataError, ModelError) as exc:
            raise ModelFileError(f"model file: bad design: {exc}") from None
