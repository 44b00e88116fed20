"""Measured limits of the implementation that tests record as strict xfails.

A strict xfail with raises=AssertionError passes only while its assertion fails; anything
else it needs (a run, a fixture, the case it is about) is set-up, checked by a passing test
or inside `set_up()`, so that a broken set-up fails the run instead of counting as the limit.
"""

import contextlib

import pytest

stroke_end_stall = pytest.mark.xfail(
    strict=True, raises=AssertionError,
    reason="Known limit of the prediction model (prediction.py): "
    "where the piston stalls at an end stop with the valve open, the nearly empty "
    "chamber equalises with the supply through the orifice's laminar region at "
    "about 3000 1/s, beyond RK4's stability at 6 substeps (12 still diverge, 100 "
    "do not), so rollouts into the stop diverge and the solve falls back.")
"""Rollouts and solves that drive the piston into an end stop."""


class SetUpFailed(Exception):
    """A known-limit test's set-up check failed: not the AssertionError its xfail expects."""


@contextlib.contextmanager
def set_up():
    """Wraps a known-limit test's set-up checks: an AssertionError in them is raised again as
    SetUpFailed, which the strict xfail does not accept, so the test fails."""
    try:
        yield
    except AssertionError as error:
        raise SetUpFailed(f"the set-up of a known-limit test failed: {error}") from error
