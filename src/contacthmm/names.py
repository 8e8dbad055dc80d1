"""The names a user types, defined once: the models, the emission kinds, the EM initialisation methods, the covariance types.

Standard library only, so that the command line can offer them as choices without importing
numpy (``contacthmm --help`` stays fast).  ``models.registry`` builds the models these names
stand for, ``fitting.initialization`` the initialisations; the CLI and the replication grid
take their choices from here.
"""

#: The four models of the ARHMM paper (Kroemer & Peters 2017, Table I), in the paper's order.
MODEL_NAMES = ("arhmm-massindep", "arhmm-massdep", "starhmm-std", "starhmm-ee")

#: What ``contacthmm warm`` compiles the kernels of: the four models and the LfD paper's HMM.
WARM_TARGETS = (*MODEL_NAMES, "gaussianhmm")

#: The models whose mode transitions depend on the observed state (they need transition features).
STATE_BASED = ("starhmm-std", "starhmm-ee")

#: Initial mode assignments for EM (Section III-D); the first is the default (the paper's).
INIT_METHODS = ("spectral", "kmeans", "random")

#: The emission part kinds of the package's own parts (``models.registry`` registers their
#: classes; a test checks the two agree); the first is the default, the four presets' emission.
EMISSION_KINDS = ("residual-gaussian", "student-t")

#: Covariance structures of the Gaussian emissions (hmmlearn's names); the first is the default.
COVARIANCE_TYPES = ("full", "diag", "spherical", "tied")

#: Initial covariances of the LfD side's GaussianHMM (``init_covariance``); the first is the default.
INIT_COVARIANCES = ("kmeans", "random", "data")
