"""Hard cases for the DDR solver: the fast versions of scripts/hard_cases.py.

Each case asserts, after every step, finite positions and velocities, every particle inside the
domain, and KE(t) <= KE(0) + released potential energy + U(0) (the seeding's pressure energy;
the definition is in the script's docstring), and at the end its expected outcome. Cases that
hit a documented limitation of the method are strict xfails carrying the reason.
"""

from __future__ import annotations

import copy
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

_PATH = Path(__file__).resolve().parents[1] / "scripts" / "hard_cases.py"
_spec = importlib.util.spec_from_file_location("hard_cases", _PATH)
hc = importlib.util.module_from_spec(_spec)
sys.modules["hard_cases"] = hc  # dataclasses look their module up
_spec.loader.exec_module(hc)

CASES = hc.cases(fast=True)


def _param(case):
    marks = [pytest.mark.xfail(strict=True, reason=case.known)] if case.known else []
    return pytest.param(case, id=case.name.replace(" ", "-"), marks=marks)


@pytest.mark.parametrize("case", [_param(c) for c in CASES])
def test_hard_case(case):
    row = hc.evaluate(case)
    assert row["steps"] == case.scene["simulation"]["steps"], row["outcome"]
    assert row["energy_excess"] <= 0.0, row
    assert row["ok"], f"{case.name}: expected {case.expect}; got {row['outcome']}"


def test_energy_check_can_fail():
    """The per-step checks are live: a scene that explodes is caught at the step it happens."""
    case = copy.deepcopy(hc.dt_scaled(4, True, scale_stiffness=False))
    run = hc.run_case(case)
    assert run.failed.startswith("step 1: kinetic energy")
    assert hc.pressure_energy(
        np.array([[0.0, 0.0], [0.5, 0.0]]),
        np.zeros(2, int),
        np.array([3.0]),
        np.array([1.0]),
        1.0,
        2.5,
        1.0,
    ) == pytest.approx(2 * (0.25 * (0.25 - 3.0) ** 2 + 2.5 / 6 * 0.125**2))
