"""What every model's fit stands on: the one EM driver every model configures
(:mod:`~contacthmm.fitting.driver`: restarts and their seeds, ``fixed``, ``warm_start``,
warnings, fit reports), the EM iteration loop (:mod:`~contacthmm.fitting.em`) and the initial
hard mode assignments (:mod:`~contacthmm.fitting.initialization`: k-means, random, and the ARHMM
paper's spectral clustering in :mod:`~contacthmm.fitting.spectral_init`).

Both :mod:`contacthmm.models` (the switching models) and :mod:`contacthmm.lfd` (the Gaussian
HMM) use it; it imports neither.
"""
