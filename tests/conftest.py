"""Settings for the whole suite.

Hypothesis runs without its per-example deadline: an example's wall time says how busy the
machine is, not whether the code is right, and the tests must not depend on the machine's speed.
"""

from hypothesis import settings

settings.register_profile("suite", deadline=None)
settings.load_profile("suite")
