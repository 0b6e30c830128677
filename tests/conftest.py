"""Suite-wide settings: hypothesis profiles.

Profiles (``HYPOTHESIS_PROFILE``, default ``ci`` when ``CI`` is set, else ``dev``):
- ``dev``: hypothesis' defaults, no per-example deadline (timing is the machine's, not ours);
- ``ci``: the same examples budget, no deadline and no too-slow health check (a shared CI
  machine is slow at random), and the failing example printed so it can be replayed. It is not
  derandomized: any example hypothesis may draw must pass.
- ``thorough``: 20x the examples, for a local hunt before changing a core routine.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

settings.register_profile("dev", deadline=None)
settings.register_profile(
    "ci", deadline=None, print_blob=True, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile(
    "thorough", deadline=None, max_examples=2000, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "dev"))
