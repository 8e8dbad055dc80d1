"""``contacthmm fit``: fit a switching model to trajectories and save it as JSON."""

from __future__ import annotations

from contacthmm.cli._common import count, load_data, non_negative_float, prepare_output, seed_int
from contacthmm.limits import MAX_EM_ITERATIONS, MAX_MODES, MAX_RESTARTS
from contacthmm.names import COVARIANCE_TYPES, EMISSION_KINDS, INIT_METHODS, MODEL_NAMES as MODELS


def add_parser(sub, name):
    p = sub.add_parser(name, help="fit a model (EM) to trajectories and save it",
                       description="Fit one of the four switching models by EM and save it as JSON.")
    p.add_argument("data", help="trajectories (CSV in the data format, or .npz); with --format, a data set of "
                                "that format (a folder of trajectory files, a LeRobot folder, a robomimic file, a bag)")
    p.add_argument("--model", required=True, choices=MODELS, help="which model")
    p.add_argument("--modes", required=True, type=count(MAX_MODES, "modes"), help="number of modes kappa")
    p.add_argument("--out", required=True, help="model file to write (JSON)")
    p.add_argument("--features", default=None,
                   help="transition features of the STARHMMs, e.g. 'box-hand,desired-hand,mass'")
    p.add_argument("--init", default="spectral", choices=INIT_METHODS,
                   help="initial mode assignments (default: spectral, the paper's)")
    p.add_argument("--emission-inputs", default="mass,actions",
                   help="emission regressors besides the constant: any of mass,actions,state (default mass,actions)")
    p.add_argument("--emission", default=EMISSION_KINDS[0], choices=EMISSION_KINDS, metavar="KIND",
                   help=f"the emission part: {', '.join(EMISSION_KINDS)} (default {EMISSION_KINDS[0]}, the "
                        "paper's residual N(s_t+1 - s_t | A_k x_t, Sigma_k))")
    p.add_argument("--covariance-type", default="full", choices=COVARIANCE_TYPES,
                   help="structure of the residual covariance of every mode: full (the paper's), diag, spherical "
                        "(one variance per mode) or tied (one matrix shared by the modes); default full")
    p.add_argument("--n-init", type=count(MAX_RESTARTS, "restarts"), default=1, help="EM restarts, best kept (default 1)")
    p.add_argument("--max-iter", type=count(MAX_EM_ITERATIONS, "EM iterations"), default=100, help="EM iterations per restart (default 100)")
    p.add_argument("--tol", type=non_negative_float, default=1e-5,
                   help="relative objective change for convergence (default 1e-5)")
    p.add_argument("--seed", type=seed_int, default=0, help="random seed, 0 to 2**63 - 1 (default 0)")
    p.add_argument("--trajectories", default=None, help="comma-separated ids to train on (default: all)")
    p.add_argument("--verbose", action="store_true", help="print the objective of every EM iteration")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_stream_arguments(p)
    p.add_argument("--cache-dir", default=None, metavar="DIR",
                   help="with --stream: keep the chunk cache (every chunk's prepared arrays) in DIR, reused by a later "
                        "fit of the same data and design (default: a temporary folder removed at the end)")
    p.add_argument("--no-cache", action="store_true",
                   help="with --stream: no chunk cache, read the data in every pass (needs no disk)")
    return p


#: The formats of ``contacthmm.stream.chunks.FORMATS`` (a test checks they agree), and its largest
#: chunk bound: named here so that building the parser imports no reader.
STREAM_FORMATS = ("csv", "npz", "lerobot", "robomimic", "rosbag")
MAX_CHUNK_FRAMES = 10**12


def add_stream_arguments(p) -> None:
    """--format, --map, --stream, --chunk-frames, --dask (docs/scaling.md)."""
    p.add_argument("--format", default=None, choices=STREAM_FORMATS,
                   help="read DATA as this format, with the import map of --map for lerobot, robomimic and rosbag "
                        "(default: a CSV or .npz file, by its suffix)")
    p.add_argument("--map", default=None, help="import map (TOML) of a lerobot, robomimic or rosbag data set")
    p.add_argument("--stream", action="store_true",
                   help="read the data chunk by chunk, holding one chunk in memory at a time (docs/scaling.md)")
    p.add_argument("--chunk-frames", type=count(MAX_CHUNK_FRAMES, "chunk frames"), default=None,
                   help="with --stream: most frames of a chunk (lerobot, robomimic; default 1000000)")
    p.add_argument("--dask", default=None, metavar="local:N|tcp://HOST:PORT",
                   help="with --stream: process the chunks on Dask workers, a LocalCluster of N processes or a "
                        "running scheduler (its workers must read DATA at the same path)")


def open_stream_source(args):
    """The chunked source of DATA (``--format``, ``--map``, ``--chunk-frames``), or None when
    neither --format nor --stream is given (DATA is then a CSV or .npz file read whole)."""
    from contacthmm.cli._common import CLIError
    from contacthmm.stream import open_source

    if not args.stream and (args.chunk_frames is not None or args.dask is not None):
        raise CLIError("--chunk-frames and --dask need --stream")
    if args.format is None and args.map is not None:
        raise CLIError("--map needs --format lerobot, robomimic or rosbag")
    if args.format is None and not args.stream:
        return None
    fmt = args.format
    if fmt is None:
        suffix = str(args.data).lower().rsplit(".", 1)[-1]
        if suffix not in ("csv", "npz"):
            raise CLIError(f"--stream: give --format for {args.data} (csv, npz, lerobot, robomimic or rosbag)")
        fmt = suffix
    options = {} if args.chunk_frames is None else {"chunk_frames": args.chunk_frames}
    return open_source(fmt, args.data, args.map, **options)


