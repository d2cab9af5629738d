"""tools/identify_length_scale.py: the GP's shortest length scale is the one under which
the platform's recorded trials move the demonstration, near each object, as that object
moved; Options' default lower bound is that value (issue 34: unknowns identified from the
recordings, not chosen)."""

from __future__ import annotations

import importlib.util
import os

from hybridctl.transport.core import Options

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _tool():
    spec = importlib.util.spec_from_file_location(
        "identify_length_scale", os.path.join(ROOT, "tools", "identify_length_scale.py")
    )
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_default_lower_bound_is_the_minimum_of_the_recorded_trials_error(seed_dir):
    tool = _tool()
    lo = Options().length_scale_bounds[0]
    assert lo in tool.GRID
    step = tool.GRID[1] - tool.GRID[0]
    total = {ls: sum(tool.score(seed_dir, ls).values()) for ls in (lo - step, lo, lo + step, tool.GRID[0])}
    # a local minimum of the tool's curve, on its grid (the tool's --check sweeps all of it)
    assert total[lo] < total[lo - step] and total[lo] < total[lo + step], total
    # and the old bound (0.1 m) leaves several times the error near the objects
    assert total[tool.GRID[0]] > 3 * total[lo], total
