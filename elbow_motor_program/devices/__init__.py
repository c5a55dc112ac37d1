"""Stimulation devices, ROS-free: the ScienceMode 4 bridge to a HASOMED P24/I24
(:mod:`.science_mode`: the safety checks of every command, pulses and keep-alive on the wire,
stops acknowledged, reconnection) and a device emulator on a pseudo-terminal that speaks the
same protocol (:mod:`.emulator`), for tests and dry runs.

May import: ``core`` (and the PyPI library ``science_mode_4`` with pyserial); never ROS.
"""

import logging


def _quiet_import_banner(record):
    """science_mode_4 logs its version at import on a console handler of its own: not ours to
    print (a node that does not drive a device may import this package's tables)."""
    return not (record.levelno <= logging.INFO and "library version" in record.getMessage())


logging.getLogger("science_mode_4").addFilter(_quiet_import_banner)
