"""hmmlearn's own GaussianHMM tests, all four covariance types, run on our GaussianHMM.

The tests are not copied: ``hmmlearn.tests.test_gaussian_hmm`` is loaded from the installed
hmmlearn package (the test extra) when this module is collected, and its
``TestGaussianHMMWith{Spherical,Diagonal,Full,Tied}Covars`` classes are subclassed here so that
pytest collects them.  While each test runs, the name ``hmm`` in that module's namespace -- the
module through which the tests reach ``hmm.GaussianHMM`` -- is replaced by a namespace holding
the renaming adapter ``_hmmlearn_names.HmmlearnNames`` instead of hmmlearn's class.

hmmlearn's conftest seeds numpy's and Python's global generators once per session from the
environment variable ``HMMLEARN_SEED`` (random when unset); the ``"tied"`` set-up draws its
covariance from numpy's global generator.  Here the seed is pinned (:data:`HMMLEARN_SEED`,
overridable through the same variable) and set before every test, so a run and any selection
of tests are reproducible.

Known differences, each an expected failure (strict: it must keep failing, or the mark goes):
:data:`KNOWN_DIFFERENCES`.
"""

import importlib
import os
import random
import types

import numpy as np
import pytest

from tests.ecosystem._hmmlearn_names import HmmlearnNames

#: The seed of numpy's and Python's global generators before every test (hmmlearn's variable).
HMMLEARN_SEED = int(os.environ.get("HMMLEARN_SEED", "0"))

_errors = np.geterr()
hmmlearn_tests = importlib.import_module("hmmlearn.tests.test_gaussian_hmm")
np.seterr(**_errors)   # hmmlearn's test package sets numpy to warn on underflow when imported

#: Tests asserting one of hmmlearn's own numerical failures, which our engine does not have.
KNOWN_DIFFERENCES = {
    "test_underflow_from_scaling[scaling]": (
        "hmmlearn's scaled forward pass underflows on the outlier 10000 and raises ValueError; ours "
        "recomputes a sequence whose scaled recursion under- or overflows in log space, so the fit "
        "succeeds (as hmmlearn's own 'log' implementation does in the same test)"),
}


@pytest.fixture(autouse=True)
def _ours_in_hmmlearns_tests(request, monkeypatch):
    reason = KNOWN_DIFFERENCES.get(request.node.name)
    if reason is not None:
        request.applymarker(pytest.mark.xfail(reason=reason, strict=True))
    monkeypatch.setattr(hmmlearn_tests, "hmm", types.SimpleNamespace(GaussianHMM=HmmlearnNames))
    np.random.seed(HMMLEARN_SEED)
    random.seed(HMMLEARN_SEED)


class TestGaussianHMMWithSphericalCovars(hmmlearn_tests.TestGaussianHMMWithSphericalCovars):
    pass


class TestGaussianHMMWithDiagonalCovars(hmmlearn_tests.TestGaussianHMMWithDiagonalCovars):
    pass


class TestGaussianHMMWithFullCovars(hmmlearn_tests.TestGaussianHMMWithFullCovars):
    pass


class TestGaussianHMMWithTiedCovars(hmmlearn_tests.TestGaussianHMMWithTiedCovars):
    pass
