"""Hypothesis profiles for the robustness suite: no deadline, derandomised so that CI runs the same cases."""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

settings.register_profile(
    "windscope",
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    print_blob=True,
)
# HYPOTHESIS_PROFILE=<another registered profile> overrides it, e.g. for a randomised local hunt.
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "windscope"))
