"""Frames, quaternion convention, units and physical constants shared by every layer.

Frames:
  s  a chip's own axes (drivers and ``nav.mounting`` only)
  b  body, FLU: x forward, y left, z up
  n  navigation: ``enu`` (default, REP-103), ``ned``, or ``initial`` (body frame
     at the end of the initial rest, as in the article)

Rotations are named by the frames they relate: ``C_nb`` maps body to nav,
``v_n = C_nb @ v_b``. Quaternions are Hamilton, scalar first ``[w, x, y, z]``,
published with ``w >= 0``. The accelerometer measures specific force ``f_b``,
about ``[0, 0, +g]`` level and still in FLU. SI units inside; timestamps are
integer nanoseconds on CLOCK_MONOTONIC.
"""

from typing import Final, Literal

G0_M_S2: Final = 9.80665
"""Standard gravity, m/s²; the unit of the ADIS16470's accelerometer scale."""

NS_PER_S: Final = 1_000_000_000

NavFrame = Literal["enu", "ned", "initial"]
NAV_FRAMES: Final[tuple[str, ...]] = ("enu", "ned", "initial")

DEG: Final = 0.017453292519943295
"""One degree in radians."""

DEFAULT_ENDPOINT: Final = "tcp/127.0.0.1:7447"
"""Where the daemon listens and its clients connect unless configured otherwise."""
