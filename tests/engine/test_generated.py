"""Kernels generated from a part's row function: a toy Laplace residual emission defined here."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from contacthmm.engine import dispatch, generated, messages
from contacthmm.parts.base import Batch

ROOT = pathlib.Path(__file__).resolve().parents[2]


def laplace_log_density(y, t, X, A, log_norm, inv_scale, k, r):
    """log prod_i Laplace(y_ti | (A_k x_t)_i, b_ki) = log_norm_k - sum_i |y_ti - (A_k x_t)_i| / b_ki."""
    v = log_norm[k]
    for i in range(y.shape[1]):
        m = 0.0
        for j in range(X.shape[1]):
            m += A[k, i, j] * X[t, j]
        r[i] = y[t, i] - m
        v -= abs(r[i]) * inv_scale[k, i]
    return v


class LaplaceResidual:
    """A residual emission y_t | rho_t = k ~ prod_i Laplace((A_k x_t)_i, b_ki), with a row function."""

    def __init__(self, A, scale):
        self.A_ = np.asarray(A, float)
        self.scale_ = np.asarray(scale, float)
        self.n_modes = self.A_.shape[0]

    def log_likelihoods(self, batch):
        """The same maths in numpy: the general path's own result."""
        resid = batch.targets[:, None, :] - np.einsum("kir,tr->tki", self.A_, batch.regressors)
        return -np.sum(np.abs(resid) / self.scale_ + np.log(2.0 * self.scale_), axis=2)

    def row_parameters(self):
        return {"row": "laplace-residual", "log_density": laplace_log_density, "n_modes": self.n_modes,
                "parameters": (self.A_, -np.sum(np.log(2.0 * self.scale_), axis=1), 1.0 / self.scale_)}


