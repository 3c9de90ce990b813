"""The six ``fuzzy_mrac`` channels with their tick in C (kernel.c), the Python passes the reference.

:class:`CompiledChannels` is :class:`~controller.law.fuzzy_mrac.law.FuzzyMracChannels` whose
gains, states and θ live in one ctypes block of doubles (the lists become views of it, so
``theta``, ``ym_m``, ``feedback_scale``, ``reset`` and ``seeds`` read and write the same
numbers) and whose ``update`` copies r and y in, makes one foreign call and copies u out.
kernel.c repeats law.py's statements operand for operand and is built with
``-ffp-contract=off`` (:mod:`hal.native`): the outputs, θ and every state are bit-identical to
the Python passes' (tests/unit/test_fuzzy_mrac_kernel.py). Without a C compiler ``compiled``
is False and ``update`` is the Python one. ``stewartd bench timing`` times both in one run.
"""

from __future__ import annotations

import ctypes
import functools
import struct
from collections.abc import MutableSequence, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

from controller.law.fuzzy_mrac.law import FuzzyMracChannels
from hal import native
from hal.schema import N_CHANNELS

__all__ = ["SOURCE", "CompiledChannels", "load_library"]

SOURCE = Path(__file__).with_name("kernel.c")
CALL_SOURCE = Path(__file__).with_name("call.c")
_CHANNELS = range(N_CHANNELS)
_RENAMED = {"model_y": ("model", "y_m"), "model_v": ("model", "v_m_s"), "band": ("", "_band"),
            "drive": ("", "_drive"), "adapting": ("", "_adapting")}  # fmt: skip
"""Block fields whose list has another name in law.py (``model.``: the reference model's)."""


@functools.cache
def load_library(cc: str = "gcc") -> ctypes.CDLL | None:
    """kernel.c compiled on first use (:func:`hal.native.build`); None without a compiler."""
    lib = native.build(SOURCE, cc)
    if lib is None:
        return None
    lib.fmrac_update.restype = None  # no argtypes: two Python ints, converted allocation-free
    return lib


@functools.cache
def load_call(cc: str = "gcc") -> ModuleType | None:
    """call.c (the CPython call of the kernel) built on first use; None without gcc."""
    return native.build_module(CALL_SOURCE, "fmrac_call", cc)


def layout(lib: ctypes.CDLL) -> list[tuple[str, int, int]]:
    """(name, offset, length) of each field of the kernel's block, in doubles."""
    names = ctypes.string_at(ctypes.addressof(ctypes.c_char.in_dll(lib, "fmrac_names")))
    count = ctypes.c_int.in_dll(lib, "fmrac_fields").value
    lengths = (ctypes.c_int * count).in_dll(lib, "fmrac_counts")
    out, at = [], 0
    for name, n in zip(names.decode().split(), lengths, strict=True):
        out.append((name, at, n))
        at += n
    return out


def _doubles(out: object) -> memoryview | None:
    """``out`` as a flat memoryview of doubles, or None if it is not a buffer of them."""
    try:
        view = memoryview(out)  # type: ignore[arg-type]
    except TypeError:
        return None
    if view.format not in ("d", "<d", "=d") or not view.c_contiguous:
        return None
    return view.cast("B").cast("d")


