"""contacthmm segment / select: files, printed lines, plot content, and every bad input."""

import csv

import numpy as np
import pytest
from matplotlib.colors import to_hex

from tests.models._synthetic import dataset

from contacthmm.cli.main import main
from contacthmm.data.csv_format import read_csv, write_csv
from contacthmm.inference.segmentation_plot import mode_color, plot_segmentation
from contacthmm.model_files import load_model

FEATURES = "box-hand,desired-hand,mass"


def _run(args, capsys):
    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("seg")
    data = d / "data.csv"
    write_csv([t.replace(meta={"mode": t.meta["mode"].astype(str)}) for t in dataset((0.5, 1.5), 3, 2, 20)], data)
    model = d / "m.json"
    assert main(["fit", str(data), "--model", "starhmm-ee", "--modes", "3", "--features", FEATURES,
                 "--out", str(model), "--quiet", "--max-iter", "30"]) == 0
    return d, data, model


def test_segment_writes_table_phases_plot(files, tmp_path, capsys):
    d, data, model = files
    out, ph, png = tmp_path / "modes.csv", tmp_path / "phases.csv", tmp_path / "modes.png"
    rc, stdout, err = _run(["segment", model, data, "--out", out, "--phases", ph, "--plot", png], capsys)
    assert rc == 0, err
    m = load_model(model)
    trajs = read_csv(data)
    seg = m.segment(trajs)
    rows = list(csv.DictReader(out.open()))
    assert list(rows[0])[:3] == ["trajectory", "step", "mode"] and list(rows[0])[-1] == "true_mode"
    np.testing.assert_array_equal([int(r["mode"]) for r in rows], np.concatenate(seg.viterbi))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = stdout.strip().splitlines()
    assert lines[-1].startswith("agreement with the true modes: ")
    assert float(lines[-1].split()[5]) == pytest.approx(seg.agreement, abs=1e-4)
    assert any(line.strip().startswith(f"{trajs[0].id}: ") for line in lines)
    assert len(list(csv.DictReader(ph.open()))) == sum(len(seg.phases(i)) for i in range(len(seg)))


def test_segment_selected_trajectories(files, tmp_path, capsys):
    d, data, model = files
    ids = [t.id for t in read_csv(data)][:2]
    out = tmp_path / "two.csv"
    rc, stdout, err = _run(["segment", model, data, "--out", out, "--trajectories", ",".join(ids), "--quiet"],
                           capsys)
    assert rc == 0, err
    assert {r["trajectory"] for r in csv.DictReader(out.open())} == set(ids)


def test_plot_content(files):
    d, data, model = files
    m = load_model(model)
    trajs = read_csv(data)
    seg = m.segment(trajs)
    fig = plot_segmentation(seg, trajs, indices=[0, 2])
    axes = fig.axes
    assert len(axes) == 6  # traces, posterior band, true strip per trajectory
    for n, i in enumerate([0, 2]):
        ax, band, strip = axes[3 * n: 3 * n + 3]
        t = trajs[i]
        # one background span per phase, coloured as its mode
        spans = ax.patches
        phases = seg.phases(i)
        assert len(spans) == len(phases)
        for p, patch in zip(phases, spans):
            assert to_hex(patch.get_facecolor()[:3]) == mode_color(p.mode)
            x0 = patch.get_x()
            assert (x0, x0 + patch.get_width()) == (p.start - 0.5, p.end + 0.5)
        # the traces: states (solid) then commands (dashed), the data itself
        np.testing.assert_array_equal(ax.lines[0].get_ydata(), t.states[:, 0])
        np.testing.assert_array_equal(ax.lines[1].get_ydata(), t.states[:, 1])
        assert ax.lines[2].get_linestyle() == "--"
        np.testing.assert_array_equal(ax.lines[2].get_ydata(), t.commands[:, 0])
        # the band: one filled polygon per mode in the mode's colour, stacked to 1
        polys = band.collections
        assert len(polys) == seg.n_modes
        for k, poly in enumerate(polys):
            assert to_hex(poly.get_facecolor()[0][:3]) == mode_color(k)
        top = polys[-1].get_paths()[0].vertices[:, 1].max()
        assert top == pytest.approx(1.0)
        # the true-mode strip: colour of the mode matched to each label
        label_of = {v: k for k, v in seg.mapping.items()}
        labels = [str(v) for v in _runs(seg.true_modes[i])]
        # integer labels read "true 2", never a bare number beside the mode numbers
        assert [tx.get_text() for tx in strip.texts] == [f"true {lab}" for lab in labels]
        for patch, lab in zip(strip.patches, labels):
            assert to_hex(patch.get_facecolor()[:3]) == mode_color(label_of[lab])
    assert [h.get_text() for h in fig.legends[0].get_texts()] == [
        f"mode {k} (true {seg.mapping[k]})" for k in range(seg.n_modes)]


