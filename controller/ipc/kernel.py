"""publish.c built on first use: the telemetry row and the tick's statistics in C.

:meth:`controller.ipc.region.Shared.publish_tick` and
:meth:`controller.ipc.stats.Stats.record_tick` run it where gcc can build it
(:func:`hal.native.build_module`, into the private cache); their Python statements stay the
reference and the fallback. The C file has the region's layout as constants: each user
checks those it relies on against its own (:func:`fits`) and refuses a module that differs.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from pathlib import Path
from types import ModuleType

from hal import native

SOURCE = Path(__file__).with_name("publish.c")


@functools.cache
def load_kernel(cc: str = "gcc") -> ModuleType | None:
    """publish.c compiled and imported once; None without gcc."""
    return native.build_module(SOURCE, "publish_kernel", cc)


def fits(module: ModuleType | None, layout: Mapping[str, int]) -> ModuleType | None:
    """``module`` if each of its layout constants equals ``layout``'s, else None."""
    if module is None or any(getattr(module, k, None) != v for k, v in layout.items()):
        return None
    return module