class CompiledChannels(FuzzyMracChannels):
    """The adaptive law with kernel.c's tick (``compiled``), or law.py's without a compiler."""

    def __init__(self, *args: Any, cc: str = "gcc", **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        lib = load_library(cc)
        self.compiled = lib is not None
        if lib is not None:
            self._into_block(lib)

    def _scalars(self) -> dict[str, float]:
        d = self.model.d
        fv_ext, fv_ret = self.frame_speed_m_s
        return {
            "inv_t": self._inv_t, "c1": self.c1, "wn2": self.wn2,
            "two_zeta_wn": self.two_zeta_wn, "v_ext": self.v_ext, "v_ret_neg": -self.v_ret,
            "fv_ext": fv_ext, "fv_ret": fv_ret, "half_stroke": self.half_stroke, "p11": d.p11,
            "p12": d.p12, "p21": d.p21, "p22": d.p22, "g1": d.g1, "g2": d.g2,
            "sixth": 1.0 / N_CHANNELS, "frozen": float(self.frozen), "c2": self.c2,
            "known": self.known[0],
        }  # fmt: skip

    def _into_block(self, lib: ctypes.CDLL) -> None:
        """Copy every gain and state into one block and rebind the lists to views of it."""
        fields = layout(lib)
        block = (ctypes.c_double * sum(n for _, _, n in fields))()
        scalars = self._scalars()
        views: dict[int, Any] = {}  # id of a replaced list -> its view

        def view(at: int, n: int) -> Any:
            return (ctypes.c_double * n).from_buffer(block, 8 * at)

        for name, at, n in fields:
            if name in scalars:
                block[at] = scalars[name]
                continue
            if name in ("r_in", "y_in", "u_out"):
                setattr(self, f"_{name}", view(at, n))
                continue
            owner_name, attr = _RENAMED.get(name, ("", name))
            owner = getattr(self, owner_name) if owner_name else self
            old = getattr(owner, attr)
            if n == N_CHANNELS:
                new = view(at, n)
                new[:] = [float(x) for x in old]
            else:
                width = n // N_CHANNELS
                new = [view(at + k * width, width) for k in _CHANNELS]
                for row, values in zip(new, old, strict=True):
                    row[:] = [float(x) for x in values]
            views[id(old)] = new
            setattr(owner, attr, new)
        self._block = block
        theta_at, theta_n = next((at, n) for name, at, n in fields if name == "theta")
        self._theta_src = memoryview(view(theta_at, theta_n)).cast("B").cast("d")
        self._adapt_out: object = None  # the last target of adaptation_into, and its view
        self._adapt_dst: memoryview | None = None
        self._frozen = view(next(at for name, at, _ in fields if name == "frozen"), 1)
        self.known = view(next(at for name, at, _ in fields if name == "known"), 1)
        self.tracked_m = self.ym_m
        self._state_at_rest = tuple(views[id(s)] for s in self._state_at_rest)
        self._bind_passes()  # the Python passes, if called, see the same numbers
        self._call = lib.fmrac_update
        address = ctypes.addressof(block)
        self._low31, self._high = address & 0x7FFFFFFF, address >> 31
        call = load_call()
        if call is not None:  # r, y in, the call and u out in one CPython call (call.c)
            self._c_update = call.update
            self._c_consts = struct.pack(
                "4Q2q", ctypes.cast(lib.fmrac_update, ctypes.c_void_p).value,
                ctypes.addressof(self._r_in), ctypes.addressof(self._y_in),
                ctypes.addressof(self._u_out), self._low31, self._high,
            )  # fmt: skip
            self.update = self._update_call  # type: ignore[method-assign]
            self._c_known = call.known
            self._c_known_consts = struct.pack(
                "4Q", ctypes.addressof(self.known_r_m), ctypes.addressof(self.known_v_m_s),
                ctypes.addressof(self.known_a_m_s2), ctypes.addressof(self.known),
            )  # fmt: skip
            self.known_reference = self._known_call  # type: ignore[method-assign]

    def _known_call(
        self, r_m: Sequence[float], rdot_m_s: Sequence[float], rddot_m_s2: Sequence[float]
    ) -> None:
        """:meth:`known_reference` through call.c (the three copies and the flag in one
        CPython call). RT safe."""
        self._c_known(self._c_known_consts, r_m, rdot_m_s, rddot_m_s2)

    def _update_call(
        self, r_m: Sequence[float], y_m: Sequence[float], out_u_v: MutableSequence[float]
    ) -> None:
        """:meth:`update`'s compiled tick through call.c (no ctypes call). RT safe."""
        self._c_update(self._c_consts, r_m, y_m, out_u_v)

    def freeze(self, frozen: bool) -> None:
        """As :meth:`FuzzyMracChannels.freeze`; the kernel reads its copy. RT safe."""
        if frozen is not self.frozen:  # the loop calls it every tick; it seldom changes
            self.frozen = frozen
            if self.compiled:
                self._frozen[0] = 1.0 if frozen else 0.0

    def adaptation_into(self, out: MutableSequence[float], start: int) -> None:
        """As :meth:`FuzzyMracChannels.adaptation_into`: θ is contiguous in the block, so into
        a buffer of doubles (the loop's ``array('d')``) it is one copy (0.4 µs, not 17 µs by
        element). RT safe after the first call with a given ``out``."""
        if not self.compiled:
            super().adaptation_into(out, start)
            return
        if out is not self._adapt_out:
            self._adapt_out, self._adapt_dst = out, _doubles(out)
        if self._adapt_dst is None:
            super().adaptation_into(out, start)
            return
        self._adapt_dst[start : start + len(self._theta_src)] = self._theta_src

    def update(
        self, r_m: Sequence[float], y_m: Sequence[float], out_u_v: MutableSequence[float]
    ) -> None:
        """One tick of all six channels (kernel.c, or law.py's passes); writes u (V). RT safe."""
        if not self.compiled:
            super().update(r_m, y_m, out_u_v)
            return
        self._r_in[:] = r_m  # a slice copy allocates nothing; a loop's iterator would
        self._y_in[:] = y_m
        self._call(self._low31, self._high)
        u = self._u_out
        out_u_v[0], out_u_v[1], out_u_v[2] = u[0], u[1], u[2]
        out_u_v[3], out_u_v[4], out_u_v[5] = u[3], u[4], u[5]
