"""The bounds of every count- and size-like parameter, defined once, and the memory check.

The command line checks these while it parses its options (this module imports only the
standard library and :mod:`contacthmm.errors`, so ``--help`` stays fast), and the Python API
refuses the same values, so an absurd number is refused in milliseconds, naming the parameter
and its limit, instead of allocating gigabytes first.  Each bound is far beyond any useful
value; where the memory a value needs follows from the data (modes x steps, samples x steps),
:func:`check_memory` compares an estimate with the memory available before the arrays are made.
"""

from __future__ import annotations

import os

from contacthmm.errors import ContactHMMError

#: Modes of a switching model (and states of a Gaussian HMM).  The ARHMM paper's models have
#: up to 7 modes; an EM iteration costs O(steps x K^2) and every K x K transition matrix is
#: 8 K^2 bytes, so at 1,000 modes one pass over a single 120-step push is already 10^8
#: operations: far beyond what contact modes need, and still cheap to hold.
MAX_MODES = 1000

#: EM restarts (``n_init``).  Each restart is a whole fit, and the parts of every restart are
#: kept until the best is chosen; a hundred restarts is already a very thorough search.
MAX_RESTARTS = 1000

#: EM iterations per restart (``max_iter``).  EM converges in tens to hundreds of iterations;
#: the objective of every iteration is kept (``history_``), so the bound also bounds that list.
MAX_EM_ITERATIONS = 100_000

#: Cross-validation folds.  Every fold is one fit per number of modes; leave-one-out on a
#: thousand trajectories is the most any selection needs (and folds <= trajectories anyway).
MAX_FOLDS = 1000

#: Worker processes (``--jobs``).  Each worker is a Python process with its own copy of the
#: data and the compiled kernels (about 200 MB); more workers than cores only slow a run down,
#: and 256 exceeds the cores of any single machine the runners are made for (use ``--scheduler``
#: for a cluster).
MAX_JOBS = 256

#: Sampled predictions per trajectory (``predict --samples``).  The Monte Carlo error of the
#: RMSE falls as 1/sqrt(samples): 10^5 samples give it to 0.3 %; the memory the samples need is
#: checked against the memory available as well (:func:`check_memory`).
MAX_SAMPLES = 100_000

#: Repetitions per mass and support height of the simulated lifting set (the paper has 3):
#: 1,000 give 20,000 lifts, minutes of simulation and about a gigabyte of CSV.
MAX_REPETITIONS = 1000

#: Clouds averaged into the undeformed reference (``lfd featurize --reference-frames``): a few
#: seconds of a 30 Hz depth camera is plenty, and 10,000 is minutes of recording.
MAX_REFERENCE_FRAMES = 10_000

#: Bytes per step and mode a fit (of a switching model or a Gaussian HMM) holds at most at
#: once: about sixteen float64 (T, K) arrays (log emission likelihoods, their exponentials,
#: forward and backward messages, posteriors, the initial labels' one-hot weights, copies);
#: tracemalloc measured 30-100 bytes on the pushing set.
BYTES_PER_STEP_MODE = 16 * 8


def available_memory() -> int | None:
    """Memory this process may still allocate, in bytes (None where the system does not say).

    The smaller of the memory the system reports as available (``MemAvailable`` of
    ``/proc/meminfo``, which counts reclaimable caches; else the free pages) and the address
    space left under ``ulimit -v``.
    """
    have = _meminfo_available()
    if have is None:
        try:
            have = int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
        except (AttributeError, OSError, ValueError):
            have = None
    limit = _address_space_left()
    if limit is not None:
        have = limit if have is None else min(have, limit)
    return have


def _meminfo_available() -> int | None:
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _address_space_left() -> int | None:
    """RLIMIT_AS minus the address space already mapped (None without a limit)."""
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    except (ImportError, OSError, ValueError):
        return None
    if soft == resource.RLIM_INFINITY:
        return None
    try:
        with open("/proc/self/statm", encoding="ascii") as fh:
            used = int(fh.read().split()[0]) * int(os.sysconf("SC_PAGE_SIZE"))
    except (OSError, ValueError, IndexError, AttributeError):
        used = 0
    return max(0, soft - used)


def check_memory(need: int, what: str, advice: str, error: type = ContactHMMError) -> None:
    """Refuse a computation that would need more memory than is available.

    Parameters
    ----------
    need : int
        Bytes the computation needs (an estimate from the sizes of its arrays).
    what : str
        What asks for it, as the user wrote it (``"--samples 1000000"``, ``"n_modes=1000"``).
    advice : str
        What to do instead.
    error : type
        The exception class to raise (a :class:`~contacthmm.errors.ContactHMMError`).

    Raises
    ------
    error
        ``"<what> would need about X GB of memory ..., and Y GB are available: <advice>"``.
    """
    have = available_memory()
    if have is not None and need > have:
        raise error(f"{what} would need about {need / 1e9:.3g} GB of memory, and {have / 1e9:.3g} GB are "
                    f"available: {advice}")


def check_count(value, name: str, high: int, *, low: int = 1, error: type = ContactHMMError) -> int:
    """``value`` as an int in ``low..high``, or ``error`` naming ``name`` and the bounds."""
    import numbers

    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise error(f"{name} must be an integer from {low} to {high:,}, got {value!r}")
    if not low <= value <= high:
        raise error(f"{name} must be an integer from {low} to {high:,} (contacthmm's limit), got {value:,}")
    return int(value)
