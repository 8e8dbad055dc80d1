"""Fits whose results ``test_driver.py`` compares with the values recorded before the two
models shared one EM driver (``fixtures/driver_baseline.json``): the driver must leave every
number of every fit as it was (restart seeds, restart choice, fixed parts, warm starts).

``python -m tests.fitting._baseline_fits OUT.json`` writes the values of the code it runs on;
the fixture was written by the code before the driver (the two models' own EM loops, commit 3ec0f7d).
"""

from __future__ import annotations

import json
import sys
import warnings

import numpy as np

from contacthmm.lfd import GaussianHMM
from contacthmm.models.switching import SwitchingModel
from tests.models._synthetic import dataset

#: (name, constructor keywords) of the switching-model fits; "then" refits the fitted model
#: with other keywords (warm starts, fixed parts).
SWITCHING = [
    ("massindep-kmeans", dict(model="arhmm-massindep", n_modes=3, init="kmeans", max_iter=8, random_state=0), None),
    ("massindep-spectral-3", dict(model="arhmm-massindep", n_modes=3, init="spectral", n_init=3, max_iter=6,
                                  random_state=1), None),
    ("massdep-random-2", dict(model="arhmm-massdep", n_modes=3, init="random", n_init=2, max_iter=6,
                              random_state=2), None),
    ("std-kmeans", dict(model="starhmm-std", n_modes=3, features="box-hand", init="kmeans", max_iter=4,
                        random_state=3), None),
    ("ee-kmeans-3", dict(model="starhmm-ee", n_modes=3, features="box-hand", init="kmeans", n_init=3, max_iter=4,
                         random_state=4), None),
    ("ee-init-only", dict(model="starhmm-ee", n_modes=3, features="box-hand", init="kmeans", max_iter=0,
                          random_state=5), None),
    ("massindep-fixed-transitions", dict(model="arhmm-massindep", n_modes=3, init="kmeans", max_iter=6,
                                         random_state=6, fixed=("transitions",)), None),
    ("massindep-warm-fixed-emission", dict(model="arhmm-massindep", n_modes=3, init="kmeans", max_iter=3,
                                           random_state=7), dict(warm_start=True, fixed=("emission",), max_iter=4)),
    ("ee-warm", dict(model="starhmm-ee", n_modes=3, features="box-hand", init="kmeans", max_iter=2, random_state=8),
     dict(warm_start=True, max_iter=3)),
]

GAUSSIAN = [
    ("full", dict(n_states=3, max_iter=10, random_state=0), None),
    ("full-tol", dict(n_states=3, max_iter=50, tol=1e-4, random_state=0), None),
    ("diag-3", dict(n_states=3, covariance_type="diag", n_init=3, max_iter=10, random_state=1), None),
    ("spherical-random", dict(n_states=3, covariance_type="spherical", init_covariance="random", max_iter=10,
                              random_state=2), None),
    ("tied-data-raw", dict(n_states=3, covariance_type="tied", init_covariance="data", normalize=False,
                           max_iter=10, random_state=3), None),
    ("fixed-means", dict(n_states=3, max_iter=6, random_state=4, fixed=("means",)), None),
    ("fixed-covariances", dict(n_states=3, max_iter=6, random_state=5, fixed=("covariances",)), None),
    ("fixed-chain", dict(n_states=3, max_iter=6, random_state=6, fixed=("startprob", "transmat"), n_init=2), None),
    ("init-only", dict(n_states=3, max_iter=0, random_state=7), None),
    ("pseudo-count", dict(n_states=3, max_iter=8, random_state=8, pseudo_count=0.5), None),
    ("warm", dict(n_states=3, max_iter=3, random_state=9), dict(warm_start=True, max_iter=4)),
    ("randomstate", dict(n_states=3, max_iter=5, random_state="RandomState(10)"), None),
]


def push_data():
    return dataset((0.5, 1.5), 3, 1, 30)


def demonstrations():
    truth = GaussianHMM.from_params([0.6, 0.3, 0.1], [[0.8, 0.15, 0.05], [0.1, 0.8, 0.1], [0.05, 0.15, 0.8]],
                                    [[0.0, 1.0], [2.0, -1.0], [4.0, 3.0]],
                                    [np.eye(2) * 0.3, [[0.5, 0.2], [0.2, 0.4]], np.eye(2) * 0.2])
    return [truth.sample(40, random_state=s)[0] for s in range(5)]


def _arrays(obj) -> dict:
    return {k: np.asarray(v, float).ravel().tolist() for k, v in sorted(vars(obj).items())
            if k.endswith("_") and isinstance(v, np.ndarray) and v.dtype.kind == "f"}


def _kw(kw: dict) -> dict:
    kw = {"tol": 1e-10, **kw}   # most fits run to max_iter: every M-step counts
    if kw.get("random_state") == "RandomState(10)":
        return {**kw, "random_state": np.random.RandomState(10)}
    return kw


def switching_values(data) -> dict:
    out = {}
    for name, kw, then in SWITCHING:
        m = SwitchingModel(**_kw(kw)).fit(data)
        if then is not None:
            m.set_params(**then).fit(data)
        out[name] = {"history": m.history_, "log_likelihood": m.log_likelihood_, "n_iter": m.n_iter_,
                     "converged": m.converged_, "finals": [r.history[-1] for r in m.fit_reports_],
                     **{f"{p}.{k}": v for p, part in zip(("initial", "transitions", "emission"), m.parts_)
                        for k, v in _arrays(part).items()}}
    return out


def gaussian_values(seqs) -> dict:
    out = {}
    for name, kw, then in GAUSSIAN:
        m = GaussianHMM(**_kw(kw)).fit(seqs)
        if then is not None:
            m.set_params(**then).fit(seqs)
        out[name] = {"history": m.history_, "log_likelihood": m.log_likelihood_, "n_iter": m.n_iter_,
                     "converged": m.converged_, "finals": list(m.restart_objectives_),
                     **{k: np.asarray(getattr(m, k), float).ravel().tolist()
                        for k in ("startprob_", "transmat_", "means_", "covariances_", "state_weights_")}}
    return out


def values() -> dict:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return {"switching": switching_values(push_data()), "gaussian": gaussian_values(demonstrations())}


if __name__ == "__main__":
    with open(sys.argv[1], "w") as fh:
        json.dump(values(), fh, indent=0)
