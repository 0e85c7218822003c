"""Byte-exact SPI models of the ADIS16470 IMU and the PNI RM3100 magnetometer.

Written from ``../shared/hardware/ADIS16470_RM3100_facts.md`` (ADIS16470 data sheet Rev. A,
RM3100 user manual r03) and deliberately not from the drivers, so that each catches the
other's mistakes. Both models match the ``SpiBus`` protocol structurally: one
``transfer(tx)`` call is one full-duplex transaction with chip select asserted for its whole
length, and returns ``len(tx)`` bytes.

The models do not generate time. The simulated world sets the physical inputs (chip axes,
frame ``s``), calls ``Adis16470Model.tick()`` at each data-ready instant, and schedules RM3100
DRDY edges from ``Rm3100Model.next_ready_ns()``. Command busy periods and RM3100 conversions
are measured on the injected ``clock_ns`` (default ``time.monotonic_ns``).

Where the document marks behaviour as unspecified, the choice made here is stated at the
place it is made ("unspecified:").
"""

from sinsd.hw.emulated.adis16470 import (
    ADIS_BUSY_NS,
    ADIS_DIAG_DATA_PATH_OVERRUN,
    ADIS_INTERNAL_RATE_HZ,
    Adis16470Model,
)
from sinsd.hw.emulated.faults import SPI_ERROR_ALWAYS, Adis16470Faults, Rm3100Faults
from sinsd.hw.emulated.rm3100 import (
    RM3100_TMRC_INTERVAL_NS,
    Rm3100Model,
    rm3100_axis_time_ns,
    rm3100_gain_lsb_per_uT,
)

__all__ = [
    "ADIS_BUSY_NS",
    "ADIS_DIAG_DATA_PATH_OVERRUN",
    "ADIS_INTERNAL_RATE_HZ",
    "RM3100_TMRC_INTERVAL_NS",
    "SPI_ERROR_ALWAYS",
    "Adis16470Faults",
    "Adis16470Model",
    "Rm3100Faults",
    "Rm3100Model",
    "rm3100_axis_time_ns",
    "rm3100_gain_lsb_per_uT",
]
