"""The one skip rule for cases that need the AVR toolchain and simavr.

``scripts/setup.sh --test`` installs them (CI runs with them); a machine without them skips
exactly these cases, and the reason names what is missing and how to install it.
"""

from __future__ import annotations

import pytest

from hil.simavr import tools_missing

_MISSING = tools_missing()
REASON = (f"needs {', '.join(_MISSING)} (apt-get install gcc-avr avr-libc simavr "
          "libsimavr-dev libelf-dev, or scripts/setup.sh --test)")

#: mark a test (or a module, in ``pytestmark``) that runs the firmware in simavr
needs_simavr = pytest.mark.skipif(bool(_MISSING), reason=REASON)