def _problem(seed=0, K=3, Dy=2, R=3, lengths=(5, 1, 40, 17)):
    rng = np.random.default_rng(seed)
    T = int(np.sum(lengths))
    X = np.hstack([rng.normal(size=(T, R - 1)), np.ones((T, 1))])
    y = rng.laplace(size=(T, Dy))
    part = LaplaceResidual(rng.normal(size=(K, Dy, R)), rng.uniform(0.3, 2.0, size=(K, Dy)))
    return part, Batch(lengths=np.asarray(lengths), targets=y, regressors=X)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv(generated.CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.setattr(generated, "_BUILT", {})
    return tmp_path / "cache" / "kernels"


def test_the_generated_kernel_equals_the_parts_own_maths(cache):
    part, batch = _problem()
    got = generated.emission_log_likelihoods(part.row_parameters(), batch.targets, batch.regressors)
    np.testing.assert_allclose(got, part.log_likelihoods(batch), rtol=1e-12, atol=1e-12)
    # written once, as a module named by the hash of its source, which holds the row's source
    files = sorted(cache.glob("contacthmm_kernel_*.py"))
    assert len(files) == 1
    assert "def laplace_log_density" in files[0].read_text(encoding="utf-8")


def test_the_engine_runs_a_part_with_a_row_function_through_the_generated_kernel(cache, monkeypatch):
    """The E-step of the general path: the same posterior as from the part's own log-likelihoods."""
    part, batch = _problem(1)
    rng = np.random.default_rng(2)
    K, S = part.n_modes, batch.n_sequences
    log_pi = np.log(rng.dirichlet(np.ones(K), size=S))
    log_A = np.log(rng.dirichlet(np.ones(K), size=K))

    class Initial:
        def log_initial(self, b):
            return log_pi

    class Transitions:
        def log_transitions(self, b):
            return messages.DenseTransitions.stationary(log_A, b.lengths)

    parts = (Initial(), Transitions(), part)
    reference = messages.smooth(log_pi, messages.DenseTransitions.stationary(log_A, batch.lengths),
                                part.log_likelihoods(batch), batch.lengths)
    calls = []
    kernel = generated.emission_kernel(laplace_log_density, 3)
    monkeypatch.setitem(generated._BUILT, (laplace_log_density, 3, generated.EMISSION_TEMPLATE),
                        lambda *a: calls.append(1) or kernel(*a))
    post = dispatch.e_step(parts, batch, "posterior")
    assert calls == [1]
    np.testing.assert_allclose(dispatch.emission_log_likelihoods(part, batch), part.log_likelihoods(batch),
                               rtol=1e-12, atol=1e-12)
    assert calls == [1, 1]
    np.testing.assert_allclose(post.gamma, reference.gamma, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(post.log_likelihood, reference.log_likelihood, rtol=1e-10)
    np.testing.assert_allclose(dispatch.e_step(parts, batch, "log_likelihood"), reference.log_likelihood, rtol=1e-10)


_SECOND_PROCESS = """
import json, sys
from numba.core import event
compiled = []
class Listener(event.Listener):
    def on_start(self, ev):
        compiled.append(ev.data["dispatcher"].py_func.__qualname__)
    def on_end(self, ev):
        pass
event.register("numba:compile", Listener())
from contacthmm.engine import generated
from tests.engine.test_generated import _problem
part, batch = _problem()
out = generated.emission_log_likelihoods(part.row_parameters(), batch.targets, batch.regressors)
kernel = generated.emission_kernel(part.row_parameters()["log_density"], 3)
print(json.dumps({"compiled": compiled, "hits": kernel.stats.cache_hits and sum(kernel.stats.cache_hits.values()),
                  "sum": float(out.sum())}))
"""


def _second_process(tmp_path):
    env = {**os.environ, generated.CACHE_ENV: str(tmp_path / "cache"), "NUMBA_CACHE_DIR": str(tmp_path / "numba"),
           "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), str(ROOT)])}
    done = subprocess.run([sys.executable, "-c", _SECOND_PROCESS], env=env, cwd=ROOT, capture_output=True, text=True,
                          check=True, timeout=600)
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_the_generated_module_is_reused_from_the_cache_in_another_process(tmp_path):
    first = _second_process(tmp_path)                 # an empty cache: generated and compiled
    assert "emission_log_likelihoods" in first["compiled"]
    files = sorted((tmp_path / "cache" / "kernels").glob("contacthmm_kernel_*.py"))
    assert len(files) == 1
    stamp = files[0].stat().st_mtime_ns
    second = _second_process(tmp_path)                # the same module, loaded from numba's cache
    assert second["compiled"] == [] and second["hits"] >= 1
    assert second["sum"] == first["sum"]
    assert files[0].stat().st_mtime_ns == stamp       # not written again


def test_a_row_without_a_source_file_runs_without_the_disk_cache(cache):
    """A row defined where no file holds its source (a REPL): an exec'ed kernel, the same numbers."""
    namespace = {}
    exec("def typed_row(y, t, X, A, log_norm, inv_scale, k, r):\n"
         "    v = log_norm[k]\n"
         "    for i in range(y.shape[1]):\n"
         "        m = 0.0\n"
         "        for j in range(X.shape[1]):\n"
         "            m += A[k, i, j] * X[t, j]\n"
         "        v -= abs(y[t, i] - m) * inv_scale[k, i]\n"
         "    return v\n", namespace)
    part, batch = _problem(3)
    row = dict(part.row_parameters(), log_density=namespace["typed_row"])
    assert generated.module_source(namespace["typed_row"], 3) is None
    got = generated.emission_log_likelihoods(row, batch.targets, batch.regressors)
    np.testing.assert_allclose(got, part.log_likelihoods(batch), rtol=1e-12, atol=1e-12)
    assert not cache.exists() or not any(cache.iterdir())


def test_nan_in_the_data_is_a_clear_error(cache):
    from contacthmm.errors import ModelError

    part, batch = _problem(4)
    y = batch.targets.copy()
    y[3, 0] = np.nan
    with pytest.raises(ModelError, match="NaN in the emission log-likelihoods of the row 'laplace-residual'"):
        generated.emission_log_likelihoods(part.row_parameters(), y, batch.regressors)


def test_the_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv(generated.CACHE_ENV, str(tmp_path / "a"))
    assert generated.cache_folder() == tmp_path / "a" / "kernels"
    monkeypatch.delenv(generated.CACHE_ENV)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "n"))
    assert generated.cache_folder() == tmp_path / "n" / "contacthmm_kernels"
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert generated.cache_folder() == tmp_path / "x" / "contacthmm" / "kernels"


def test_a_kernel_of_two_rows_holds_both_sources_or_none():
    """A template of two rows (the fused kernel's log-density and statistics rows): the module
    holds both rows' sources and reads both modules' names; a row without a source file makes
    the whole kernel an exec'ed one."""
    from contacthmm.engine import kernels_fused
    from contacthmm.parts.rows_gaussian import residual_gram_statistics

    source = generated.module_source((laplace_log_density, residual_gram_statistics), 3, kernels_fused.FUSED_TEMPLATE)
    assert "def laplace_log_density" in source and "def residual_gram_statistics" in source
    assert "'contacthmm.parts.rows_gaussian'" in source and repr(__name__) in source
    assert "residual_gram_statistics(y, t, X, p0, p1, p2, lb, g, scratch)" in source
    namespace = {}
    exec("def stats(y, t, X, A, log_norm, inv_scale, gamma, G, scratch):\n    pass\n", namespace)
    assert generated.module_source((laplace_log_density, namespace["stats"]), 3, kernels_fused.FUSED_TEMPLATE) is None


def test_a_changed_helper_of_a_row_in_its_module_names_a_new_module(tmp_path, monkeypatch):
    """The row's own source is unchanged, but a function it calls from its module changed (or a
    new release changed the package): the generated module gets a new name, so numba's cache,
    which sees only the generated file, cannot serve code compiled from the old helper."""
    import importlib

    folder = tmp_path / "rows"
    folder.mkdir()
    monkeypatch.syspath_prepend(str(folder))
    path = folder / "my_rows.py"

    def source_with(helper_body):
        path.write_text(f"from numba import njit\n\n\n@njit\ndef helper(v):\n    return {helper_body}\n\n\n"
                        "def my_row(y, t, X, s, k, r):\n    return helper(y[t, 0]) * s[k]\n")
        module = importlib.reload(sys.modules["my_rows"]) if "my_rows" in sys.modules else importlib.import_module("my_rows")
        monkeypatch.setattr(generated, "_DIGESTS", {})
        return generated.module_source(module.my_row, 1).splitlines()

    try:
        first = source_with("v")
        changed = source_with("2.0 * v")
        back = source_with("v")
    finally:
        sys.modules.pop("my_rows", None)
    assert back == first
    differ = [i for i, (a, b) in enumerate(zip(first, changed)) if a != b]
    assert len(first) == len(changed) and len(differ) == 1 and "source files" in first[differ[0]]