def check_features(data, inputs, features) -> None:
    """Refuse transition features that are not finite and representable on this data, before fitting."""
    import numpy as np

    from contacthmm.cli._common import CLIError
    from contacthmm.data.csv_format import MAX_ABS_VALUE
    from contacthmm.models.design import Design

    if not features:
        return
    design = Design.from_trajectories(list(data), inputs, features)
    phi = design.batch(list(data)).features
    with np.errstate(all="ignore"):
        bad = ~np.isfinite(phi) | (np.abs(phi) > MAX_ABS_VALUE)
    if np.any(bad):
        j = int(np.flatnonzero(bad.any(axis=0))[0])
        raise CLIError(f"--features: {design.feature_names[j]!r} takes values outside the representable range "
                       f"(finite, |x| <= {MAX_ABS_VALUE:g}) on this data; rescale the expression")


def run(args) -> int:
    import time

    from contacthmm.model_files import save_model

    prepare_output(args.out, inputs=[args.data])
    _check_cache_dir(args)
    source = open_stream_source(args)
    if args.stream:
        return _run_streamed(args, source)
    if source is None:
        data = load_data(args.data)
    else:
        from contacthmm.data.csv_format import check_model_range
        from contacthmm.data.trajectory import TrajectorySet

        data = TrajectorySet([t for chunk in source for t in chunk])
        check_model_range(data, str(args.data))
    if args.trajectories:
        data = data.select([i.strip() for i in args.trajectories.split(",") if i.strip()])
    model, inputs = _model(args)
    check_features(data, inputs, args.features)
    t0 = time.perf_counter()
    model.fit(data)
    save_model(model, args.out)
    print(f"fitted {args.model} ({args.emission} emission) with {args.modes} modes on {len(data)} trajectories in "
          f"{time.perf_counter() - t0:.2f} s: log-likelihood {model.log_likelihood_:.3f}, "
          f"{model.n_iter_} EM iterations, converged: {model.converged_}; wrote {args.out}")
    return 0


def _model(args):
    from contacthmm.cli._common import CLIError
    from contacthmm.models.registry import PRESETS
    from contacthmm.models.switching import SwitchingModel

    inputs = tuple(i.strip() for i in args.emission_inputs.split(",") if i.strip())
    if args.model.startswith("starhmm") and not args.features:
        raise CLIError(f"{args.model} needs --features, e.g. --features 'box-hand,desired-hand,mass'")
    # the preset's own emission is left to the preset (its file then is a preset's, as always)
    emission = None if args.emission == PRESETS[args.model]["emission"] else args.emission
    model = SwitchingModel(args.model, args.modes, emission=emission, features=args.features, emission_inputs=inputs,
                           init=args.init, covariance_type=args.covariance_type, n_init=args.n_init,
                           max_iter=args.max_iter, tol=args.tol, random_state=args.seed,
                           verbose=args.verbose, progress=not (args.quiet or args.verbose))
    return model, inputs


def _check_cache_dir(args) -> None:
    """--cache-dir / --no-cache: with --stream only, outside the data, a folder that can be written."""
    from pathlib import Path

    from contacthmm.cli._common import CLIError

    if (args.cache_dir is not None or args.no_cache) and not args.stream:
        raise CLIError("--cache-dir and --no-cache need --stream")
    if args.cache_dir is None:
        return
    if args.no_cache:
        raise CLIError("--cache-dir and --no-cache exclude each other: give one")
    target, data = Path(args.cache_dir).resolve(), Path(args.data).resolve()
    if target == data or data in target.parents or target in data.parents:
        raise CLIError(f"--cache-dir {args.cache_dir} is inside (or holds) the data {args.data}: refusing to write "
                       "beside an input; give a folder elsewhere")
    from contacthmm.stream.cache import check_folder

    check_folder(args.cache_dir)


def _run_streamed(args, source) -> int:
    """``fit --stream``: EM over the chunks of ``source`` (serial or on Dask), the model saved."""
    import time

    from contacthmm.cli._common import CLIError
    from contacthmm.model_files import save_model
    from contacthmm.stream.fit import fit_stream

    if args.trajectories:
        raise CLIError("--trajectories is not streamed: import the trajectories you want, or fit without --stream")
    model, _ = _model(args)
    t0 = time.perf_counter()
    cache = False if args.no_cache else args.cache_dir
    fit_stream(model, source, chunk_progress=not (args.quiet or args.verbose), dask=args.dask, cache=cache)
    save_model(model, args.out)
    where = f" on Dask ({args.dask})" if args.dask else ""
    print(f"fitted {args.model} with {args.modes} modes streamed over {len(source.descriptors())} chunks{where} in "
          f"{time.perf_counter() - t0:.2f} s: log-likelihood {model.log_likelihood_:.3f}, "
          f"{model.n_iter_} EM iterations, converged: {model.converged_}; wrote {args.out}")
    return 0
