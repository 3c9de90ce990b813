"""Recordings the daemon lists, and their plots (``stewartd plot FILE --out DIR``).

The plots of ``run.csv.gz`` live in ``run.plots/`` beside it (:func:`plot_dir`): PNGs made by
``stewartd plot``. The console reads only files of recordings the daemon lists, and only PNGs
directly inside their plot directory. Making plots runs ``stewartd plot`` as a child at the
lowest CPU priority, so it never competes with the loop or the companion.
"""

from __future__ import annotations

import asyncio
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

PLOT_TIMEOUT_S = 300.0
RECORDING_SUFFIXES = (".gz", ".csv")


def plot_dir(file: Path) -> Path:
    """``DIR/run.csv.gz`` → ``DIR/run.plots``."""
    name = file.name
    for suffix in RECORDING_SUFFIXES:
        name = name.removesuffix(suffix)
    return file.with_name(name + ".plots")


def describe(result: Any) -> list[dict[str, Any]]:
    """The daemon's ``record list`` result as ``[{file, rows, active, plots: [png names]}]``.

    ``result`` is ``{"recording": {file, rows, ...} | None, "done": [{file, rows, lost}]}``;
    the recording in progress comes first.
    """
    if not isinstance(result, dict):
        return []
    current = result.get("recording")
    items = [{**current, "active": True}] if isinstance(current, dict) else []
    items += [{**d, "active": False} for d in result.get("done") or [] if isinstance(d, dict)]
    described = []
    for entry in items:
        if isinstance(entry.get("file"), str):
            entry["plots"] = [] if entry["active"] else plots(Path(entry["file"]))
            described.append(entry)
    return described


def plots(file: Path) -> list[str]:
    """Names of the PNGs made for ``file`` (empty if none yet)."""
    directory = plot_dir(file)
    if not directory.is_dir():
        return []
    return sorted(p.name for p in directory.iterdir() if p.suffix == ".png" and p.is_file())


def plot_file(file: Path, name: str) -> Path | None:
    """The PNG ``name`` of ``file``'s plots, or None (never a path outside the plot dir)."""
    return plot_dir(file) / name if name in plots(file) else None


async def make_plots(command: Sequence[str], file: Path) -> dict[str, Any]:
    """Run ``command FILE --out DIR`` niced; ``{ok, plots, output}``."""
    process = await asyncio.create_subprocess_exec(
        *command,
        str(file),
        "--out",
        str(plot_dir(file)),
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.STDOUT,
        preexec_fn=_lowest_priority,
    )
    try:
        async with asyncio.timeout(PLOT_TIMEOUT_S):  # not wait_for: see link.request
            output, _ = await process.communicate()
    except TimeoutError:
        process.kill()
        await process.wait()
        return {"ok": False, "plots": [], "output": f"plotting took over {PLOT_TIMEOUT_S:g} s"}
    text = output.decode(errors="replace")[-4000:]
    return {"ok": process.returncode == 0, "plots": plots(file), "output": text}


def _lowest_priority() -> None:
    os.nice(19)
