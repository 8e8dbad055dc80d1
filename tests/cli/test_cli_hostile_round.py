"""A hostile round against the command line: damaged data, model, map, bag and definition files,
as a new user or a hostile file would give them.  Every case ends with exit 2 and one line on
stderr (no traceback), every input byte-identical and no output or temporary file left -- or,
where the input is legal, exit 0 with a valid result."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from contacthmm.cli.main import main
from contacthmm.data.csv_format import read_csv, write_csv
from contacthmm.data.demo_format import Demonstration, read_demos, write_demos_csv
from contacthmm.model_files import load_model, save_model
from contacthmm.models.switching import SwitchingModel
from contacthmm.sim import PUSH_POSITIONS, push_dataset
from tests.io._io_layouts import write_robomimic
from tests.io._ros_writers import MS, joint_state, write_mcap, write_ros1, write_ros2
from tests.io.test_reader_corruption import cloud_recording


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """push.csv, m.json (an ARHMM-MassIndep), rm.hdf5 (robomimic), bags with /js, /hand and a tactile cloud."""
    d = tmp_path_factory.mktemp("hostile")
    data = push_dataset(seed=0, positions=PUSH_POSITIONS[:1])
    write_csv(data, d / "push.csv")
    save_model(SwitchingModel("arhmm-massindep", 2, init="kmeans", max_iter=3, random_state=0).fit(data), d / "m.json")
    write_robomimic(d / "rm.hdf5", [4, 5])
    rng = np.random.default_rng(0)
    write_demos_csv([Demonstration(f"d{i}", rng.normal(size=(30, 2)), rng.normal(size=(30, 1)), ("c_x", "c_y"),
                                   ("v",)) for i in range(3)], d / "demos.csv")
    rec = cloud_recording()
    rec["/js"] = ("sensor_msgs/msg/JointState", [(k * 40 * MS, joint_state(k * 40 * MS, ["a", "b", "a"],
                                                                            [k, 2 * k, 3 * k])) for k in range(12)])
    write_mcap(d / "run.mcap", rec)
    write_ros1(d / "run.bag", rec)
    write_ros2(d / "empty", {"/hand": ("std_msgs/msg/Float64", []), "/cmd": ("std_msgs/msg/Float64", []),
                             "/tactile/points": ("sensor_msgs/msg/PointCloud2", [])})
    empty = {"/hand": ("std_msgs/msg/Float64", []), "/cmd": ("std_msgs/msg/Float64", []),
             "/tactile/points": ("sensor_msgs/msg/PointCloud2", [])}
    write_mcap(d / "none.mcap", empty)
    write_ros1(d / "none.bag", empty)
    return d


BAG_MAP = """[state]
hand = "/hand.data"
sx = "frame:sensor.x"
[command]
c = "/cmd.data"
[frames]
sensor = { parent = "world", child = "sensor" }
[source]
clock = "/cmd"
"""
RM_MAP = '[state]\nx = "obs/robot0_eef_pos[0]"\n[action]\ndx = "actions[0]"\n'


def csv_text(made) -> str:
    return (made / "push.csv").read_text()


def _fit(data):
    return ["fit", data, "--model", "arhmm-massindep", "--modes", "2", "--max-iter", "2", "--out", "out.json"]


def _import_bag(bag="run.mcap", map_text=BAG_MAP):
    def setup(d):
        (d / "MAP.toml").write_text(map_text)
        return ["import", "rosbag", bag, "--map", "MAP.toml", "--out", "out.csv"]
    return setup


def _map_option(line):
    return _import_bag(map_text=BAG_MAP.replace('clock = "/cmd"\n', line + "\n"))


def _featurize(*extra, bag="run.mcap"):
    return lambda d: ["lfd", "featurize", bag, "--cloud", "/tactile/points", *extra, "--out", "out.csv"]


def _write(name, data):
    def setup(d):
        (d / name).write_bytes(data if isinstance(data, bytes) else data.encode())
    return setup


def _model_text(text):
    return _write("bad.json", text)


def _deep_json(n=100_000):
    return "[" * n + "]" * n


def _msg_path(content: bytes):
    def setup(d):
        f = d / "defs" / "my_pkg" / "msg" / "Thing.msg"
        f.parent.mkdir(parents=True)
        f.write_bytes(content)
    return setup


CASES = {
    # ------------------------------------------------------------------ CSV data
    "csv-bom": (lambda d, m: _write("x.csv", b"\xef\xbb\xbf" + (m / "push.csv").read_bytes())(d),
                lambda: _fit("x.csv"), 0),
    "csv-crlf": (lambda d, m: _write("x.csv", csv_text(m).replace("\n", "\r\n"))(d), lambda: _fit("x.csv"), 0),
    "csv-nul": (lambda d, m: _write("x.csv", csv_text(m).replace("\n", "\n\x00", 3))(d), lambda: _fit("x.csv"), 2),
    "csv-duplicated-column": (lambda d, m: _write("x.csv", "\n".join(
        ln + "," + ln.split(",")[-1] for ln in csv_text(m).splitlines()) + "\n")(d), lambda: _fit("x.csv"), 2),
    "csv-100k-columns": (lambda d, m: _write("x.csv", ",".join(f"state:c{i}" for i in range(100_000)) + "\n")(d),
                         lambda: _fit("x.csv"), 2),
    "csv-header-only": (lambda d, m: _write("x.csv", csv_text(m).splitlines()[0] + "\n")(d), lambda: _fit("x.csv"), 2),
    "csv-latin1": (lambda d, m: _write("x.csv", csv_text(m).encode() + b"\xe9\xff\n")(d), lambda: _fit("x.csv"), 2),
    "csv-plot-nul": (lambda d, m: _write("x.csv", csv_text(m).replace("\n", "\n\x00", 3))(d),
                     lambda: ["plot", "x.csv", "--out", "out.png"], 2),
    "csv-segment-empty": (lambda d, m: _write("x.csv", b"")(d),
                          lambda: ["segment", "m.json", "x.csv", "--out", "o.csv"], 2),
    "csv-is-hdf5": (lambda d, m: shutil.copy(m / "rm.hdf5", d / "x.csv"), lambda: _fit("x.csv"), 2),
    "csv-is-mcap": (lambda d, m: shutil.copy(m / "run.mcap", d / "x.csv"),
                    lambda: ["plot", "x.csv", "--out", "o.png"], 2),
    "demos-nul": (lambda d, m: _write("dm.csv", (m / "demos.csv").read_bytes().replace(b"\n", b"\n\x00", 2))(d),
                  lambda: ["lfd", "fit", "dm.csv", "--states", "2", "--out", "p.json"], 2),
    "demos-bom-crlf": (lambda d, m: _write("dm.csv", b"\xef\xbb\xbf" + (m / "demos.csv").read_bytes().replace(
        b"\n", b"\r\n"))(d),
        lambda: ["lfd", "fit", "dm.csv", "--states", "2", "--max-iter", "3", "--out", "p.json"], 0),
    "policy-nested-predict": (lambda d, m: _model_text(_deep_json())(d),
                              lambda: ["lfd", "predict", "bad.json", "demos.csv", "--out", "o.csv"], 2),
    "policy-is-switching-model": (lambda d, m: None,
                                  lambda: ["lfd", "predict", "m.json", "demos.csv", "--out", "o.csv"], 2),
    "npz-saved-then-a-key-added": (lambda d, m: np.savez(d / "x.npz", **_saved_npz(d, m), zz_extra=np.zeros(3)),
                                   lambda: _fit("x.npz"), 2),
    "npz-extra-keys": (lambda d, m: np.savez(d / "x.npz", a=np.zeros(3), b=np.ones((2, 2))), lambda: _fit("x.npz"), 2),
    "npz-is-text": (lambda d, m: _write("x.npz", "not a zip")(d), lambda: _fit("x.npz"), 2),
    "npy-as-data": (lambda d, m: np.save(d / "x.npy", np.zeros(3)), lambda: _fit("x.npy"), 2),
    # ------------------------------------------------------------------ model files
    "model-nested-1e5-info": (lambda d, m: _model_text(_deep_json())(d), lambda: ["info", "bad.json"], 2),
    "model-nested-1e5-predict": (lambda d, m: _model_text(_deep_json())(d),
                                 lambda: ["predict", "bad.json", "push.csv", "--samples", "1", "--out", "o.csv"], 2),
    "model-nested-dict-segment": (lambda d, m: _model_text('{"a":' * 100_000 + "1" + "}" * 100_000)(d),
                                  lambda: ["segment", "bad.json", "push.csv", "--out", "o.csv"], 2),
    "model-non-utf8-estimate": (lambda d, m: _write("bad.json", b'{"format": "\xff\xfe"}')(d),
                                lambda: ["estimate-mass", "bad.json", "push.csv", "--masses", "0.1,0.6"], 2),
    "model-huge-number": (lambda d, m: _model_text('{"format": "contacthmm-switching-model", "version": '
                                                    + "9" * 100_000 + "}")(d), lambda: ["info", "bad.json"], 2),
    "model-nan-literal": (lambda d, m: _model_text((m / "m.json").read_text().replace("[", "[NaN, ", 1))(d),
                          lambda: ["info", "bad.json"], 2),
    "model-bom": (lambda d, m: _write("bad.json", b"\xef\xbb\xbf" + (m / "m.json").read_bytes())(d),
                  lambda: ["info", "bad.json"], 0),
    "model-duplicate-keys": (lambda d, m: _model_text((m / "m.json").read_text().replace(
        "{", '{"format": "contacthmm-gaussian-hmm", ', 1))(d), lambda: ["info", "bad.json"], 2),
    "model-is-folder": (lambda d, m: (d / "bad.json").mkdir(), lambda: ["info", "bad.json"], 2),
    "lfd-info-nested": (lambda d, m: _model_text(_deep_json())(d), lambda: ["lfd", "info", "bad.json"], 2),
    # ------------------------------------------------------------------ import maps and bags
    "map-clock-int": (lambda d, m: _map_option("clock = 5")(d), lambda: None, 2),
    "map-time-list": (lambda d, m: _map_option("time = [1]")(d), lambda: None, 2),
    "map-split-bool": (lambda d, m: _map_option("split = true")(d), lambda: None, 2),
    "map-split-gap-text": (lambda d, m: _map_option('split_gap = "x"')(d), lambda: None, 2),
    "map-split-gap-nan": (lambda d, m: _map_option("split_gap = nan")(d), lambda: None, 2),
    "map-hold-string": (lambda d, m: _map_option('hold = "/hand"')(d), lambda: None, 2),
    "map-hold-of-ints": (lambda d, m: _map_option("hold = [1, 2]")(d), lambda: None, 2),
    "map-unknown-option": (lambda d, m: _map_option('colck = "/cmd"')(d), lambda: None, 2),
    "map-frames-no-child": (lambda d, m: _import_bag(map_text=BAG_MAP.replace(', child = "sensor"', ""))(d),
                            lambda: None, 2),
    "map-frames-not-a-table": (lambda d, m: _import_bag(map_text=BAG_MAP.replace(
        'sensor = { parent = "world", child = "sensor" }', 'sensor = "world"'))(d), lambda: None, 2),
    "map-frames-parent-int": (lambda d, m: _import_bag(map_text=BAG_MAP.replace('parent = "world"', "parent = 3"))(d),
                              lambda: None, 2),
    "map-selector-matches-nothing": (lambda d, m: _import_bag(map_text=BAG_MAP.replace(
        'hand = "/hand.data"', 'q = "/js.position[name=zz]"'))(d), lambda: None, 2),
    "map-selector-matches-several": (lambda d, m: _import_bag(map_text=BAG_MAP.replace(
        'hand = "/hand.data"', 'q = "/js.position[name=a]"'))(d), lambda: None, 2),
    "map-not-utf8": (lambda d, m: _write("MAP.toml", b'[state]\nx = "\xff"\n')(d), lambda: None, 2),
    "map-nul": (lambda d, m: _write("MAP.toml", BAG_MAP.replace("[state]", "[state]\x00"))(d), lambda: None, 2),
    "map-bom-crlf": (lambda d, m: _write("MAP.toml", b"\xef\xbb\xbf" + BAG_MAP.replace("\n", "\r\n").encode())(d),
                     lambda: None, 0),
    "bag-zero-messages": (lambda d, m: _import_bag("empty", '[state]\nhand = "/hand.data"\n[command]\nc = "/cmd.data"\n'
                                                   '[source]\nclock = "/cmd"\n')(d), lambda: None, 2),
    "bag-mcap-zero-messages": (lambda d, m: _import_bag("none.mcap", BAG_MAP.replace("sx", "#"))(d), lambda: None, 2),
    "bag-ros1-zero-messages": (lambda d, m: _import_bag("none.bag")(d), lambda: None, 2),
    "featurize-mcap-zero-messages": (lambda d, m: None, lambda: _featurize("--reference-frames", "1",
                                                                           bag="none.mcap")(None), 2),
    "featurize-ros1-zero-messages": (lambda d, m: None, lambda: _featurize("--reference-frames", "1",
                                                                           bag="none.bag")(None), 2),
    "bag-ros1-legal": (lambda d, m: _import_bag("run.bag")(d), lambda: None, 0),
    "bag-mcap-truncated": (lambda d, m: (_write("cut.mcap", (m / "run.mcap").read_bytes()[:-100])(d),
                                         _import_bag("cut.mcap")(d)), lambda: None, 2),
    "robomimic-map-wrong-key-type": (lambda d, m: _write("MAP.toml", '[state]\nx = 3\n')(d),
                                     lambda: ["import", "robomimic", "rm.hdf5", "--map", "MAP.toml",
                                              "--out", "o.csv"], 2),
    "lerobot-not-a-dataset": (lambda d, m: (_write("MAP.toml", RM_MAP)(d), (d / "lr").mkdir()),
                              lambda: ["import", "lerobot", "lr", "--map", "MAP.toml", "--out", "o.csv"], 2),
    "msg-path-garbage": (lambda d, m: (_msg_path(b"\x00\x01garbage %%% [[[")(d), _import_bag()(d)),
                         lambda: ["import", "rosbag", "run.mcap", "--map", "MAP.toml", "--msg-path", "defs",
                                  "--out", "out.csv"], 2),
    "msg-path-non-utf8": (lambda d, m: (_msg_path(b"float64 x\n# \xff\xfe\n")(d), _import_bag("run.bag")(d)),
                          lambda: ["import", "rosbag", "run.bag", "--map", "MAP.toml", "--msg-path", "defs",
                                   "--out", "out.csv"], 2),
    "msg-path-is-file": (lambda d, m: (_write("defs", "float64 x")(d), _import_bag()(d)),
                         lambda: ["import", "rosbag", "run.mcap", "--map", "MAP.toml", "--msg-path", "defs",
                                  "--out", "out.csv"], 2),
    # ------------------------------------------------------------------ lfd featurize on bags
    "featurize-legal": (lambda d, m: None, lambda: _featurize("--reference-frames", "1", "--pose", "world:sensor",
                                                               "--output", "v=/cmd.data")(None), 0),
    "featurize-reference-damaged": (lambda d, m: _write("ref.npy", b"\x93NUMPY\x01\x00garbage")(d),
                                    lambda: _featurize("--reference", "ref.npy")(None), 2),
    "featurize-reference-text-array": (lambda d, m: np.save(d / "ref.npy", np.full((2, 3, 3), "a")),
                                       lambda: _featurize("--reference", "ref.npy")(None), 2),
    "featurize-reference-huge-header": (lambda d, m: _write("ref.npy", _huge_npy())(d),
                                        lambda: _featurize("--reference", "ref.npy")(None), 2),
    "featurize-topic-not-a-cloud": (lambda d, m: None, lambda: ["lfd", "featurize", "run.mcap", "--cloud", "/cmd",
                                                                "--reference-frames", "1", "--out", "out.csv"], 2),
    "featurize-zero-messages": (lambda d, m: None, lambda: ["lfd", "featurize", "empty", "--cloud", "/tactile/points",
                                                            "--reference-frames", "1", "--out", "out.csv"], 2),
    "featurize-output-selector-several": (lambda d, m: None, lambda: _featurize(
        "--reference-frames", "1", "--output", "q=/js.position[name=a]")(None), 2),
    "featurize-mcap-damaged": (lambda d, m: _write("cut.mcap", _flip((m / "run.mcap").read_bytes()))(d),
                               lambda: _featurize("--reference-frames", "1", bag="cut.mcap")(None), 2),
}


def _saved_npz(d, m) -> dict:
    from contacthmm.data import read_csv as read, save_npz

    save_npz(read(m / "push.csv"), d / "saved.npz")
    with np.load(d / "saved.npz") as z:
        out = dict(z)
    (d / "saved.npz").unlink()
    return out


def _huge_npy() -> bytes:
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": (10**6, 10**6, 3)})
    return buf.getvalue()


def _flip(b: bytes) -> bytes:
    """The first chunk's bytes overwritten (the data of the first messages)."""
    b = bytearray(b)
    b[200:260] = b"\xff" * 60
    return bytes(b)


