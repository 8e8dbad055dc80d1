"""``contacthmm segment --stream``: the in-memory command's files and stdout over chunks; a bad
map, a bad chunk or a flag that does not stream is one line, exit 2, nothing written."""

import os

import pytest

from contacthmm.cli.main import main
from contacthmm.data.npz_format import save_npz
from contacthmm.data.trajectory import TrajectorySet
from tests.stream._data import pushes


def _run(args, capsys):
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("segstream")
    data = pushes(n=9)
    (d / "runs").mkdir()
    for k in range(3):
        save_npz(data[3 * k:3 * k + 3], d / "runs" / f"part-{k}.npz")
    save_npz(data, d / "all.npz")
    blank = TrajectorySet([t.replace(mass=None) if i % 2 else t for i, t in enumerate(data)])
    (d / "blank").mkdir()
    for k in range(3):
        save_npz(blank[3 * k:3 * k + 3], d / "blank" / f"part-{k}.npz")
    save_npz(blank, d / "blank.npz")
    assert main(["fit", str(d / "all.npz"), "--model", "arhmm-massindep", "--modes", "2", "--max-iter", "5",
                 "--out", str(d / "m.json"), "--quiet"]) == 0
    return d


def _segment(folder, tmp, data, *flags, capsys):
    tmp.mkdir()
    rc, out, err = _run(["segment", folder / "m.json", data, "--out", tmp / "modes.csv", "--phases",
                         tmp / "phases.csv", *flags], capsys)
    assert rc == 0, err
    return out.replace(str(tmp), "OUT")


@pytest.mark.parametrize("quiet", [[], ["--quiet"]])
def test_streamed_segment_prints_and_writes_what_segment_does(folder, tmp_path, capsys, quiet):
    want = _segment(folder, tmp_path / "m", folder / "all.npz", *quiet, capsys=capsys)
    got = _segment(folder, tmp_path / "s", folder / "runs", "--format", "npz", "--stream", *quiet, capsys=capsys)
    assert got == want
    assert want.count("\n") == (2 if quiet else 12)   # a heading, 9 trajectories, the counts, the agreement
    for name in ("modes.csv", "phases.csv"):
        assert (tmp_path / "s" / name).read_bytes() == (tmp_path / "m" / name).read_bytes()
    # --format without --stream reads the folder whole: the same again
    assert _segment(folder, tmp_path / "w", folder / "runs", "--format", "npz", *quiet, capsys=capsys) == want
    assert (tmp_path / "w" / "modes.csv").read_bytes() == (tmp_path / "m" / "modes.csv").read_bytes()


def test_streamed_segment_at_the_map_masses_prints_what_segment_does(folder, tmp_path, capsys):
    masses = ["--masses", "0.1,0.6,1.1"]
    want = _segment(folder, tmp_path / "m", folder / "blank.npz", *masses, "--quiet", capsys=capsys)
    got = _segment(folder, tmp_path / "s", folder / "blank", "--format", "npz", "--stream", *masses, "--quiet",
                   capsys=capsys)
    assert got == want and want.startswith("no mass in 4 trajectories: segmented at the MAP mass among --masses: p01 ")
    assert (tmp_path / "s" / "modes.csv").read_bytes() == (tmp_path / "m" / "modes.csv").read_bytes()


@pytest.mark.parametrize("flags, message", [
    (["--format", "lerobot", "--map", "{bad_map}", "--stream"], "not valid TOML"),
    (["--format", "npz", "--stream", "--trajectories", "p00"], "--trajectories is not streamed"),
    (["--format", "npz", "--dask", "local:2"], "--chunk-frames and --dask need --stream"),
    (["--format", "npz", "--stream", "--dask", "local:0"], "positive number of workers"),
])
def test_bad_flags_and_maps_are_one_line(folder, tmp_path, capsys, flags, message):
    (tmp_path / "bad.toml").write_text("[state\nhand = 1\n")
    flags = [f.format(bad_map=tmp_path / "bad.toml") for f in flags]
    rc, _, err = _run(["segment", folder / "m.json", folder / "runs", "--out", tmp_path / "modes.csv", *flags],
                        capsys)
    assert rc == 2 and err.count("\n") == 1 and err.startswith("contacthmm segment: error:") and message in err, err
    assert not (tmp_path / "modes.csv").exists()


def test_a_chunk_that_fails_mid_stream_leaves_no_output(folder, tmp_path, capsys):
    runs = tmp_path / "runs"
    runs.mkdir()
    for k in range(3):
        (runs / f"part-{k}.npz").write_bytes((folder / "runs" / f"part-{k}.npz").read_bytes())
    (runs / "part-2.npz").write_bytes(b"not a zip")       # chunks 0 and 1 are written before it fails
    out = tmp_path / "out"
    out.mkdir()
    rc, stdout, err = _run(["segment", folder / "m.json", runs, "--format", "npz", "--stream", "--out",
                            out / "modes.csv", "--phases", out / "phases.csv", "--plot", out / "modes.png"], capsys)
    assert rc == 2 and err.count("\n") == 1 and "part-2.npz" in err, err
    assert os.listdir(out) == [] and stdout == ""
