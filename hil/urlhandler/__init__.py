"""pyserial URL handlers of fourphase: ``hilsim://``.

pyserial finds a handler for ``PROTO://`` as the module ``PACKAGE.protocol_PROTO`` in
one of ``serial.protocol_handler_packages``; :func:`register` appends this package.
The gateway does that for every package named in the ``fourphase.url_handlers`` entry
point group, so it never imports :mod:`hil` itself.
"""

from __future__ import annotations

import serial


def register() -> None:
    """Make ``serial.serial_for_url("hilsim://...")`` work in this process."""
    if __name__ not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(__name__)
