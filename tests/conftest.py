"""Test-wide set-up: matplotlib without a screen, deterministic hypothesis.

The test folders are packages, so shared helpers are imported by name
(``from tests.models._arhmm_truth import ...``), with no ``sys.path`` edits.
"""

import os

import matplotlib

matplotlib.use("Agg")

# property-based tests draw the same examples on every run and machine (no flaky CI)
from hypothesis import settings

settings.register_profile("contacthmm", derandomize=True, database=None, deadline=None)
settings.load_profile("contacthmm")

# the compile notice is an extra stderr line on whichever test first compiles a kernel (on a fresh
# machine); the commands' own stderr is what the tests check. tests/cli/test_compile_notice.py
# turns it back on where it is the subject.
os.environ["CONTACTHMM_COMPILE_NOTICE"] = "0"
