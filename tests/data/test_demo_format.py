"""The demonstration format: round trips (CSV and npz) and one test per rule, naming file/line/column."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from contacthmm.data.demo_format import (
    Demonstration, DemonstrationSet, DemoFormatError, load_demos_npz, read_demos, read_demos_csv,
    read_demos_csv_text, save_demos_npz, write_demos_csv,
)
from contacthmm.errors import DataError

GOOD = ("sequence,step,input:c_x,input:c_y,output:v_x,meta:kind\n"
        "a,0,0.1,0.2,1.0,pipe\n"
        "a,1,0.15,0.25,1.5,pipe\n"
        "b,0,1e-3,-2,0.5,tube\n")


def _set(n=3, seed=0, outputs=1):
    rng = np.random.default_rng(seed)
    return DemonstrationSet([
        Demonstration(f"s{i}", rng.standard_normal((4 + i, 2)), rng.standard_normal((4 + i, outputs)),
                      ("c_x", "lambda_1"), tuple(f"v{j}" for j in range(outputs)),
                      {"kind": np.array([f"k{i},\"q\"" for _ in range(4 + i)])})
        for i in range(n)])


def test_reads_the_documented_example():
    d = read_demos_csv_text(GOOD, source="demo.csv")
    assert d.ids == ["a", "b"]
    assert d.input_names == ("c_x", "c_y") and d.output_names == ("v_x",)
    np.testing.assert_array_equal(d[0].inputs, [[0.1, 0.2], [0.15, 0.25]])
    np.testing.assert_array_equal(d[1].outputs, [[0.5]])
    assert list(d[0].meta["kind"]) == ["pipe", "pipe"]
    np.testing.assert_array_equal(d[0].columns(["v_x", "c_x"]), [[1.0, 0.1], [1.5, 0.15]])


def test_column_order_is_free_and_outputs_optional():
    text = "input:b,step,sequence\n1,0,x\n2,1,x\n"
    d = read_demos_csv_text(text)
    assert d.output_names == () and d[0].outputs.shape == (2, 0)
    np.testing.assert_array_equal(d[0].inputs[:, 0], [1, 2])


def test_csv_round_trip_is_bitwise(tmp_path):
    demos = _set()
    path = tmp_path / "d.csv"
    write_demos_csv(demos, path)
    assert read_demos_csv(path).equals(demos)


@given(st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64), min_size=2, max_size=12))
def test_any_finite_float_round_trips(values):
    d = DemonstrationSet([Demonstration("x", np.array(values)[:, None], np.zeros((len(values), 1)), ("a",), ("b",))])
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "d.csv"
        write_demos_csv(d, p)
        assert read_demos_csv(p).equals(d)


def test_npz_round_trip(tmp_path):
    demos = _set(outputs=2)
    save_demos_npz(demos, tmp_path / "d.npz")
    assert load_demos_npz(tmp_path / "d.npz").equals(demos)
    assert read_demos(tmp_path / "d.npz").equals(demos)


def test_tolerated_bom_crlf_blank_lines_spaces():
    text = "\ufeff" + GOOD.replace("\n", "\r\n").replace("a,1,0.15", "a,1, 0.15 ") + "\r\n\r\n"
    d = read_demos_csv_text(text.lstrip("\ufeff"))
    assert d[0].inputs[1, 0] == 0.15


def test_text_with_a_byte_order_mark_reads_as_the_file_does(tmp_path):
    p = tmp_path / "bom.csv"
    p.write_bytes(b"\xef\xbb\xbf" + GOOD.encode())
    assert read_demos_csv_text("\ufeff" + GOOD).equals(read_demos_csv(p))
    assert read_demos_csv_text("\ufeff" + GOOD).input_names == ("c_x", "c_y")


def test_bom_and_bad_utf8_from_file(tmp_path):
    p = tmp_path / "bom.csv"
    p.write_bytes(b"\xef\xbb\xbf" + GOOD.encode())
    assert read_demos_csv(p).ids == ["a", "b"]
    p.write_bytes(GOOD.encode() + b"c,0,\xff,1,1,x\n")
    with pytest.raises(DemoFormatError, match=r"line 5.*UTF-8") as e:
        read_demos_csv(p)
    assert e.value.path == str(p)


def _bad(text, line, *fragments, column=None):
    with pytest.raises(DemoFormatError) as e:
        read_demos_csv_text(text, source="f.csv")
    err = e.value
    assert err.line == line, str(err)
    assert str(err).startswith(f"f.csv, line {line}")
    if column is not None:
        assert err.column == column and f"column {column!r}" in str(err)
    for f in fragments:
        assert f in str(err), str(err)
    return err


H = "sequence,step,input:a,output:v\n"


@pytest.mark.parametrize("text,line,frag,column", [
    ("", 1, "the file is empty", None),
    (H, 2, "no data rows", None),
    ("sequence,step,,input:a\n", 1, "column 3 of the header is empty", None),
    ("sequence,step,input:a,input:a\n", 1, "appears twice", "input:a"),
    ("sequence,step,input:a,force\n", 1, "rename it 'meta:force'", "force"),
    ("sequence,step,input:a,state:x\n", 1, "unknown column", "state:x"),
    ("sequence,step,Input:a\n", 1, "lower case", "Input:a"),
    ("sequence,step,input:a, output:v\n", 1, "remove the spaces", " output:v"),
    ("sequence,step,input:1a\n", 1, "must match", "input:1a"),
    ("sequence,input:a\n", 1, "required column 'step' is missing", None),
    ("step,input:a\n", 1, "required column 'sequence' is missing", None),
    ("sequence,step,meta:k\n", 1, "no 'input:<name>' or 'output:<name>'", None),
    ("sequence,step,input:a,output:a\n", 1, "both an input and an output", "output:a"),
    (H + "x,0,1\n", 2, "the row has 3 fields, the header has 4", None),
    (H + ",0,1,2\n", 2, "sequence id is empty", "sequence"),
    (H + '"x,y",0,1,2\n', 2, "contains a comma", "sequence"),
    (H + "x,0,1,2\ny,0,1,2\nx,1,1,2\n", 4, "reappears", "sequence"),
    (H + "x,,1,2\n", 2, "step is blank", "step"),
    (H + "x,0.5,1,2\n", 2, "not a whole number", "step"),
    (H + "x,1,1,2\n", 2, "starts at step 0", "step"),
    (H + "x,0,1,2\nx,2,1,2\n", 3, "from 0 to 2", "step"),
    (H + "x,0,1,2\nx,0,1,2\n", 3, "from 0 to 0", "step"),
    (H + "x,0,,2\n", 2, "blank where a number is required", "input:a"),
    (H + "x,0,1,nan\n", 2, "must be finite", "output:v"),
    (H + "x,0,1,-inf\n", 2, "must be finite", "output:v"),
    (H + "x,0,1,1e999\n", 2, "too large", "output:v"),
    (H + "x,0,1,0x10\n", 2, "not a decimal number", "output:v"),
    (H + "x,0,1,\"2\n", 2, "not valid CSV", None),
])
def test_every_rule(text, line, frag, column):
    _bad(text, line, frag, column=column)


def test_sequence_is_named():
    err = _bad(H + "x,0,1,2\nx,1,1,nan\n", 3, "sequence 'x'")
    assert err.sequence == "x"


def test_writer_refuses_what_would_not_read_back(tmp_path):
    d = DemonstrationSet([Demonstration("a,b", np.zeros((2, 1)), np.zeros((2, 1)), ("x",), ("y",))])
    with pytest.raises(DemoFormatError, match="refusing to write"):
        write_demos_csv(d, tmp_path / "w.csv")
    assert not (tmp_path / "w.csv").exists()


@pytest.mark.parametrize("make,msg", [
    (lambda: Demonstration("a", np.zeros((2, 1)), np.zeros((3, 1)), ("x",), ("y",)), "same T"),
    (lambda: Demonstration("a", np.full((2, 1), np.nan), np.zeros((2, 1)), ("x",), ("y",)), "NaN"),
    (lambda: Demonstration("a", np.zeros((2, 1)), np.zeros((2, 1)), ("x",), ("x",)), "both inputs and outputs"),
    (lambda: Demonstration("a", np.zeros((2, 1)), np.zeros((2, 1)), ("1x",), ("y",)), "not of the form"),
    (lambda: Demonstration("a", np.zeros((2, 2)), np.zeros((2, 1)), ("x",), ("y",)), "names for arrays"),
    (lambda: Demonstration("a", np.zeros((2, 1)), np.zeros((2, 1)), ("x",), ("y",), {"k": ["1"]}), "meta 'k'"),
    (lambda: DemonstrationSet([]), "no demonstrations"),
    (lambda: DemonstrationSet([Demonstration("a", np.zeros((2, 1)), np.zeros((2, 1)), ("x",), ("y",))] * 2),
     "unique"),
    (lambda: DemonstrationSet([Demonstration("a", np.zeros((2, 1)), np.zeros((2, 1)), ("x",), ("y",)),
                               Demonstration("b", np.zeros((2, 1)), np.zeros((2, 1)), ("z",), ("y",))]),
     "shares its columns"),
])
def test_container_rules(make, msg):
    with pytest.raises(DataError, match=msg):
        make()


def test_npz_errors(tmp_path):
    p = tmp_path / "x.npz"
    np.savez(p, input_names=np.array(["a"]), output_names=np.array(["b"]), S=np.zeros((3, 1)), A=np.zeros((3, 1)),
             lengths=np.array([2, 2]))
    with pytest.raises(DataError, match=r"x.npz: S is \(3, 1\)"):
        load_demos_npz(p)
    np.savez(p, input_names=np.array(["a"]), S=np.zeros((3, 1)))
    with pytest.raises(DataError, match="'output_names' is missing"):
        load_demos_npz(p)
    p.write_bytes(b"not a zip")
    with pytest.raises(DataError, match="not a .npz"):
        load_demos_npz(p)


def test_npz_extra_array_refused(tmp_path):
    """An array the format does not read is named instead of being dropped without a word;
    meta_ arrays and the simulated tasks' own arrays are read."""
    p = tmp_path / "x.npz"
    base = dict(input_names=np.array(["a"]), output_names=np.array(["b"]), S=np.zeros((3, 1)), A=np.ones((3, 1)),
                lengths=np.array([3]))
    np.savez(p, **base, force=np.zeros(3))
    with pytest.raises(DataError, match=r"x.npz: demonstration file holds arrays .*\['force'\].*meta_<name>"):
        load_demos_npz(p)
    np.savez(p, **base, meta_force=np.array(["1", "2", "3"]), centroid=np.zeros((3, 3)), success=np.array([True]))
    demos = load_demos_npz(p)
    assert list(demos[0].meta["force"]) == ["1", "2", "3"] and list(demos[0].meta["success"]) == ["True"] * 3


def test_columns_by_name_error():
    d = read_demos_csv_text(GOOD)[0]
    with pytest.raises(DataError, match="no input or output named 'zz'"):
        d.columns(["zz"])
