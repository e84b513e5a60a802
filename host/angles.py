"""Angles on the circle."""

from __future__ import annotations

import math


def wrap_pi(angle):
    """The angle (a float or an array of them) in [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
