"""Every model part against the contract of ``contacthmm.parts.base`` (the pattern of
scikit-learn's common estimator checks): one parametrised set of checks over all parts.

* conformance: the part is an instance of its Protocol, and its methods take the Protocol's
  parameters under the same names;
* ``to_dict`` / ``from_dict`` round trip is exact (through JSON text), and the loaded part
  computes bit-identical log probabilities;
* after ``initialize``, ``m_step`` never lowers the part's own expected complete-data objective
  plus ``log_prior`` (computed here from the engine's posterior, independently of the M-step),
  and ``log_prior`` stays finite;
* ``sample`` has the documented shapes and support, and its frequencies follow the part's own
  probabilities.
"""

import inspect
import json
from typing import Protocol

import numpy as np
import pytest

from contacthmm.engine import messages
from contacthmm.lfd.hmm import GaussianHMM
from contacthmm.models.design import Design
from contacthmm.models.registry import PRESETS, build_parts, registered_parts
from contacthmm.parts.base import Batch, EmissionPart, InitialPart, TransitionPart
from contacthmm.parts.emission_gaussian import GaussianEmission
from contacthmm.parts.transitions_entry_exit import EntryExitInitial, EntryExitTransitions
from tests.models._synthetic import dataset

K = 3
FEATURES = "box-hand, desired-hand, mass"
# (role, kind): every part of the registry (the switching models' parts), and the LfD paper's
# Gaussian HMM's emission (its initial and transition parts are registered ones)
CASES = [(role, kind) for role, kind, _ in registered_parts()] + [("emission", "gaussian-hmm")]
PROTOCOL = {"initial": InitialPart, "transitions": TransitionPart, "emission": EmissionPart}
ROLE_INDEX = {"initial": 0, "transitions": 1, "emission": 2}


def _case_id(case):
    return f"{case[0]}-{case[1]}"


@pytest.fixture(scope="module")
def data():
    trajs = dataset([0.5, 1.0, 1.5], 2, seed=21, n_steps=20)
    design = Design(("hand", "box"), ("desired",), ("desired",), features=FEATURES)
    batch = design.batch(trajs)
    labels = np.concatenate([t.meta["mode"][:-1] for t in trajs]).astype(np.int64)
    # a third of the labels wrong: the initialised parts then give a soft posterior
    rng = np.random.default_rng(3)
    wrong = rng.random(len(labels)) < 1 / 3
    labels[wrong] = rng.integers(K, size=int(wrong.sum()))
    obs = np.hstack([batch.targets, batch.features])
    return batch, Batch(lengths=batch.lengths, obs=obs, ids=batch.ids), labels, design


def _parts(case, data):
    """Fresh (initial, transitions, emission) of a composition holding the case's part, and the
    batch they use: the preset with that part, else ARHMM-MassIndep's other parts."""
    batch, obs_batch, _, design = data
    role, kind = case
    if kind == "gaussian-hmm":
        return GaussianHMM(K)._new_parts(obs_batch.obs.shape[1]), obs_batch
    preset = next((m for m, kinds in PRESETS.items() if kinds[role] == kind), "arhmm-massindep")
    return build_parts({role: kind}, preset, K, design, {}), batch


def _initialized(case, data):
    parts, batch = _parts(case, data)
    for p in parts:
        p.initialize(batch, data[2])
    return parts, batch


def _from_dict(part, d, parts):
    if isinstance(part, EntryExitInitial):
        return type(part).from_dict(d, transitions=parts[1])
    return type(part).from_dict(d)


def _log_outputs(part, batch):
    if isinstance(part, InitialPart):
        return [part.log_initial(batch)]
    if isinstance(part, TransitionPart):
        tr = part.log_transitions(batch)
        return [tr.log_A, tr.a_idx] if isinstance(tr, messages.DenseTransitions) else [tr.log_e, tr.log_init, tr.stay()]
    return [part.log_likelihoods(batch)]


def _objective(part, batch, post, xi):
    """The part's own expected complete-data log-likelihood term under ``post`` + its log prior."""
    def wsum(w, logp):
        return float(np.sum(np.where(w > 0, w * logp, 0.0)))

    if isinstance(part, EntryExitInitial):
        q = wsum(post.first_gamma, part.log_initial(batch))
    elif isinstance(part, InitialPart):
        q = wsum(post.first_gamma, part.log_initial(batch))
    elif isinstance(part, EntryExitTransitions):
        tr = part.log_transitions(batch)
        stay = np.maximum(post.gamma[batch.prev_rows] - post.q_term, 0.0)
        first = part.log_initiation_at(batch.features[batch.first_rows])
        q = (wsum(stay, tr.stay()) + wsum(post.q_term, tr.log_e) + wsum(post.q_init, tr.log_init)
             + wsum(post.first_gamma, first))
    elif isinstance(part, TransitionPart):
        tr = part.log_transitions(batch)
        q = wsum(xi, tr.log_A[tr.a_idx])
    else:
        q = wsum(post.gamma, part.log_likelihoods(batch))
    return q + part.log_prior()


