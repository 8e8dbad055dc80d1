"""The one seed rule of contacthmm: a seed is an integer 0 <= seed <= :data:`SEED_MAX`.

Every ``random_state`` argument and every ``--seed`` option follows it; a ``numpy`` Generator
(for a caller that manages its own stream), a legacy ``numpy.random.RandomState`` (scikit-learn's
``check_random_state`` convention: the work draws from that stream, so it advances it) and
``None`` (fresh entropy) are also accepted by the library.
"""

from __future__ import annotations

import numbers

import numpy as np

from contacthmm.errors import ModelError

#: Largest seed: numpy draws child seeds as int64, so a seed fits in 63 bits.
SEED_MAX = 2**63 - 1


def check_seed(seed, name: str = "random_state") -> int:
    """``seed`` as an int if it is an integer in [0, SEED_MAX], else a ModelError naming ``name``."""
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or not 0 <= int(seed) <= SEED_MAX:
        raise ModelError(f"{name} must be an integer from 0 to 2**63 - 1 (or None, a numpy Generator or a "
                         f"numpy RandomState), got {seed!r}")
    return int(seed)


def validate_random_state(random_state, name: str = "random_state") -> None:
    """Raise the ModelError of :func:`check_seed` unless ``random_state`` is None, a Generator,
    a RandomState or a seed; draws nothing (a hyper-parameter check before any work)."""
    if random_state is None or isinstance(random_state, (np.random.Generator, np.random.RandomState)):
        return
    check_seed(random_state, name)


def check_random_state(random_state, name: str = "random_state") -> np.random.Generator:
    """A numpy Generator from ``None``, a seed (see :func:`check_seed`), a Generator (used as it
    is) or a RandomState (a Generator seeded by one draw from it: the same RandomState state
    gives the same Generator, and the RandomState advances)."""
    if random_state is None or isinstance(random_state, np.random.Generator):
        return np.random.default_rng(random_state)
    if isinstance(random_state, np.random.RandomState):
        return np.random.default_rng(int(random_state.randint(0, SEED_MAX, dtype=np.int64)))
    return np.random.default_rng(check_seed(random_state, name))
