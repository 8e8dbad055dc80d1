"""Known ARHMMs to sample data from (shared by the foundation tests)."""

import numpy as np

from contacthmm.data.trajectory import Trajectory
from contacthmm.inference.prediction import sample_trajectory
from contacthmm.models.design import Design
from contacthmm.models.switching import SwitchingModel
from contacthmm.parts.emission_residual import ResidualGaussianEmission
from contacthmm.parts.initial import CategoricalInitial, MassDependentInitial
from contacthmm.parts.transitions_stationary import MassDependentTransitions, StationaryTransitions

MASSES = np.array([0.5, 1.0, 1.5])


def template(n_steps=40, mass=1.0, tid="t"):
    """A trajectory layout: states hand, box; command desired advanced by action 0.01."""
    N = n_steps
    desired = 0.01 * np.arange(N + 1)
    return Trajectory(id=tid, states=np.zeros((N + 1, 2)), state_names=("hand", "box"),
                      actions=np.full((N, 1), 0.01), action_names=("desired",),
                      commands=desired[:, None], command_names=("desired",), mass=mass)


def emission():
    """Three modes: hand moves alone / nothing moves / both move, slower for heavier boxes."""
    em = ResidualGaussianEmission(3, 2, 3)  # regressors [mass, action, 1]
    em.A_[0] = [[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]]
    em.A_[1] = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    em.A_[2] = [[-0.004, 1.0, 0.0], [-0.004, 1.0, 0.0]]
    em.Sigma_[:] = np.diag([1e-6, 1e-6])
    return em


def massindep_model():
    design = Design(("hand", "box"), ("desired",), ("desired",))
    ini = CategoricalInitial(3)
    ini.log_pi_ = np.log([0.9, 0.05, 0.05])
    tr = StationaryTransitions(3)
    tr.log_T_ = np.log([[0.9, 0.08, 0.02], [0.02, 0.9, 0.08], [0.02, 0.03, 0.95]])
    return SwitchingModel.from_parts("arhmm-massindep", design, ini, tr, emission())


def massdep_model():
    design = Design(("hand", "box"), ("desired",), ("desired",), emission_inputs=("actions",))
    K = 3
    ini = MassDependentInitial(K)
    ini.mass_settings_ = MASSES.copy()
    ini.log_pi_ = np.log(np.tile([0.9, 0.05, 0.05], (3, 1)))
    tr = MassDependentTransitions(K)
    tr.mass_settings_ = MASSES.copy()
    stay = [0.95, 0.8, 0.5]  # heavier boxes load longer
    T = []
    for p in stay:
        T.append([[0.85, 0.13, 0.02], [0.01, p, 0.99 - p], [0.01, 0.01, 0.98]])
    tr.log_T_ = np.log(np.array(T))
    em = ResidualGaussianEmission(3, 2, 2)  # [action, 1]
    em.A_[0] = [[1.0, 0.0], [0.0, 0.0]]
    em.A_[1] = [[0.0, 0.0], [0.0, 0.0]]
    em.A_[2] = [[1.0, 0.0], [1.0, 0.0]]
    em.Sigma_[:] = np.diag([1e-6, 1e-6])
    return SwitchingModel.from_parts("arhmm-massdep", design, ini, tr, em)


def sample_set(model, n_per_mass, n_steps, seed, masses=MASSES):
    """Trajectories sampled from ``model``, with their true mode paths as meta:mode."""
    rng = np.random.default_rng(seed)
    out = []
    for m in masses:
        for i in range(n_per_mass):
            tpl = template(n_steps, float(m), f"m{m:g}-{i}")
            p = sample_trajectory(model, tpl, 1, rng=rng)
            modes = np.append(p.modes[0], p.modes[0][-1]).astype(str)
            out.append(tpl.replace(states=p.states[0], meta={"mode": modes}))
    return out
