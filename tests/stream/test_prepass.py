"""Streamed pre-passes equal their in-memory versions on a data set split in 1, 3 and 7 chunks."""

import numpy as np
import pytest

from contacthmm.data.trajectory import Trajectory, TrajectorySet
from contacthmm.errors import DataError, ModelError
from contacthmm.lfd.normalization import MinMaxScaler
from contacthmm.models.design import Design
from contacthmm.parts.base import mass_settings_of
from contacthmm.parts.logistic import standardization
from contacthmm.stream import TrajectoryChunks
from contacthmm.stream.prepass import CompensatedSum, FeatureMoments, LayoutCheck, MassSettings, MinMaxRange, prepass
from tests.stream._data import CHUNK_COUNTS, pushes, split

FEATURES = "box-hand, desired-hand, mass"


@pytest.fixture(scope="module")
def data():
    return pushes()


@pytest.mark.parametrize("n_chunks", CHUNK_COUNTS)
def test_one_pass_equals_in_memory(data, n_chunks):
    design = Design.from_trajectories(data, features=FEATURES)
    batch = design.batch(data)
    source = split(data, n_chunks)
    assert len(source.descriptors()) == n_chunks
    layout, (mean, scale), settings = prepass(source, LayoutCheck(), FeatureMoments(design), MassSettings())
    want_mean, want_scale = standardization(batch.features, "test")
    np.testing.assert_allclose(mean, want_mean, rtol=1e-12, atol=0)
    np.testing.assert_allclose(scale, want_scale, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(settings, mass_settings_of(batch))
    assert (layout.state_names, layout.command_names, layout.action_names) == \
        (data.state_names, data.command_names, data.action_names)
    assert (layout.n_chunks, layout.n_trajectories) == (n_chunks, len(data))
    assert layout.n_frames == sum(len(t) for t in data) and layout.n_steps == len(batch.targets)


def test_moments_are_exact_where_a_naive_sum_is_not():
    # a large offset and a tiny spread: the naive E[x^2] - E[x]^2 loses every digit; the
    # combination of centred chunk sums keeps them (against a two-pass in-memory reference)
    rng = np.random.default_rng(1)
    x = 1e5 + rng.normal(scale=1e-3, size=(30_001, 2))
    acc = FeatureMoments()
    for part in np.array_split(x, 7):
        acc.add_array(part)
    mean, scale = acc.result()
    np.testing.assert_allclose(mean, x.mean(axis=0), rtol=1e-12)
    # the values themselves carry 1e-16 x 1e5 = 1e-11 of rounding, 1e-8 of the spread
    np.testing.assert_allclose(scale, x.std(axis=0), rtol=1e-7)
    naive = np.mean(x * x, axis=0) - np.mean(x, axis=0) ** 2
    assert not np.allclose(naive, x.var(axis=0), rtol=1e-3)


def test_constant_feature_column_gets_scale_one(data):
    one_mass = TrajectorySet([t.replace(mass=0.6) for t in data])
    design = Design.from_trajectories(one_mass, features=FEATURES)
    (mean, scale), = prepass(split(one_mass, 3), FeatureMoments(design))
    want_mean, want_scale = standardization(design.batch(one_mass).features, "test")
    assert scale[2] == 1.0 == want_scale[2]
    np.testing.assert_allclose(mean, want_mean, rtol=1e-12)


@pytest.mark.parametrize("n_chunks", CHUNK_COUNTS)
def test_min_max_scaler_streamed(n_chunks):
    rng = np.random.default_rng(2)
    demos = [np.column_stack([rng.normal(size=n), np.full(n, 3.0), rng.uniform(-2, 5, size=n)])
             for n in rng.integers(5, 40, size=14)]
    chunks = [demos[int(c[0]):int(c[-1]) + 1] for c in np.array_split(np.arange(len(demos)), n_chunks)]
    (got,) = prepass(chunks, MinMaxRange())
    want = MinMaxScaler().fit(np.concatenate(demos))
    np.testing.assert_array_equal(got.data_min_, want.data_min_)
    np.testing.assert_array_equal(got.scale_, want.scale_)
    assert got.scale_[1] == 1.0  # the constant column
    import warnings

    from contacthmm.lfd.hmm import GaussianHMM

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        hmm = GaussianHMM(n_states=2, max_iter=1, random_state=0).fit(demos)
    np.testing.assert_array_equal(got.data_min_, hmm.scaler_.data_min_)  # what a fit normalises with
    np.testing.assert_array_equal(got.scale_, hmm.scaler_.scale_)


def test_layout_check_names_the_first_chunk_that_differs(data):
    other = TrajectorySet([Trajectory(id="odd", states=np.zeros((3, 1)), state_names=("hand",),
                                      actions=np.zeros((2, 1)), action_names=("desired",),
                                      commands=np.zeros((3, 1)), command_names=("desired",), mass=0.5)])
    chunks = TrajectoryChunks([data[:5], data[5:9], other, other])
    with pytest.raises(DataError, match=r"^chunk 2 \(from trajectory 'odd'\) has states \['hand'\], but the chunks "
                                        r"before have \['hand', 'box'\]") as err:
        prepass(chunks, LayoutCheck())
    assert "\n" not in str(err.value)
    with pytest.raises(DataError, match=r"chunk 1 \(from trajectory 'p03'\): trajectory id 'p03' is already in "
                                        r"chunk 0"):
        prepass(TrajectoryChunks([data[:5], data[3:6]]), LayoutCheck())


def test_mass_settings_need_every_mass(data):
    chunks = TrajectoryChunks([data[:4], TrajectorySet([data[4].replace(mass=None)])])
    with pytest.raises(ModelError, match=r"trajectory 'p04' in chunk 1 has none"):
        prepass(chunks, MassSettings())


def test_compensated_sum_keeps_what_plain_addition_loses():
    s = CompensatedSum()
    for v in ([1e16, 1.0], [1.0, 1e-3], [-1e16, 0.0]):
        s.add(np.array(v))
    # plain addition gives [0, 1.001]: the 1 vanishes against 1e16
    assert (1e16 + 1.0) - 1e16 == 0.0
    np.testing.assert_array_equal(s.result(), [1.0, 1.001])
    with pytest.raises(ModelError, match="shape"):
        s.add(np.zeros(3))


def test_moments_are_those_a_starhmm_fit_standardises_with(data):
    import warnings

    from contacthmm.models.switching import SwitchingModel

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = SwitchingModel(model="starhmm-ee", n_modes=2, features=FEATURES, max_iter=0, random_state=0).fit(data)
    (mean, scale), = prepass(split(data, 7), FeatureMoments(m.design_))
    np.testing.assert_allclose(mean, m.transitions_.feature_mean_, rtol=1e-12, atol=0)
    np.testing.assert_allclose(scale, m.transitions_.feature_scale_, rtol=1e-12, atol=0)
