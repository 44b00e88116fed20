"""Measured limits of the implementation that tests record as strict xfails."""

import pytest

stroke_end_stall = pytest.mark.xfail(
    strict=True, raises=AssertionError,
    reason="Known limit of the prediction model (prediction.py): "
    "where the piston stalls at an end stop with the valve open, the nearly empty "
    "chamber equalises with the supply through the orifice's laminar region at "
    "about 3000 1/s, beyond RK4's stability at 6 substeps (12 still diverge, 100 "
    "do not), so rollouts into the stop diverge and the solve falls back.")
"""Rollouts and solves that drive the piston into an end stop."""
