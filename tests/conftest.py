"""Shared test settings."""

from __future__ import annotations

import os

from hypothesis import settings

# CI machines are shared and noisy: no per-example deadline; a fixed number of examples.
settings.register_profile("ci", deadline=None, max_examples=200, print_blob=True)
settings.register_profile("dev", deadline=None, max_examples=50)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
