"""Fault injection for the emulated chips: bus-level faults common to both, and each chip's own.

Fields may be changed at any time; counts are consumed as the faults fire.
"""

from __future__ import annotations

import errno
from dataclasses import dataclass
from typing import Final, Literal

DeadMode = Literal["zeros", "ones"]

SPI_ERROR_ALWAYS: Final = -1
"""Value of ``faults.spi_error`` that makes every transfer fail until it is reset to 0."""


@dataclass
class ChipFaults:
    """Bus-level faults common to both models; fields may be changed at any time."""

    spi_error: int = 0
    """Upcoming transfers that raise OSError(EIO) without touching the chip;
    SPI_ERROR_ALWAYS (-1) fails all of them until reset to 0."""
    dead: DeadMode | None = None
    """"zeros"/"ones": MISO stuck at 0x00/0xFF and MOSI ignored; the chip keeps sampling."""
    prod_id: int | None = None
    """Identity read back instead of the real one (ADIS PROD_ID word, RM3100 REVID byte)."""

    def _check_spi_error(self, chip: str) -> None:
        if self.spi_error == 0:
            return
        if self.spi_error > 0:
            self.spi_error -= 1
        elif self.spi_error != SPI_ERROR_ALWAYS:
            raise ValueError(
                f"{chip}: faults.spi_error must be >= 0 or SPI_ERROR_ALWAYS, got {self.spi_error!r}"
            )
        raise OSError(errno.EIO, f"{chip}: injected SPI transfer error")

    def _dead_fill(self, chip: str) -> int | None:
        if self.dead is None:
            return None
        if self.dead == "zeros":
            return 0x00
        if self.dead == "ones":
            return 0xFF
        raise ValueError(f"{chip}: faults.dead must be None, 'zeros' or 'ones', got {self.dead!r}")


@dataclass
class Adis16470Faults(ChipFaults):
    """ADIS16470 faults; counts are consumed as the faults fire."""

    corrupt_checksum: int = 0
    """Upcoming bursts whose checksum word is clocked out wrong."""
    stuck_counter: bool = False
    """DATA_CNTR stops incrementing (the outputs still update)."""
    counter_jump: int = 0
    """Samples DATA_CNTR skips at the next tick (it advances by 1 + N once)."""
    self_test_fail: bool = False
    """The GLOB_CMD self test sets DIAG_STAT bit 5 (sensor failure)."""
    flash_fail: bool = False
    """Flash update sets DIAG_STAT bit 2 and saves nothing; flash test sets bit 6."""
    diag_conditions: int = 0
    """DIAG_STAT bits held by a persisting condition: set again at every tick (e.g. overrun)."""


@dataclass
class Rm3100Faults(ChipFaults):
    """RM3100 faults."""

    bist_fail_axes: str = ""
    """Axes ("x", "y", "z", any combination) whose LR oscillator fails the built-in self test."""