def _runs(a):
    return [a[0]] + [a[j] for j in range(1, len(a)) if a[j] != a[j - 1]]


def test_select_cli(files, tmp_path, capsys):
    d, data, model = files
    out = tmp_path / "SEL"
    rc, stdout, err = _run(["select", data, "--model", "arhmm-massindep", "--modes", "1-2", "--folds", "3",
                            "--max-iter", "10", "--out", out, "--quiet"], capsys)
    assert rc == 0, err
    rows = list(csv.DictReader((out / "selection.csv").open()))
    assert [int(r["kappa"]) for r in rows] == [1, 2]
    assert (out / "selection.png").exists() and (out / "heldout_folds.csv").exists()
    assert stdout.strip().splitlines()[-1] in ("chosen kappa: 1", "chosen kappa: 2")
    assert "heldout_loglik_per_step" in stdout


@pytest.mark.parametrize("args,msg", [
    (["--out", "{data}"], "refusing to overwrite an input"),
    (["--out", "{tmp}/nofolder/x.csv"], "does not exist"),
    (["--out", "{tmp}/a.csv", "--plot", "{tmp}/a.csv"], "same file"),
    (["--out", "{tmp}/a.csv", "--trajectories", "nope"], "nope"),
    (["--out", "{tmp}/a.csv", "--plot", "{tmp}/nofolder/a.png"], "does not exist"),
])
def test_segment_bad_input(files, tmp_path, capsys, args, msg):
    d, data, model = files
    before = data.read_bytes()
    args = [a.format(data=data, tmp=tmp_path) for a in args]
    rc, out, err = _run(["segment", model, data] + args, capsys)
    assert rc == 2
    assert msg in err and len(err.strip().splitlines()) == 1
    assert data.read_bytes() == before
    assert not (tmp_path / "a.csv").exists()


@pytest.mark.parametrize("args,msg", [
    (["--modes", "3-1"], "--modes"),
    (["--modes", "x"], "--modes"),
    (["--folds", "1"], "--folds"),
    (["--model", "starhmm-ee"], "needs --features"),
    (["--group", "obj"], "meta:"),
    (["--group", "meta:nothere"], "nothere"),
    (["--folds", "50"], "folds need at least 50"),
])
def test_select_bad_input(files, tmp_path, capsys, args, msg):
    d, data, model = files
    base = {"--model": "arhmm-massindep", "--modes": "1-2", "--folds": "3"}
    for k, v in zip(args[::2], args[1::2]):
        base[k] = v
    flat = [x for kv in base.items() for x in kv]
    out = tmp_path / "SEL"
    rc, stdout, err = _run(["select", data, *flat, "--out", out, "--quiet", "--max-iter", "3"], capsys)
    assert rc == 2
    assert msg in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_select_never_overwrites_its_input(files, tmp_path, capsys):
    d, data, model = files
    folder = tmp_path / "S"
    folder.mkdir()
    victim = folder / "selection.csv"
    victim.write_bytes(data.read_bytes())
    rc, out, err = _run(["select", victim, "--model", "arhmm-massindep", "--modes", "1", "--folds", "2",
                         "--out", folder, "--quiet"], capsys)
    assert rc == 2 and "would overwrite the input" in err
    assert victim.read_bytes() == data.read_bytes()
    rc, out, err = _run(["select", data, "--model", "arhmm-massindep", "--modes", "1", "--folds", "2",
                         "--out", victim, "--quiet"], capsys)
    assert rc == 2 and "is a file, not a folder" in err


def test_segment_bad_files(files, tmp_path, capsys):
    d, data, model = files
    broken = tmp_path / "broken.csv"
    broken.write_text(data.read_text().splitlines()[0] + "\nx,0,,1,1,1,1,0\n")
    rc, out, err = _run(["segment", model, broken, "--out", tmp_path / "a.csv"], capsys)
    assert rc == 2 and "broken.csv, line 2" in err and len(err.strip().splitlines()) == 1
    rc, out, err = _run(["segment", data, data, "--out", tmp_path / "a.csv"], capsys)
    assert rc == 2 and "not valid JSON" in err
    assert not (tmp_path / "a.csv").exists()


