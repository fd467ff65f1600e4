"""How many examples the property tests explore: one budget per profile (tests/README.md).

``HYPOTHESIS_PROFILE`` picks the profile (``ci``, the default run; ``long``, ``make
test-long``; ``dev``; ``mutation``, ``make mutation``'s). A test that names its own budget,
because one example costs a simulated run, writes ``max_examples=examples(N)``: N in the
default run, ``LONG_FACTOR`` times N in the long one. Never derandomised, but for ``make
mutation``: each run draws new examples (a failure prints the blob that reproduces it,
``print_blob``).
"""

from __future__ import annotations

import os

from hypothesis import Phase, settings

PROFILE = os.environ.get("HYPOTHESIS_PROFILE", "ci")
LONG_FACTOR = 20  # make test-long: twenty times the default run's examples

# CI machines are shared and noisy: no per-example deadline; a fixed number of examples.
settings.register_profile("ci", deadline=None, max_examples=200, print_blob=True)
settings.register_profile("long", deadline=None, max_examples=200 * LONG_FACTOR, print_blob=True)
settings.register_profile("dev", deadline=None, max_examples=50)
# make mutation (tests/mutation/run_mutation.py): the ci budget on the same examples each time
# and no example database, so that a mutant's verdict does not change from one pass to the
# next; no shrinking (a mutant is killed by its first failing example: shrinking it took
# minutes of a pass)
settings.register_profile(
    "mutation",
    deadline=None,
    max_examples=200,
    derandomize=True,
    database=None,
    phases=(Phase.explicit, Phase.generate),
)


def examples(n: int) -> int:
    """A test's own budget ``n`` scaled to the profile (``LONG_FACTOR`` x in ``long``)."""
    return n * LONG_FACTOR if PROFILE == "long" else n
