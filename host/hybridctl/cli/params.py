"""Parameter types for the command line: numbers that must be finite and in range.

click's FloatRange lets NaN through (every comparison with NaN is false) and accepts inf
where no bound is given; these refuse both, naming the option, the value and the range.
"""

from __future__ import annotations

import math

import click

from ..checks import MAX_RATE_HZ, MIN_RATE_HZ


class Finite(click.ParamType):
    """A finite float within min..max (both included)."""

    name = "float"

    def __init__(self, min: float, max: float, unit: str = "") -> None:
        self.min, self.max, self.unit = min, max, unit

    def convert(self, value, param, ctx):
        if isinstance(value, float) and math.isfinite(value) and self.min <= value <= self.max:
            return value
        try:
            v = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        u = f" {self.unit}" if self.unit else ""
        if not math.isfinite(v) or not self.min <= v <= self.max:
            self.fail(f"{value}{u} is outside {self.min:g}..{self.max:g}{u}", param, ctx)
        return v

    def get_metavar(self, param, ctx=None) -> str:  # click 8.2 passes ctx
        return f"{self.min:g}..{self.max:g}"


SPEED = Finite(0.05, 10.0)  # a speed factor: as taught x 0.05 .. x 10 (checked again against the demo's length)
RATE = Finite(MIN_RATE_HZ, MAX_RATE_HZ, "Hz")  # an execution rate (checks.py)
SEED_RATE = Finite(1.0, 1000.0, "Hz")  # a seed recording's sample rate
