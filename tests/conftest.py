"""Test configuration: hypothesis draws the same examples on every run (CI must not flake)."""

from hypothesis import settings

settings.register_profile("mhe-qp", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("mhe-qp")
