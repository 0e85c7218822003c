"""The daemon: composition root, imported by the CLI only.

``factory`` brings the sensors up (spidev/gpiod or the simulated world), ``loop`` runs
them under asyncio into the pipeline and Zenoh, ``control`` holds the configuration
layers and what Zenoh may set, ``publish`` is the pipeline's Zenoh sink, ``simulate``
records a simulated world into a sensor CSV through the same bring-up and sampling.
"""

from __future__ import annotations

import asyncio
import faulthandler
import logging
from collections.abc import Mapping

from sinsd.config import ConfigError
from sinsd.daemon.loop import EXIT_CONFIG, EXIT_FAILURE, Daemon
from sinsd.hw.bus import HardwareError
from sinsd.transport.sdnotify import SdNotifier
from sinsd.transport.session import TransportError

__all__ = ["EXIT_CONFIG", "EXIT_FAILURE", "Daemon", "run"]

log = logging.getLogger("sinsd")


def run(
    config_path: str | None = None,
    *,
    sim: bool = False,
    scenario: str | None = None,
    duration_s: float | None = None,
    environ: Mapping[str, str] | None = None,
    inject: str | None = None,
) -> int:
    """Run the daemon; the process exit status (0 after SIGTERM/SIGINT or ``duration_s``).

    ``sim`` runs on the simulated world, ``scenario`` (default ``[sim] scenario``);
    ``inject`` is a fault-injection spec for it (default ``[sim] inject``).
    """
    faulthandler.enable()  # the watchdog's SIGABRT then prints every thread's stack
    notifier = SdNotifier(environ)
    daemon: Daemon | None = None
    try:
        daemon = Daemon(
            config_path, notifier, sim=sim, scenario=scenario, inject=inject, environ=environ
        )
        daemon.start()
        return asyncio.run(daemon.main(duration_s))
    except ConfigError as exc:
        log.error("configuration: %s", exc)
        notifier.status(f"configuration error: {exc}")
        return EXIT_CONFIG
    except (HardwareError, TransportError, ValueError) as exc:
        # ValueError: a rate or setting the chips cannot run.
        log.error("%s", exc)
        notifier.status(f"failed: {exc}")
        return EXIT_FAILURE
    finally:
        if daemon is not None:
            daemon.close()  # after a start-up failure; main() closed it otherwise
        notifier.close()
