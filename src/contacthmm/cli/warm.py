"""``contacthmm warm``: compile the numba kernels ahead of their first use (:mod:`contacthmm.warmup`)."""

from __future__ import annotations

from contacthmm.cli._common import count, positive_int
from contacthmm.names import EMISSION_KINDS, WARM_TARGETS

#: The largest number of modes with kernels of its own (``engine.kernels_lanes.MAX_STATES``; a
#: test checks the two agree): the parser refuses more, numba not imported.
MAX_WARM_MODES = 8


def add_parser(sub, name):
    p = sub.add_parser(name, help="compile the kernels ahead of their first use (Docker images, Dask workers)",
                       description="Compile the numba kernels of the named models now (or load them from the "
                                   "caches on disk), so that later runs on this machine load them instead of "
                                   "compiling on first use: for a Docker image, Dask workers or a robot computer. "
                                   "Each model runs on small simulated data what its users run: fitting, scoring, "
                                   "prediction, mass estimation, segmentation and the online filters.")
    p.add_argument("--model", action="append", choices=WARM_TARGETS, metavar="MODEL",
                   help=f"a model to warm, repeated for several (default all: {', '.join(WARM_TARGETS)})")
    p.add_argument("--modes", type=count(MAX_WARM_MODES, "modes with kernels of their own"), nargs="+", default=[3],
                   metavar="K", help="numbers of modes to compile for (default 3; above 8 the kernels are the "
                                     "same for every number)")
    p.add_argument("--emission", choices=EMISSION_KINDS, default=EMISSION_KINDS[0],
                   help=f"the switching models' emission (default {EMISSION_KINDS[0]})")
    p.add_argument("--jobs", type=positive_int, default=None,
                   help="processes side by side (default: one per model, at most one per core)")
    return p


def run(args) -> int:
    import os
    import time

    from contacthmm.engine.generated import cache_folder
    from contacthmm.warmup import default_jobs, warm

    targets = tuple(dict.fromkeys(args.model or WARM_TARGETS))
    jobs = min(args.jobs or default_jobs(len(targets)), len(targets))
    print(f"compiling the kernels of {len(targets)} model{'s' if len(targets) > 1 else ''} for "
          f"{', '.join(map(str, args.modes))} modes on {jobs} process{'es' if jobs > 1 else ''} "
          "(10-30 s per model and core when nothing is cached yet)", flush=True)
    start = time.perf_counter()
    warm(targets, n_modes=args.modes, emission=args.emission, n_jobs=jobs,
         progress=lambda name, s: print(f"  {name}: ready ({s:.1f} s)", flush=True))
    # numba's own choice: NUMBA_CACHE_DIR, else beside the package's sources where writable, else
    # its folder in the user's cache
    numba_cache = os.environ.get("NUMBA_CACHE_DIR") or "numba's cache (beside the package, or in the user's cache)"
    print(f"done in {time.perf_counter() - start:.1f} s; cached in {numba_cache} and {cache_folder()}")
    return 0
