"""Trajectory prediction by sampling (Kroemer & Peters 2017, Section III-E).

Given s_1, the mass m and the actions a_1..a_N, sample the first mode
rho_1 ~ p_init(. | phi_1, m), then alternately

    s_t+1 = s_t + y_t,   y_t ~ N(A_rho_t x_t, Sigma_rho_t),      x_t = [m, a_t, 1]
    rho_t+1 ~ p_mode(. | rho_t, phi_t+1, m)

``command:`` dimensions are advanced by their actions, never sampled.  For STARHMM-EE,
sampling rho_t+1 from the row of A_t = diag(1 - e) + e init^T is the same as sampling the
termination eps_t and then, if eps_t = 1, the initiation: the marginal is identical.

The prediction error (Section III-E) is the RMSE over the modelled state dimensions
(hand and box positions), all predicted steps s_2..s_N+1, all samples and all trajectories.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contacthmm.errors import DataError
from contacthmm.limits import MAX_SAMPLES, check_count, check_memory
from contacthmm.random_state import check_random_state

#: Number of sampled trajectories per test trajectory (the paper's value).
DEFAULT_N_SAMPLES = 50


@dataclass(frozen=True)
class Prediction:
    """Sampled predictions of one trajectory.

    Attributes
    ----------
    trajectory_id : str
    states : array (n_samples, N+1, D)
        Predicted modelled states; ``states[:, 0]`` is the given s_1.
    modes : int array (n_samples, N)
        Sampled modes rho_1..rho_N.
    commands : array (N+1, C)
        The commanded dimensions (known, the same for every sample).
    """

    trajectory_id: str
    states: np.ndarray
    modes: np.ndarray
    commands: np.ndarray

    @property
    def mean(self) -> np.ndarray:
        """Mean predicted states over the samples, (N+1, D)."""
        return self.states.mean(axis=0)


class _NotStackable(Exception):
    """A part drew random numbers in a way :class:`_StackedStreams` cannot split by trajectory."""


class _StackedStreams:
    """The random draws of several trajectories' generators, stacked along the first axis.

    The samplers of the registry's parts draw once per call, ``random(n)`` or
    ``standard_normal((n, D))`` with n = the number of rows.  Rows j*S .. (j+1)*S - 1 belong to
    trajectory j, so serving each block from that trajectory's own generator gives every
    generator exactly the sequence of calls it would see when its trajectory is sampled alone:
    the samples are the same, while the arithmetic runs once per step for all trajectories
    instead of once per trajectory.  Any other draw (a part of one's own that calls, e.g.,
    ``rng.choice``) raises :class:`_NotStackable`, and :func:`predict` samples one trajectory at
    a time instead.
    """

    def __init__(self, rngs, block: int):
        self.rngs = list(rngs)
        self.block = int(block)

    def _split(self, size):
        shape = (size,) if np.ndim(size) == 0 else tuple(size)
        if not shape or shape[0] != self.block * len(self.rngs):
            raise _NotStackable(f"a draw of shape {shape} does not cover {len(self.rngs)} blocks of {self.block} rows")
        return (self.block,) + shape[1:]

    def random(self, size=None):
        part = self._split(size)
        return np.concatenate([r.random(part) for r in self.rngs])

    def standard_normal(self, size=None):
        part = self._split(size)
        return np.concatenate([r.standard_normal(part) for r in self.rngs])

    def __getattr__(self, name):
        raise _NotStackable(f"Generator.{name} cannot be split by trajectory")


def _sample_group(model, trajectories, n_samples: int, masses, rngs) -> list[Prediction]:
    """Sample ``n_samples`` predictions of trajectories of one length at once (see
    :class:`_StackedStreams`: trajectory j's samples come from ``rngs[j]`` alone)."""
    initial, transitions, emission = model.parts_
    design = model.design_
    G, S, N, D = len(trajectories), int(n_samples), trajectories[0].n_steps, len(design.state_names)
    n = G * S
    mvec = np.repeat(np.asarray(masses, float), S)
    actions = np.stack([t.actions for t in trajectories])  # (G, N, A)
    C = trajectories[0].commands.shape[1]
    commands = np.stack([t.commands for t in trajectories])  # (G, N+1, C)
    if C:
        idx = design.command_action_index
        commands = commands[:, :1] + np.concatenate([np.zeros((G, 1, len(idx))), np.cumsum(actions[:, :, idx], axis=1)],
                                                    axis=1)
    states = np.empty((n, N + 1, D))
    states[:, 0] = np.repeat(np.stack([t.states[0] for t in trajectories]), S, axis=0)
    modes = np.empty((n, N), dtype=np.int64)
    rng = rngs[0] if G == 1 else _StackedStreams(rngs, S)

    def rows(a):  # (G, k) -> (G S, k): every trajectory's row once per sample
        return np.repeat(a, S, axis=0)

    def feats(t: int):
        return design.features_at(states[:, t], rows(commands[:, t]), mvec)

    rho = initial.sample(feats(0), mvec, rng)
    for t in range(N):
        modes[:, t] = rho
        x = design.regressors(states[:, t], rows(actions[:, t]), mvec)
        states[:, t + 1] = states[:, t] + emission.sample(rho, rng, regressors=x)
        if t < N - 1:
            rho = transitions.sample(rho, feats(t + 1), mvec, rng)
    return [Prediction(tr.id, states[j * S:(j + 1) * S], modes[j * S:(j + 1) * S], commands[j])
            for j, tr in enumerate(trajectories)]


#: Bytes of working memory per sampled value (the samples, the draws and the modes, float64).
BYTES_PER_SAMPLED_VALUE = 4 * 8


def sampled_values(trajectories, n_samples: int) -> int:
    """Values ``predict`` samples: steps x (state + command dimensions + the mode) x samples."""
    return sum(len(t) * (t.states.shape[1] + t.commands.shape[1] + 1) for t in trajectories) * int(n_samples)


def _check_for_sampling(model, trajectory, n_samples, mass) -> float:
    """The mass to predict ``trajectory`` with (NaN: none needed), after checking the inputs."""
    check_count(n_samples, "n_samples", MAX_SAMPLES, error=DataError)
    model._check_fitted()
    model.design_.check(trajectory)
    m = trajectory.mass if mass is None else float(mass)
    if m is None:
        if model.design_.uses_mass:
            raise DataError(f"trajectory {trajectory.id!r} has no mass; prediction with this model needs one")
        m = np.nan
    return float(m)


def sample_trajectory(model, trajectory, n_samples: int = DEFAULT_N_SAMPLES, *, mass=None,
                      rng: np.random.Generator | None = None) -> Prediction:
    """Sample ``n_samples`` predictions of one trajectory from its s_1, mass and actions.

    Parameters
    ----------
    model : SwitchingModel (fitted)
    trajectory : Trajectory
        Supplies s_1, the commands at step 1, the actions and (unless ``mass`` is given) the mass.
    n_samples : int
    mass : float, optional
        Mass to predict with instead of the trajectory's.
    rng : numpy Generator
    """
    m = _check_for_sampling(model, trajectory, n_samples, mass)
    model.check_sample_rate([trajectory], "prediction")
    rng = np.random.default_rng() if rng is None else rng
    return _sample_group(model, [trajectory], n_samples, [m], [rng])[0]


def predict(model, trajectories, n_samples: int = DEFAULT_N_SAMPLES, *, random_state=None) -> list[Prediction]:
    """Sampled predictions of every trajectory (independent streams from ``random_state``).

    Trajectory i's samples are ``sample_trajectory(model, t_i, n_samples, rng=default_rng(seed_i))``
    with seed_i the i-th of ``len(trajectories)`` integers drawn from ``random_state``;
    trajectories of equal length are sampled together (the same numbers, fewer array calls).
    """
    from contacthmm.data.trajectory import trajectory_list

    trajs = trajectory_list(trajectories)
    model.check_sample_rate(trajs, "prediction")
    masses = [_check_for_sampling(model, t, n_samples, None) for t in trajs]
    check_memory(BYTES_PER_SAMPLED_VALUE * sampled_values(trajs, n_samples),
                 f"{n_samples} samples of {len(trajs)} trajectories", "use fewer samples or trajectories",
                 error=DataError)
    seeds = check_random_state(random_state).integers(2**63 - 1, size=len(trajs))
    by_length: dict = {}
    for i, t in enumerate(trajs):
        by_length.setdefault(t.n_steps, []).append(i)
    out = [None] * len(trajs)
    for idx in by_length.values():
        try:
            group = _sample_group(model, [trajs[i] for i in idx], n_samples, [masses[i] for i in idx],
                                  [np.random.default_rng(seeds[i]) for i in idx])
        except _NotStackable:  # fresh generators: the same samples, one trajectory at a time
            group = [_sample_group(model, [trajs[i]], n_samples, [masses[i]], [np.random.default_rng(seeds[i])])[0]
                     for i in idx]
        for i, p in zip(idx, group):
            out[i] = p
    return out


def squared_errors(predictions, trajectories) -> list[np.ndarray]:
    """Squared prediction errors of every trajectory, (n_samples, N, D) each (steps s_2..s_N+1)."""
    out = []
    for p, t in zip(predictions, trajectories):
        if p.trajectory_id != t.id or p.states.shape[1] != len(t):
            raise DataError(f"prediction {p.trajectory_id!r} does not belong to trajectory {t.id!r}")
        out.append((p.states[:, 1:] - t.states[None, 1:]) ** 2)
    return out


def prediction_rmse(predictions, trajectories) -> float:
    """RMSE over all modelled dimensions, predicted steps, samples and trajectories."""
    se = squared_errors(predictions, list(trajectories))
    return float(np.sqrt(np.sum([e.sum() for e in se]) / np.sum([e.size for e in se])))


def rmse_by_horizon(predictions, trajectories) -> np.ndarray:
    """RMSE at each prediction horizon h = 1, 2, ... (steps after s_1), pooled over trajectories
    that are long enough; (H_max,) with H_max the longest trajectory's N."""
    se = squared_errors(predictions, list(trajectories))
    H = max(e.shape[1] for e in se)
    tot, cnt = np.zeros(H), np.zeros(H)
    for e in se:
        h = e.shape[1]
        tot[:h] += e.sum(axis=(0, 2))
        cnt[:h] += e.shape[0] * e.shape[2]
    return np.sqrt(tot / np.maximum(cnt, 1))
