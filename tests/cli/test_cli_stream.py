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


def test_dask_local_2_gives_the_serial_streamed_model(folder, capsys):
    """``--dask local:2`` starts its own LocalCluster of two workers, which read the chunks
    themselves; the model equals the serial streamed fit's to the bit."""
    rc, out, err = _run(["fit", folder / "runs", "--format", "npz", "--stream", "--out", folder / "s.json", *FIT],
                        capsys)
    assert rc == 0, err
    rc, out, err = _run(["fit", folder / "runs", "--format", "npz", "--stream", "--dask", "local:2",
                         "--out", folder / "d.json", *FIT], capsys)
    assert rc == 0, err
    s, d = load_model(folder / "s.json"), load_model(folder / "d.json")
    assert d.log_likelihood_ == s.log_likelihood_ and d.n_iter_ == s.n_iter_
    assert (d.emission_.A_ == s.emission_.A_).all() and (d.emission_.Sigma_ == s.emission_.Sigma_).all()
    assert (d.transitions_.log_T_ == s.transitions_.log_T_).all()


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


@pytest.mark.parametrize("how", [["--masses", "0.1,0.6,1.1"], ["--continuous", "0.05,1.5"]])
def test_streamed_estimate_mass_writes_the_in_memory_rows(folder, capsys, how):
    rc, out, err = _run(["fit", folder / "all.npz", "--out", folder / "m.json", *FIT], capsys)
    assert rc == 0, err
    rc, out, err = _run(["estimate-mass", folder / "m.json", folder / "all.npz", *how, "--out", folder / "a.csv"],
                        capsys)
    assert rc == 0, err
    rmse_memory = [line for line in out.splitlines() if "RMSE" in line]
    rc, out, err = _run(["estimate-mass", folder / "m.json", folder / "runs", "--format", "npz", "--stream", *how,
                         "--out", folder / "s.csv"], capsys)
    assert rc == 0, err
    assert [line for line in out.splitlines() if "RMSE" in line] == rmse_memory
    want = [line.split(",") for line in (folder / "a.csv").read_text().splitlines()]
    got = [line.split(",") for line in (folder / "s.csv").read_text().splitlines()]
    assert got[0] == want[0] and len(got) == len(want) == 10
    for g, w in zip(got[1:], want[1:]):
        assert g[:2] == w[:2]
        assert [float(x) for x in g[2:]] == pytest.approx([float(x) for x in w[2:]], rel=1e-9)


def test_streamed_estimate_mass_bad_flags(folder, capsys):
    rc, out, err = _run(["fit", folder / "all.npz", "--out", folder / "m.json", *FIT], capsys)
    rc, out, err = _run(["estimate-mass", folder / "m.json", folder / "runs", "--format", "npz", "--stream",
                         "--masses", "0.1,0.6", "--trajectories", "p00", "--out", folder / "s.csv"], capsys)
    assert rc == 2 and err.count("\n") == 1 and "--trajectories is not streamed" in err
    assert not (folder / "s.csv").exists()
