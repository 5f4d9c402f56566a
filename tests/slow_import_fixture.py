"""A service module whose import takes long (as torch's or MuJoCo's does): umi_core.run must stop cleanly in it."""

from __future__ import annotations

import sys
import time

from umi_core.service import Service

print("slow_import_fixture: importing", file=sys.stderr, flush=True)
time.sleep(60.0)


class Never(Service):
    """Never reached within a test: the import above is still sleeping when the stop arrives."""
