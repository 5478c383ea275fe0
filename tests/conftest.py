"""Test-wide settings.

Under CI (``CI`` set, as ``.ci/run`` is run) hypothesis is derandomised, so a run is
reproducible; locally it keeps exploring new examples every run, and what it finds is
kept as an explicit regression test.
"""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("dev", print_blob=True)
settings.load_profile("ci" if os.environ.get("CI") else "dev")