@pytest.mark.parametrize("case", CASES, ids=_case_id)
def test_part_conforms_to_its_protocol(case, data):
    role = case[0]
    parts, _ = _parts(case, data)
    part, proto = parts[ROLE_INDEX[role]], PROTOCOL[role]
    assert isinstance(part, proto)
    assert isinstance(part.kind, str) and part.n_modes == K
    methods = {name: member for klass in reversed(proto.__mro__) if klass not in (object, Protocol)
               for name, member in vars(klass).items() if not name.startswith("_") and callable(member)}
    assert {"m_step", "initialize", "log_prior", "to_dict", "describe", "sample"} <= set(methods)
    for name, member in methods.items():
        want = list(inspect.signature(member).parameters)[1:]
        have = list(inspect.signature(getattr(part, name)).parameters)
        assert have[:len(want)] == want, f"{type(part).__name__}.{name}{have} does not take {want}"
        for extra in have[len(want):]:  # anything more is optional
            assert inspect.signature(getattr(part, name)).parameters[extra].default is not inspect.Parameter.empty


@pytest.mark.parametrize("case", CASES, ids=_case_id)
def test_round_trip_is_exact(case, data):
    parts, batch = _initialized(case, data)
    post = _posterior(parts, batch)
    for p in parts:  # parameters off the initial values, so that nothing is a default
        p.m_step(batch, post)
    part = parts[ROLE_INDEX[case[0]]]
    d = part.to_dict()
    text = json.dumps(d, allow_nan=False)
    back = _from_dict(part, json.loads(text), parts)
    assert json.dumps(back.to_dict(), allow_nan=False) == text
    for a, b in zip(_log_outputs(part, batch), _log_outputs(back, batch)):
        np.testing.assert_array_equal(a, b)


def _posterior(parts, batch):
    initial, transitions, emission = parts
    return messages.smooth(initial.log_initial(batch), transitions.log_transitions(batch),
                           emission.log_likelihoods(batch), batch.lengths)


@pytest.mark.parametrize("case", CASES, ids=_case_id)
def test_m_step_never_lowers_its_objective(case, data):
    parts, batch = _initialized(case, data)
    initial, transitions, emission = parts
    post = _posterior(parts, batch)
    xi = messages.pairwise_marginals(initial.log_initial(batch), transitions.log_transitions(batch),
                                     emission.log_likelihoods(batch), batch.lengths)
    part = parts[ROLE_INDEX[case[0]]]
    values = [_objective(part, batch, post, xi)]
    assert np.isfinite(part.log_prior()) and np.isfinite(values[0])
    for _ in range(2):  # from the initialisation, then from its own optimum
        part.m_step(batch, post)
        assert np.isfinite(part.log_prior())
        values.append(_objective(part, batch, post, xi))
    tol = 1e-9 * max(1.0, abs(values[0]))
    assert values[1] >= values[0] - tol and values[2] >= values[1] - tol, values
    if not isinstance(part, EntryExitInitial):  # (which has nothing to fit, on purpose)
        assert values[1] > values[0] + tol  # soft posteriors differ from the hard labels


@pytest.mark.parametrize("case", CASES, ids=_case_id)
def test_sample_shapes_support_and_frequencies(case, data):
    parts, batch = _initialized(case, data)
    part = parts[ROLE_INDEX[case[0]]]
    rng = np.random.default_rng(0)
    n = 20_000
    row = 7  # one transition row of the batch, evaluated n times
    feats = None if batch.features is None else np.repeat(batch.features[[row]], n, axis=0)
    mass = np.full(n, 0.5 if batch.mass is None else batch.mass[0])
    if isinstance(part, InitialPart):
        z = part.sample(feats, mass, rng)
        p = np.exp(part.log_initial_at(feats[:1] if feats is not None else None, mass[:1])[0])
    elif isinstance(part, TransitionPart):
        prev = np.ones(n, dtype=np.int64)
        z = part.sample(prev, feats, mass, rng)
        p = np.exp(part.log_matrix(feats[:1] if feats is not None else None, mass[:1])[0, 1])
        tr = part.log_transitions_at(feats[:3] if feats is not None else None, mass[:3])
        dense = tr if isinstance(tr, messages.DenseTransitions) else tr.dense()
        np.testing.assert_allclose(dense.log_A[dense.a_idx], part.log_matrix(
            feats[:3] if feats is not None else None, mass[:3]), rtol=1e-12, atol=1e-12)
    else:
        modes = np.repeat(np.arange(K), n // K)
        kw = {} if isinstance(part, GaussianEmission) else {"regressors": np.repeat(batch.regressors[[row]],
                                                                                     len(modes), axis=0)}
        y = part.sample(modes, rng, **kw)
        dim = y.shape[1]
        assert y.shape == (len(modes), dim) and np.all(np.isfinite(y))
        mean = part.means_ if isinstance(part, GaussianEmission) else part.A_ @ batch.regressors[row]
        cov = part.covariances_ if isinstance(part, GaussianEmission) else part.Sigma_
        for k in range(K):
            yk = y[modes == k]
            np.testing.assert_allclose(yk.mean(0), mean[k], atol=5 * np.sqrt(np.diagonal(cov[k]) / len(yk)).max())
        return
    assert z.shape == (n,) and np.issubdtype(z.dtype, np.integer)
    assert z.min() >= 0 and z.max() < K
    np.testing.assert_allclose(np.bincount(z, minlength=K) / n, p, atol=4 * np.sqrt(0.25 / n))


@pytest.mark.parametrize("case", CASES, ids=_case_id)
def test_describe_takes_optional_names(case, data):
    parts, batch = _initialized(case, data)
    part = parts[ROLE_INDEX[case[0]]]
    plain = part.describe()
    assert plain and all(isinstance(line, str) for line in plain)
    assert part.describe(None) == plain
