"""Work handed out to the engine's threads one unit at a time, by an atomic counter.

A kernel run on several threads (``engine.threads.run_shares``) calls :func:`claim` for the
index of its next unit of work (a chunk of sequences) until the indices run out.  A thread that
starts late -- waking a sleeping worker takes ~0.1 ms -- or is slowed by another process on its
core then computes fewer units instead of keeping the others waiting for its fixed share.  Each
unit writes its own rows and partial sums, added in unit order afterwards, so which thread
computed which unit does not change a bit of the result.
"""

from __future__ import annotations

import numpy as np
from numba import types
from numba.extending import intrinsic


@intrinsic
def claim(typingctx, counter):
    """The value of ``counter[0]`` (a C-contiguous int64 array) before an atomic increment: the
    index of the next unit of work, each index handed to exactly one caller."""
    if not (isinstance(counter, types.Array) and counter.dtype == types.int64):
        return None
    sig = types.int64(counter)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        one = context.get_constant(types.int64, 1)
        # "monotonic": the counter orders no other memory; the threads' results are joined by
        # the thread pool's own synchronisation
        return builder.atomic_rmw("add", ary.data, one, "monotonic")

    return sig, codegen


def new_counter() -> np.ndarray:
    """A counter for :func:`claim`, starting at unit 0."""
    return np.zeros(1, dtype=np.int64)
