"""Streamed segmentation on a Dask LocalCluster of 2 workers that read their chunks themselves:
the serial streamed files byte for byte, written by the client in the chunk order."""

import warnings

import pytest

from contacthmm.data.npz_format import save_npz
from contacthmm.models.switching import SwitchingModel
from contacthmm.stream import TrajectoryFiles
from contacthmm.stream.segment import segment_stream
from tests.stream._data import pushes
from tests.stream.test_dask import client  # noqa: F401  (the module's LocalCluster of 2 workers)

pytest.importorskip("distributed")


def test_dask_segment_equals_the_serial_streamed_segment(client, tmp_path):  # noqa: F811
    data = pushes(n=12)
    for k in range(4):
        save_npz(data[3 * k:3 * k + 3], tmp_path / f"part-{k}.npz")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = SwitchingModel(model="arhmm-massindep", n_modes=2, max_iter=3, random_state=0).fit(data)
    outputs = {}
    for name, dask in (("serial", None), ("dask", client)):
        folder = tmp_path / name
        folder.mkdir()
        with segment_stream(model, TrajectoryFiles(sorted(tmp_path.glob("part-*.npz"))), folder / "modes.csv",
                            phases=folder / "phases.csv", dask=dask) as got:
            outputs[name] = ((folder / "modes.csv").read_bytes(), (folder / "phases.csv").read_bytes(),
                             list(got.summary_lines()), got.agreement)
    assert outputs["dask"] == outputs["serial"]
    assert outputs["serial"][0].count(b"\n") == 1 + sum(t.n_steps for t in data)
