"""Suite-wide settings.

Hypothesis' default 200 ms per-example deadline measures the machine, not the code: on a loaded
2-core CI runner it turns correct tests into Flaky failures. Timing belongs in bench/.
"""

from hypothesis import settings

settings.register_profile("auvhil", deadline=None)
settings.load_profile("auvhil")