def snapshot(folder):
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else None) for p in sorted(folder.rglob("*"))}


@pytest.mark.parametrize("case", sorted(CASES))
def test_hostile_input(made, tmp_path, capsys, monkeypatch, case):
    setup, argv, code = CASES[case]
    for name in ("push.csv", "m.json", "rm.hdf5", "run.mcap", "run.bag", "demos.csv", "none.mcap", "none.bag"):
        shutil.copy(made / name, tmp_path / name)
    shutil.copytree(made / "empty", tmp_path / "empty")
    monkeypatch.chdir(tmp_path)
    made_args = setup(tmp_path, made)  # the import cases' setup gives the command line
    args = argv()
    if args is None:
        args = (["import", "rosbag", "run.mcap", "--map", "MAP.toml", "--out", "out.csv"] if made_args is None
                else made_args if isinstance(made_args, list) else made_args[-1])
    before = snapshot(tmp_path)
    capsys.readouterr()
    rc = main([str(a) for a in args])
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if ": warning: " not in ln]
    if code == 0:  # legal input: a valid result
        assert rc == 0, err
        if "--out" in args:
            out = tmp_path / args[args.index("--out") + 1]
            if out.suffix == ".json" and args[0] == "fit":
                assert load_model(out).n_modes == 2
            elif out.suffix == ".json":
                assert load_model(out).hmm.n_states == 2
            else:
                assert len(read_csv(out) if args[0] == "import" else read_demos(out)) >= 1
        return
    assert rc == 2, (rc, err)
    assert len(err) == 1 and err[0].startswith("contacthmm ") and ": error: " in err[0], err
    assert snapshot(tmp_path) == before, "an input changed or an output / temporary file was left"
    print(case, "->", err[0])
