"""Markers of the suite (pyproject's ``-q`` stays the only default option)."""

from __future__ import annotations

import pytest


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        "soak: the short soak of tools/soak.py (the simulated daemon under injected "
        "faults, about 25 s); `pytest -m soak` runs it alone, `-m 'not soak'` leaves it out",
    )
