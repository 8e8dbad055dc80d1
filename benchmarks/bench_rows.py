"""Instructions per step of the kernels that evaluate the parts' rows, counted by valgrind.

On a machine shared with other jobs, wall-clock timings of the kernels move by 10-30 % from
run to run; the number of instructions a kernel executes does not.  This script counts them
with ``valgrind --tool=callgrind`` for a fixed workload of each kernel that calls the
residual-Gaussian row (and the entry-exit row), so that two builds of the kernels (say,
hand-written loops against row functions compiled into them) can be compared exactly:

* ``fused``: the scalar fused EM kernel (``engine.em_statistics`` without a lane layout),
  ARHMM-MassIndep K = 3 on 40 simulated pushes x 120 steps;
* ``lanes``: the lane kernel on the same data (``em_statistics`` with a forced lane layout);
* ``ee``: STARHMM-EE's fused E-step (``engine.ee_em_statistics``) on the same pushes;
* ``residual``: the residual emission's log-likelihoods (``log_likelihoods`` of the part);
* ``online``: one ``OnlineMassEstimator.step`` of STARHMM-EE with 5 candidate masses;
* ``policy``: one ``GMRaPolicy.step`` of ``bench_policy_step.py``'s model.

Each is called once untimed (numba loads or compiles it), then ``--calls`` times with
callgrind's collection switched on around the calls only (a two-function helper compiled
with the C compiler from valgrind's ``callgrind.h``); the figure is instructions per step
(per trajectory step for the EM kernels, per filter step for the online ones), Python's
dispatch included.  Needs ``valgrind`` and ``cc``.

``--against REV`` counts the package of another revision too, in the same run (the same
workloads, models fitted once), e.g. the hand-written kernels against the rows.

Run:  python benchmarks/bench_rows.py [--calls N] [--against REV] [--json]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

KERNELS = ("fused", "lanes", "ee", "residual", "online", "policy")
_TOGGLE_C = ("#include <valgrind/callgrind.h>\nvoid cg_toggle(void) { CALLGRIND_TOGGLE_COLLECT; }\n"
             "void cg_dump(void) { CALLGRIND_DUMP_STATS; }\n")


def _models(folder: Path):
    """Fit the two switching models once (outside valgrind) and save them with their data."""
    import warnings

    from contacthmm import SwitchingModel, save_model
    from contacthmm.fitting.em import ConvergenceWarning

    data = _pushes()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        for name, feats in (("arhmm-massindep", None), ("starhmm-ee", "box-hand, desired-hand, mass")):
            m = SwitchingModel(name, 3, features=feats, init="kmeans", max_iter=2, random_state=0).fit(data)
            save_model(m, folder / f"{name}.json")
    return data


def _pushes():
    from contacthmm.sim import push_dataset

    return list(push_dataset(0, masses=np.linspace(0.1, 2.1, 5), positions=np.linspace(0.05, 0.45, 8),
                             n_steps=120))


def _workload(kernel: str, folder: Path, data):
    """(callable, steps per call) of one kernel on the pushes ``data``, everything prepared."""
    from contacthmm import load_model

    if kernel == "policy":
        sys.path.insert(0, str(Path(__file__).parent))
        from bench_policy_step import N_IN, build_model

        policy = build_model(0).policy(input_dims=range(N_IN))
        s = np.ascontiguousarray(policy.conditional_.means_in[0] + 0.01)
        return (lambda: policy.step(s)), 1
    if kernel == "online":
        from contacthmm import OnlineMassEstimator

        model = load_model(folder / "starhmm-ee.json")
        est = OnlineMassEstimator(model, (0.1, 0.6, 1.1, 1.6, 2.1))
        traj = data[3]
        est.reset(traj.states[0], traj.commands[0])
        s, a = traj.states[1], traj.actions[0]
        return (lambda: est.step(s, a)), 1
    from contacthmm.engine import LaneLayout, ee_em_statistics, em_statistics

    name = "starhmm-ee" if kernel == "ee" else "arhmm-massindep"
    m = load_model(folder / f"{name}.json")
    batch = m.design_.batch(data)
    y, X, A_em, Linv, const = m.emission_.density_arrays(batch)
    steps = int(np.sum(batch.lengths))
    if kernel == "residual":
        return (lambda: m.emission_.log_likelihoods(batch)), steps
    log_pi = m.initial_.log_initial(batch)
    if kernel == "ee":
        tr = m.transitions_
        PhiT = tr.design_T(batch, "next")
        return (lambda: ee_em_statistics(log_pi, PhiT, tr.theta_term_, tr.theta_init_, y, X, A_em, Linv, const,
                                         batch.lengths)), steps
    trans = m.transitions_.log_transitions(batch)
    layout = LaneLayout.build(y, X, batch.lengths, force=True) if kernel == "lanes" else None
    return (lambda: em_statistics(log_pi, trans, y, X, A_em, Linv, const, batch.lengths, layout=layout)), steps


def _child(kernels, folder: Path, calls: int, lib: str) -> None:
    """Prepare every workload, then collect each one's calls into its own dump (callgrind's
    counters are dumped and zeroed after each kernel); print the steps per call of each."""
    import ctypes

    helper = ctypes.CDLL(lib)
    data = _pushes()
    loads = [_workload(kernel, folder, data) for kernel in kernels]
    for fn, _ in loads:
        fn()
    for fn, _ in loads:
        helper.cg_toggle()
        for _ in range(calls):
            fn()
        helper.cg_toggle()
        helper.cg_dump()
    print(" ".join(str(steps) for _, steps in loads))


def count(kernels, folder: Path, calls: int, lib: str, src: Path, name: str) -> list:
    """Instructions per step of every kernel of ``kernels`` (see the module docstring) with the
    package at ``src``, in one valgrind run after one run without it (which loads or compiles
    numba's cache)."""
    out = folder / f"callgrind.{name}.out"
    for old in folder.glob(out.name + ".*"):
        old.unlink()
    import llvmlite.binding as llvm

    # the host CPU named explicitly: valgrind's emulated CPU would otherwise give numba another
    # cache key, and every kernel would be compiled again (slowly) under valgrind
    env = dict(os.environ, NUMBA_NUM_THREADS="1", PYTHONHASHSEED="0", OMP_NUM_THREADS="1", PYTHONPATH=str(src),
               NUMBA_CPU_NAME=llvm.get_host_cpu_name(), NUMBA_CPU_FEATURES=llvm.get_host_cpu_features().flatten())
    child = [sys.executable, __file__, "--child", ",".join(kernels), str(folder), str(calls), lib]
    subprocess.run(child, env=env, check=True, capture_output=True, text=True)
    res = subprocess.run(["valgrind", "--tool=callgrind", "--collect-atstart=no", f"--callgrind-out-file={out}",
                          *child], env=env, check=True, capture_output=True, text=True)
    steps = [int(v) for v in res.stdout.split()[-len(kernels):]]
    per_step = []
    for i, n in enumerate(steps):
        dump = folder / f"{out.name}.{i + 1}"
        total = re.search(r"^(?:summary|totals):\s*(\d+)", dump.read_text(), re.M)
        per_step.append(int(total.group(1)) / calls / n)
    return per_step


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20, help="collected calls of each kernel")
    ap.add_argument("--kernels", default=",".join(KERNELS), help="comma-separated subset of " + ", ".join(KERNELS))
    ap.add_argument("--against", metavar="REV", help="also count the package of git revision REV (its src/, "
                    "extracted to a temporary folder), or of a src folder: keys against_*; the working tree's "
                    "are rows_*")
    ap.add_argument("--json", action="store_true", help="also write benchmarks/results/bench_rows.json")
    ap.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        kernels, folder, calls, lib = args.child
        _child(kernels.split(","), Path(folder), int(calls), lib)
        return 0
    figures = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        lib = folder / "libcgtoggle.so"
        (folder / "cgtoggle.c").write_text(_TOGGLE_C)
        subprocess.run(["cc", "-O2", "-shared", "-fPIC", "-o", str(lib), str(folder / "cgtoggle.c")], check=True)
        _models(folder)
        kernels = args.kernels.split(",")
        trees = [("rows", Path(__file__).resolve().parents[1] / "src")]
        if args.against and Path(args.against).is_dir():
            trees.insert(0, ("against", Path(args.against).resolve()))
        elif args.against:
            (folder / "against").mkdir()
            archive = subprocess.run(["git", "archive", args.against, "src"], check=True, capture_output=True,
                                     cwd=Path(__file__).resolve().parents[1]).stdout
            subprocess.run(["tar", "-x", "-C", str(folder / "against")], input=archive, check=True)
            trees.insert(0, ("against", folder / "against" / "src"))
        for name, src in trees:
            for kernel, per_step in zip(kernels, count(kernels, folder, args.calls, str(lib), src, name)):
                figures[f"{name}_{kernel}_instructions_per_step"] = round(per_step, 1)
                print(f"{name:<8} {kernel:<10} {per_step:12.1f} instructions per step")
    if args.json:
        from _results import write_results  # benchmarks/_results.py

        write_results(__file__, figures)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