def test_select_by_the_task_errors(files, tmp_path, capsys):
    d, data, model = files
    out = tmp_path / "SEL"
    rc, stdout, err = _run(["select", data, "--model", "arhmm-massindep", "--modes", "1-3", "--folds", "2",
                            "--max-iter", "10", "--criterion", "mass-rmse", "--report", "prediction-rmse",
                            "--n-samples", "3", "--out", out, "--quiet"], capsys)
    assert rc == 0, err
    rows = list(csv.DictReader((out / "selection.csv").open()))
    assert list(rows[0])[-4:] == ["heldout_mass_rmse", "heldout_mass_rmse_se", "heldout_prediction_rmse",
                                  "heldout_prediction_rmse_se"]
    mass = np.array([float(r["heldout_mass_rmse"]) for r in rows])
    se = np.array([float(r["heldout_mass_rmse_se"]) for r in rows])
    from contacthmm.selection import one_se_choice

    lines = stdout.strip().splitlines()
    assert lines[-1] == f"chosen kappa: {one_se_choice([1, 2, 3], -mass, se)}"
    assert lines[-2].startswith("criterion mass-rmse: the smallest kappa within one standard error")
    assert lines[-3].startswith("other criteria would choose: loglik ") and "prediction-rmse" in lines[-3]
    folds = list(csv.DictReader((out / "heldout_folds.csv").open()))
    assert list(folds[0]) == ["kappa", "fold", "heldout_loglik_per_step", "heldout_mass_rmse",
                              "heldout_prediction_rmse"]


def test_select_warns_at_the_edge_of_the_range(files, tmp_path, capsys):
    d, data, model = files
    rc, stdout, err = _run(["select", data, "--model", "arhmm-massindep", "--modes", "1-2", "--folds", "2",
                            "--max-iter", "10", "--criterion", "bic", "--out", tmp_path / "S", "--quiet"], capsys)
    assert rc == 0, err
    assert stdout.strip().splitlines()[-1] == "chosen kappa: 2"
    warned = [line for line in err.splitlines() if "largest kappa tried" in line]
    assert len(warned) == 1
    assert warned[0].startswith("contacthmm select: warning: bic chose kappa 2, the largest kappa tried (1-2)")


@pytest.mark.parametrize("args,msg", [
    (["--masses", "0.5,1.5"], "add --criterion mass-rmse"),
    (["--n-samples", "5"], "add --criterion prediction-rmse"),
    (["--report", "bic"], "--report takes"),
    (["--criterion", "mass-rmse", "--masses", "0.5,0.5"], "given twice"),
])
def test_select_bad_criterion_options(files, tmp_path, capsys, args, msg):
    d, data, model = files
    out = tmp_path / "SEL"
    rc, stdout, err = _run(["select", data, "--model", "arhmm-massindep", "--modes", "1-2", "--folds", "2", *args,
                            "--out", out, "--quiet"], capsys)
    assert rc == 2 and msg in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


@pytest.fixture(scope="module")
def no_mass(files):
    d, data, model = files
    path = d / "nomass.csv"
    write_csv([t.replace(mass=None) for t in read_csv(data)], path)
    return path


def test_select_mass_rmse_needs_masses(files, no_mass, tmp_path, capsys):
    rc, stdout, err = _run(["select", no_mass, "--model", "arhmm-massindep", "--modes", "1-2", "--folds", "2",
                            "--criterion", "mass-rmse", "--out", tmp_path / "S", "--quiet"], capsys)
    assert rc == 2 and "needs the true mass of every trajectory" in err
    assert not (tmp_path / "S").exists()


def test_segment_without_masses_uses_the_map_mass(files, no_mass, tmp_path, capsys):
    from contacthmm.inference.mass import estimate_mass

    d, data, model = files
    out = tmp_path / "modes.csv"
    rc, stdout, err = _run(["segment", model, no_mass, "--out", out, "--quiet"], capsys)
    assert rc == 2 and "give candidate masses with --masses" in err and not out.exists()
    rc, stdout, err = _run(["segment", model, no_mass, "--out", out, "--masses", "0.5,1.5", "--quiet"], capsys)
    assert rc == 0, err
    m = load_model(model)
    trajs = read_csv(no_mass)
    est = estimate_mass(m, trajs, [0.5, 1.5]).mass_map
    seg = m.segment(trajs, mass=est)
    rows = list(csv.DictReader(out.open()))
    np.testing.assert_array_equal([int(r["mode"]) for r in rows], np.concatenate(seg.viterbi))
    line = next(x for x in stdout.splitlines() if x.startswith("no mass in "))
    assert line.startswith(f"no mass in {len(trajs)} trajectories: segmented at the MAP mass among --masses: "
                           f"{trajs[0].id} {est[0]:.3g} kg")
    # on data with masses --masses changes nothing
    out2 = tmp_path / "with.csv"
    rc, stdout, err = _run(["segment", model, data, "--out", out2, "--masses", "0.5,1.5", "--quiet"], capsys)
    assert rc == 0 and "no mass in" not in stdout
    own = m.segment(read_csv(data))
    np.testing.assert_array_equal([int(r["mode"]) for r in csv.DictReader(out2.open())], np.concatenate(own.viterbi))


