"""Streamed segmentation: the in-memory segment's files byte for byte (1 and 3 chunks, columns
that change between chunks, masses estimated), its summaries from running counts, and nothing
written when a chunk fails or the run is interrupted."""

import os
import warnings

import numpy as np
import pytest

from contacthmm.data.trajectory import TrajectorySet
from contacthmm.errors import DataError
from contacthmm.inference.mass import plug_in_masses
from contacthmm.inference.segmentation_plot import plot_segmentation, save_figure
from contacthmm.models.switching import SwitchingModel
from contacthmm.stream.segment import segment_stream
from tests.stream._data import pushes, split


@pytest.fixture(scope="module")
def fitted():
    data = pushes(n=9)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")      # tiny data: EM may stop at max_iter
        model = SwitchingModel(model="arhmm-massindep", n_modes=2, max_iter=5, random_state=0).fit(data)
    return model, data


# the plot costs about a second a PNG: drawn in one test
def _in_memory(model, data, folder, mass=None, plot=False):
    seg = model.segment(data, mass=mass)
    seg.to_csv(folder / "modes.csv")
    seg.phases_to_csv(folder / "phases.csv")
    if plot:
        save_figure(plot_segmentation(seg, data), folder / "modes.png")
    return seg


def _streamed(model, source, folder, plot=False, **kw):
    folder.mkdir()
    return segment_stream(model, source, folder / "modes.csv", phases=folder / "phases.csv",
                          plot=folder / "modes.png" if plot else None, **kw)


def _same_files(a, b, plot=False):
    names = ["modes.csv", "phases.csv"] + ["modes.png"] * plot
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert sorted(os.listdir(b)) == sorted(names)     # no temporary file left


def _same_summaries(seg, got):
    assert list(got.summary_lines()) == seg.summary_lines()
    assert (len(got), got.n_steps) == (len(seg), seg.n_steps)
    np.testing.assert_array_equal(got.mode_shares(), seg.mode_shares())
    assert (got.mapping, got.agreement) == (seg.mapping, seg.agreement)


@pytest.mark.parametrize("n_chunks", [1, 3])
def test_streamed_segment_writes_the_in_memory_files(fitted, tmp_path, n_chunks):
    model, data = fitted
    plot = n_chunks > 1
    seg = _in_memory(model, data, tmp_path, plot=plot)
    assert seg.agreement is not None and seg.times is not None     # every column is exercised
    with _streamed(model, split(data, n_chunks), tmp_path / "s", plot=plot) as got:
        _same_files(tmp_path, tmp_path / "s", plot=plot)
        _same_summaries(seg, got)
        assert got.n_chunks == n_chunks


def test_columns_that_change_in_a_later_chunk_restart_the_pass(fitted, tmp_path):
    model, data = fitted
    # the first chunk has no times (a later one has: a time column, blank for the first);
    # one trajectory of the last chunk has no true modes (no true_mode column, no agreement)
    mixed = TrajectorySet([t.replace(times=None) if i < 3 else t.replace(meta={}) if i == 7 else t
                           for i, t in enumerate(data)])
    seg = _in_memory(model, mixed, tmp_path)
    assert seg.times is not None and seg.agreement is None
    with _streamed(model, split(mixed, 3), tmp_path / "s") as got:
        _same_files(tmp_path, tmp_path / "s")
        _same_summaries(seg, got)
        assert (got.columns.times, got.columns.true_modes) == (True, False)


def test_trajectories_without_a_mass_at_their_map_mass(fitted, tmp_path):
    model, data = fitted
    blank = TrajectorySet([t.replace(mass=None) if i % 2 else t for i, t in enumerate(data)])
    cands = [0.1, 0.6, 1.1]
    masses, estimated = plug_in_masses(model, blank, cands)
    seg = _in_memory(model, blank, tmp_path, mass=masses)
    with _streamed(model, split(blank, 3), tmp_path / "s", candidates=cands) as got:
        _same_files(tmp_path, tmp_path / "s")
        _same_summaries(seg, got)
        assert got.n_estimated == int(estimated.sum()) == 4
        assert got.estimated == [(t.id, float(m)) for t, m, e in zip(blank, masses, estimated) if e]
    with pytest.raises(DataError, match="'p01' has no mass"):
        _streamed(model, split(blank, 3), tmp_path / "none")
    assert os.listdir(tmp_path / "none") == []


class _Interrupted:
    """Chunks of ``data``; reading chunk ``at`` is interrupted (Ctrl-C), after a first full read."""

    def __init__(self, data, at):
        self.chunks, self.at, self.reads = split(data, 3), at, 0

    def __iter__(self):
        self.reads += 1
        for k, chunk in enumerate(self.chunks):
            if self.reads > 1 and k == self.at:
                raise KeyboardInterrupt
            yield chunk


def test_an_interrupt_mid_stream_leaves_no_output(fitted, tmp_path):
    model, data = fitted
    (tmp_path / "s").mkdir()
    source = _Interrupted(data, at=2)
    with pytest.raises(KeyboardInterrupt):
        segment_stream(model, source, tmp_path / "s" / "modes.csv", phases=tmp_path / "s" / "phases.csv")
    assert source.reads == 2 and os.listdir(tmp_path / "s") == []


def test_an_empty_source_is_one_error(fitted, tmp_path):
    model, _ = fitted
    with pytest.raises(DataError, match="no chunks"):
        segment_stream(model, [], tmp_path / "modes.csv")
    assert os.listdir(tmp_path) == []
