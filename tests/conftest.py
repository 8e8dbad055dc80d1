"""Test-wide set-up: matplotlib without a screen, shared helpers importable."""

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
# the known-parameter models in tests/models/_arhmm_truth.py are shared by several folders
sys.path.insert(0, str(Path(__file__).parent / "models"))

# property-based tests draw the same examples on every run and machine (no flaky CI)
from hypothesis import settings  # noqa: E402

settings.register_profile("contacthmm", derandomize=True, database=None, deadline=None)
settings.load_profile("contacthmm")