def test_estimate_mass_selected_trajectories(files, tmp_path, capsys):
    d, data, model = files
    ids = [t.id for t in read_csv(data)][1:3]
    out = tmp_path / "m.csv"
    rc, stdout, err = _run(["estimate-mass", model, data, "--masses", "0.5,1.5", "--trajectories", ",".join(ids),
                            "--out", out], capsys)
    assert rc == 0, err
    assert [r["trajectory"] for r in csv.DictReader(out.open())] == ids
    rc, stdout, err = _run(["estimate-mass", model, data, "--masses", "0.5,1.5", "--trajectories", "nope"], capsys)
    assert rc == 2 and "nope" in err


class _Timed:
    """A trajectory with sample times (what the data format's time column gives)."""

    def __init__(self, traj, times):
        self._t, self.times = traj, times

    def __getattr__(self, name):
        return getattr(self._t, name)

    def __len__(self):
        return len(self._t)


def test_plot_default_one_per_mass_and_seconds(files):
    from contacthmm.inference.segmentation_plot import STATE_STYLES, default_indices, time_axis

    d, data, model = files
    trajs = read_csv(data)
    masses = [t.mass for t in trajs]
    picks = default_indices(trajs)
    assert [masses[i] for i in picks] == sorted(set(masses))            # one per mass, lightest first
    assert all(masses.index(masses[i]) == i for i in picks)             # the first of each mass
    same = [t.replace(mass=1.0) for t in trajs]
    assert default_indices(same, limit=3) == [0, 2, 5]                  # one mass: spread over the set
    m = load_model(model)
    seg = m.segment(trajs)
    fig = plot_segmentation(seg, trajs)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "" and fig.axes[2].get_xlabel() == "step" and ax.get_ylabel() == "position (m)"
    hand, box = ax.lines[0], ax.lines[1]
    assert hand.get_color() != box.get_color() and hand.get_linestyle() != box.get_linestyle()
    assert hand.get_linestyle() == "-" and box.get_linestyle() == "-."
    assert STATE_STYLES[:2] == ("-", "-.")
    times = 0.05 * np.arange(len(trajs[0])) + 2.0                      # 20 Hz from t = 2 s
    timed = [_Timed(trajs[0], times)] + list(trajs[1:])
    x, label = time_axis(timed[0])
    np.testing.assert_array_equal(x, times)
    assert label == "time (s)"
    fig = plot_segmentation(seg, timed, indices=[0])
    ax, band, strip = fig.axes[:3]
    np.testing.assert_array_equal(ax.lines[0].get_xdata(), times)
    assert strip.get_xlabel() == "time (s)"
    # step k is drawn at row k's time, from half-way after the previous row to half-way to the next (as
    # k - 0.5 .. k + 0.5 in steps)
    p = seg.phases(0)[-1]
    patch = ax.patches[-1]
    assert patch.get_x() == pytest.approx(times[p.start] - 0.025)
    assert patch.get_x() + patch.get_width() == pytest.approx(times[p.end] + 0.025)
    assert time_axis(_Timed(trajs[0], None))[1] == "step"


def test_select_cli_offers_the_library_criteria():
    from contacthmm.cli.select import CRITERIA, RULES
    from contacthmm.selection import CRITERIA as LIBRARY

    assert CRITERIA == LIBRARY and set(RULES) == set(CRITERIA)


def test_install_hints_work_from_an_index_and_from_a_clone():
    from contacthmm.extras import install_hint
    from contacthmm.io._deps import INSTALL_HINT

    assert install_hint("io") == "pip install 'contacthmm[io]' (from a clone of the repository: pip install '.[io]')"
    assert INSTALL_HINT == install_hint("io")


def test_segmenting_at_the_map_mass_costs_little(files):
    """What docs/own-data.md says of segment --masses: the modes at the MAP mass are those at the
    true mass, and the mixture over the candidates has the same most probable modes."""
    from contacthmm.inference.mass import estimate_mass, plug_in_masses

    d, data, model = files
    m = load_model(model)
    trajs = read_csv(data)
    blank = [t.replace(mass=None) for t in trajs]
    cands = [0.5, 1.5]
    masses, estimated = plug_in_masses(m, blank, cands)
    assert estimated.all()
    at_map = np.concatenate(m.decode(blank, mass=masses))
    at_true = np.concatenate(m.decode(trajs))
    assert np.mean(at_map == at_true) >= 0.99
    post = np.exp(estimate_mass(m, blank, cands).log_posterior)
    gammas = [m.predict_proba(blank, mass=c) for c in cands]
    mixed = np.concatenate([sum(post[s, j] * gammas[j][s] for j in range(len(cands))).argmax(1)
                            for s in range(len(blank))])
    plug = np.concatenate([g.argmax(1) for g in m.predict_proba(blank, mass=masses)])
    assert np.mean(mixed == plug) >= 0.99
