"""Hypothesis profiles: ``ci`` (the default) draws the same examples on every run, so that
the suite's verdict does not depend on the run; ``explore`` draws new random examples, ten
times as many (``HYPOTHESIS_PROFILE=explore python -m pytest -q``), to hunt for new ones."""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True)
settings.register_profile("explore", derandomize=False, max_examples=1000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
