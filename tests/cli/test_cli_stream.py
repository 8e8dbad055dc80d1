"""``contacthmm fit --stream``: the streamed fit from the command line, equal to the in-memory one;
bad sources, maps and flags in one line with exit 2 and nothing written."""


import pytest

from contacthmm.cli.fit import MAX_CHUNK_FRAMES, STREAM_FORMATS
from contacthmm.cli.main import main
from contacthmm.data.npz_format import save_npz
from contacthmm.model_files import load_model
from contacthmm.stream import chunks
from tests.stream._data import pushes


def _run(args, capsys):
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture()
def folder(tmp_path):
    data = pushes(n=9)
    parts = tmp_path / "runs"
    parts.mkdir()
    for k in range(3):
        save_npz(data[3 * k:3 * k + 3], parts / f"part-{k}.npz")
    save_npz(data, tmp_path / "all.npz")
    return tmp_path


FIT = ["--model", "arhmm-massindep", "--modes", "2", "--max-iter", "8", "--seed", "3", "--quiet"]


def test_streamed_fit_equals_the_in_memory_fit(folder, capsys):
    rc, out, err = _run(["fit", folder / "runs", "--format", "npz", "--stream", "--out", folder / "s.json", *FIT],
                        capsys)
    assert rc == 0, err
    assert "streamed over 3 chunks" in out
    rc, out, err = _run(["fit", folder / "all.npz", "--out", folder / "m.json", *FIT], capsys)
    assert rc == 0, err
    s, m = load_model(folder / "s.json"), load_model(folder / "m.json")
    assert s.log_likelihood_ == pytest.approx(m.log_likelihood_, rel=1e-8)
    assert s.n_iter_ == m.n_iter_
    assert s.emission_.Sigma_ == pytest.approx(m.emission_.Sigma_, rel=1e-8)


@pytest.mark.parametrize("extra, message", [
    (["--format", "lerobot", "--stream"], "needs an import map"),
    (["--format", "npz", "--stream", "--chunk-frames", "10"], "chunk_frames does not apply"),
    (["--format", "npz", "--dask", "local:2"], "--chunk-frames and --dask need --stream"),
    (["--format", "npz", "--stream", "--dask", "local:0"], "positive number of workers"),
    (["--format", "npz", "--stream", "--map", "m.toml"], "take no import map"),
    (["--stream"], "give --format"),
    (["--format", "npz", "--stream", "--trajectories", "p00"], "--trajectories is not streamed"),
])
def test_bad_flags_are_one_line(folder, capsys, extra, message):
    out_file = folder / "bad.json"
    rc, out, err = _run(["fit", folder / "runs", "--out", out_file, *FIT, *extra], capsys)
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("contacthmm fit: error:") and message in err, err
    assert not out_file.exists()


def test_a_bad_chunk_is_one_line(folder, capsys):
    (folder / "runs" / "part-1.npz").write_bytes(b"not a zip")
    rc, out, err = _run(["fit", folder / "runs", "--format", "npz", "--stream", "--out", folder / "x.json", *FIT],
                        capsys)
    assert rc == 2 and err.count("\n") == 1 and "part-1.npz" in err, err
    assert not (folder / "x.json").exists()


def test_the_cli_names_the_stream_formats():
    assert STREAM_FORMATS == chunks.FORMATS and MAX_CHUNK_FRAMES == chunks.MAX_CHUNK_FRAMES
