"""Simulated data through the CSV format and the command line."""

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest

from contacthmm.cli.main import main
from contacthmm.data.csv_format import read_csv, write_csv
from contacthmm.sim import lift_dataset, plot_dataset, push_dataset


def _same(a, b):
    assert a.ids == b.ids
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.states, y.states)
        np.testing.assert_array_equal(x.commands, y.commands)
        np.testing.assert_array_equal(x.actions, y.actions)
        assert x.mass == y.mass
        assert x.state_names == y.state_names and x.command_names == y.command_names
        assert x.meta.keys() == y.meta.keys()
        for k in x.meta:
            np.testing.assert_array_equal(x.meta[k], y.meta[k])


@pytest.mark.parametrize("make", [lambda: push_dataset(2), lambda: lift_dataset(2, mass10=True)])
def test_csv_round_trip_is_lossless(tmp_path, make):
    data = make()
    path = tmp_path / "data.csv"
    write_csv(data, path)
    _same(data, read_csv(path))


def test_cli_simulate_writes_readable_files(tmp_path, capsys):
    out = tmp_path / "push.csv"
    png = tmp_path / "push.png"
    assert main(["simulate", "push", "--seed", "3", "--out", str(out), "--plot", str(png)]) == 0
    _same(read_csv(out), push_dataset(3))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out2 = tmp_path / "lift.csv"
    assert main(["simulate", "lift", "--mass10", "--out", str(out2)]) == 0
    assert len(read_csv(out2)) == 80
    assert main(["simulate", "push", "--n-per-mass", "4", "--noiseless", "--out", str(out)]) == 0
    data = read_csv(out)
    assert len(data) == 20 and all(t.value("box")[0] == float(t.meta_value("box_start")) for t in data)
    capsys.readouterr()


def test_cli_simulate_missing_folder(tmp_path, capsys):
    code = main(["simulate", "lift", "--out", str(tmp_path / "missing" / "x.csv")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "missing" in err
    assert not (tmp_path / "missing").exists()


def test_cli_simulate_wrong_option(tmp_path, capsys):
    assert main(["simulate", "push", "--mass10", "--out", str(tmp_path / "x.csv")]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert not (tmp_path / "x.csv").exists()


def test_cli_plot(tmp_path, capsys):
    data = tmp_path / "lift.csv"
    write_csv(lift_dataset(0), data)
    png = tmp_path / "lift.png"
    assert main(["plot", str(data), "--out", str(png), "--trajectories", "lift-m0.114-h0-r0,lift-m0.938-h0.095-r2"]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert main(["plot", str(data), "--out", str(png), "--trajectories", "nope"]) == 2
    assert "nope" in capsys.readouterr().err


def test_plot_dataset_default_pick(tmp_path):
    png = tmp_path / "p.png"
    data = push_dataset(0, positions=[0.05, 0.29, 0.53])
    fig = plot_dataset(data, png)
    assert png.stat().st_size > 1000
    # six of the 15 pushes, spread over the set, one panel each: their positions, titles, labels
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert len(visible) == 6
    picked = [data[i] for i in np.linspace(0, len(data) - 1, 6).round().astype(int)]
    for ax, t in zip(visible, picked):
        assert ax.get_title() == f"{t.id} ({t.mass:g} kg)"
        assert (ax.get_xlabel(), ax.get_ylabel()) == ("time (s)", "position (m)")
        lines = {ln.get_label(): ln for ln in ax.get_lines()}
        assert set(lines) == set(t.names)
        for name in t.names:
            np.testing.assert_array_equal(lines[name].get_ydata(), t.value(name))
            np.testing.assert_array_equal(lines[name].get_xdata(), 0.5 * np.arange(len(t)))  # the paper's 2 Hz
    legend = [x.get_text() for x in fig.legends[0].get_texts()]
    assert legend[:len(picked[0].names)] == [ln.get_label() for ln in visible[0].get_lines()]
    with pytest.raises(FileNotFoundError):
        plot_dataset(push_dataset(0, positions=[0.05]), tmp_path / "no" / "p.png")


def test_plot_dataset_without_times_uses_steps(tmp_path):
    data = push_dataset(0, positions=[0.05])
    untimed = [t.replace(times=None) for t in data[:2]]
    fig = plot_dataset(untimed, tmp_path / "p.png")
    ax = [a for a in fig.axes if a.get_visible()][0]
    assert ax.get_xlabel() == "step" and ax.get_xlim() == (-0.5, len(untimed[0]) - 0.5)
    np.testing.assert_array_equal(ax.get_lines()[0].get_xdata(), np.arange(len(untimed[0])))


def test_simulators_write_the_paper_rate():
    from contacthmm.sim import lift_dataset

    push = push_dataset(0, positions=[0.05], masses=[0.1])[0]
    lift = lift_dataset(0, masses=[0.114], heights=[0.0], repetitions=1)[0]
    for t in (push, lift):  # 1 cm per sample at 2 cm/s: 0.5 s apart
        np.testing.assert_allclose(t.times, 0.5 * np.arange(len(t)), rtol=0, atol=1e-12)
    fast = push_dataset(0, positions=[0.05], masses=[0.1], speed=0.04)[0]
    np.testing.assert_allclose(np.diff(fast.times), 0.25)
