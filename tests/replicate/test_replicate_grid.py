"""The replication grid: cells, keys, shared fits, stable per-cell seeds."""

import hashlib
import subprocess
import sys

import pytest

from contacthmm.errors import DataError
from contacthmm.replicate.grid import FULL, QUICK, Cell, GridSpec, build_cells, split_seed, stable_seed


def test_stable_seed_is_sha256_of_seed_and_text():
    text = "push/starhmm-ee/k3/n15/f0/mass"
    expected = int.from_bytes(hashlib.sha256(f"0|{text}".encode()).digest()[:8], "big") >> 1
    assert stable_seed(0, text) == expected == 2327446336385976524
    assert 0 <= stable_seed(7, text) < 2**63


def test_stable_seed_does_not_depend_on_the_python_hash_seed():
    code = ("from contacthmm.replicate.grid import stable_seed; "
            "print(stable_seed(3, 'lift/starhmm-std/k2/n15/f1/mass'))")
    outs = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                           env={"PYTHONHASHSEED": h, "PATH": ""}).stdout for h in ("1", "2")}
    assert outs == {f"{stable_seed(3, 'lift/starhmm-std/k2/n15/f1/mass')}\n"}


def test_cell_seeds_are_distinct_and_depend_on_the_run_seed():
    cells = build_cells(FULL)
    seeds = [c.seed(0) for c in cells]
    assert len(set(seeds)) == len(cells)
    assert all(c.seed(0) != c.seed(1) for c in cells[:50])
    # the seed is a function of the key only, not of the experiments the fit serves
    a = Cell("push", ("kappa",), "starhmm-ee", 3, 15, 0)
    b = Cell("push", ("n_train", "horizon"), "starhmm-ee", 3, 15, 0, horizon=True)
    assert a.key == b.key and a.seed(5) == b.seed(5)


def test_split_seed_is_shared_by_models_and_kappa():
    assert split_seed(0, "push", 15) == stable_seed(0, "split/push/n15")
    assert split_seed(0, "push", 15) != split_seed(0, "push", 20) != split_seed(0, "lift", 20)


def test_full_grid_counts_and_shared_fits():
    cells = build_cells(FULL)
    keys = [c.key for c in cells]
    assert len(keys) == len(set(keys))
    push = [c for c in cells if c.task == "push"]
    lift = [c for c in cells if c.task == "lift"]
    # 4 models x 5 folds x (7 kappa + 7 sizes - 1 shared + 7 kappa without mass in the emission)
    assert len(push) == 4 * 5 * (7 + 7 - 1 + 7)
    assert len(lift) == 4 * 4 * 5
    shared = [c for c in push if c.n_modes == 3 and c.n_train == 15 and c.emission_mass]
    assert len(shared) == 20
    assert all(set(c.experiments) == {"kappa", "n_train", "horizon"} and c.horizon for c in shared)
    assert all(c.mass10 == (c.model.startswith("starhmm")) for c in lift)
    assert all(("kappa_mass10" in c.experiments) == c.mass10 for c in lift)
    seg = [c for c in cells if c.segmentation]
    assert sorted(c.key for c in seg) == ["lift/starhmm-ee/k2/n15/f0/mass", "push/starhmm-std/k3/n15/f0/mass"]


def test_quick_grid_is_a_reduced_version():
    cells = build_cells(QUICK)
    assert {c.n_modes for c in cells if c.task == "push"} == {1, 3}
    assert {c.n_train for c in cells if c.task == "push"} == {5, 15}
    assert {c.n_modes for c in cells if c.task == "lift"} == {1, 2}
    assert {c.fold for c in cells} == {0, 1}
    assert len(cells) == 4 * 2 * (2 + 2 - 1 + 2) + 4 * 2 * 2


@pytest.mark.parametrize("bad", [dict(push_sizes=(7,)), dict(push_sizes=(105,)), dict(models=("hmm",)),
                                 dict(tasks=("pour",)), dict(push_folds=6), dict(lift_n_train=50),
                                 dict(push_kappas=(0,))])
def test_invalid_grids_are_rejected(bad):
    with pytest.raises(DataError):
        build_cells(GridSpec(**bad))
