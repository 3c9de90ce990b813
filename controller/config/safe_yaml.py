"""Reading a rig file's bytes and YAML with hard bounds: nothing a file holds can hang or crash us.

A rig file is refused (:class:`UnsafeFileError`, one line naming the file and what is wrong)
before any of it is interpreted when it is not a regular file (a FIFO would block forever,
a device could stream without end), is larger than :data:`MAX_BYTES`, or is not UTF-8. Its
YAML is refused when it nests deeper than :data:`MAX_DEPTH` (PyYAML's composer recurses) or
when aliases would expand it beyond :data:`MAX_EXPANDED_NODES` nodes (a "billion laughs"
file is a few hundred bytes that expand to gigabytes once anything walks or prints them).
Duplicate keys are refused, and YAML 1.2 floats (``1e6``) are read as floats.

libyaml scans and parses where PyYAML has it (a rig file in ~1 ms of CPU, not ~9: every load,
each daemon start and each test's); the composer with its limits, the constructors and the
resolvers stay PyYAML's. A text that fails that way is read again all in Python, whose result
or error (wording, line, column) is the one returned: libyaml never decides a refusal.

Not real-time; used only by :mod:`controller.config.load`.
"""

from __future__ import annotations

import errno
import os
import re
import stat
from pathlib import Path
from typing import Any

import yaml
from yaml.constructor import SafeConstructor
from yaml.resolver import Resolver

__all__ = [
    "MAX_BYTES",
    "MAX_DEPTH",
    "MAX_EXPANDED_NODES",
    "UnsafeFileError",
    "parse_yaml",
    "read_text",
]

MAX_BYTES = 1 << 20  # a commented rig file is ~5 KB; 1 MB leaves room for tables
MAX_DEPTH = 64  # a rig file nests 5 levels; the composer recurses once per level
MAX_EXPANDED_NODES = 100_000  # counting each alias as the whole node it repeats


class UnsafeFileError(ValueError):
    """The file cannot be read as a rig file; ``str()`` is the whole explanation."""


def read_text(path: str | Path) -> str:
    """The file's text, refusing anything but a regular UTF-8 file of at most MAX_BYTES.

    Opened with O_NONBLOCK so that a FIFO does not block the open; the type is checked on
    the open descriptor (no race between a check and the open).
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | os.O_NOCTTY)
    except OSError as exc:
        raise UnsafeFileError(f"cannot read: {exc.strerror or exc}") from exc
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise UnsafeFileError(f"not a regular file ({_kind(info.st_mode)}); give a rig file")
        if info.st_size > MAX_BYTES:
            raise UnsafeFileError(f"{info.st_size} bytes; a rig file may have at most {MAX_BYTES}")
        data = _read_at_most(fd, MAX_BYTES + 1)
    except OSError as exc:
        raise UnsafeFileError(f"cannot read: {exc.strerror or exc}") from exc
    finally:
        os.close(fd)
    if len(data) > MAX_BYTES:
        raise UnsafeFileError(f"more than {MAX_BYTES} bytes; a rig file may have at most that")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise UnsafeFileError(
            f"not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}, line {line}); "
            "save the rig file as UTF-8"
        ) from None


def _read_at_most(fd: int, limit: int) -> bytes:
    chunks, total = [], 0
    while total < limit:
        try:
            chunk = os.read(fd, min(65536, limit - total))
        except BlockingIOError:
            raise OSError(errno.EAGAIN, "the file would block") from None
        if not chunk:
            break
        chunks.append(chunk)
        total += len(chunk)
    return b"".join(chunks)


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISDIR, "a directory"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "not a regular file"


class _Bounds:
    """The composer's limits (a mixin before PyYAML's Composer): a nesting limit and an alias
    expansion budget."""

    _depth: int
    _sizes: dict[int, int]

    def compose_node(self, parent: Any, index: Any) -> Any:
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                mark = self.peek_event().start_mark
                raise yaml.composer.ComposerError(
                    None, None, f"nested deeper than {MAX_DEPTH} levels", mark
                )
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def compose_document(self) -> Any:
        node = super().compose_document()
        if node is not None and self._expanded(node) > MAX_EXPANDED_NODES:
            raise yaml.composer.ComposerError(
                None,
                None,
                f"aliases expand to more than {MAX_EXPANDED_NODES} values (an alias bomb?)",
                node.start_mark,
            )
        return node

    def _expanded(self, node: yaml.Node) -> int:
        """Nodes in the tree with every alias expanded, memoised per node (iterative).

        A recursive alias (a node that contains itself) counts as unbounded.
        """
        sizes, open_ids, stack = self._sizes, set(), [(node, False)]
        while stack:
            current, children_done = stack.pop()
            key = id(current)
            if key in sizes:
                continue
            kids = _children(current)
            if children_done or not kids:
                total = 1 + sum(sizes[id(k)] for k in kids)
                sizes[key] = min(MAX_EXPANDED_NODES + 1, total)
                open_ids.discard(key)
                continue
            if any(id(k) in open_ids for k in kids):
                return MAX_EXPANDED_NODES + 1
            open_ids.add(key)
            stack.append((current, True))
            stack.extend((k, False) for k in kids if id(k) not in sizes)
        return sizes[id(node)]


class _BoundedLoader(_Bounds, yaml.SafeLoader):
    """SafeLoader with a nesting limit, an alias expansion budget and no duplicate keys: all
    Python, the reference whose errors (line, column, wording) the user sees."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0
        self._sizes = {}


try:  # libyaml's scanner and parser (in PyYAML's wheels)
    from yaml._yaml import CParser as _CParser
except ImportError:  # a PyYAML built without libyaml: all in Python
    _CParser = None

if _CParser is not None:

    class _FastLoader(_Bounds, yaml.composer.Composer, _CParser, SafeConstructor, Resolver):
        """:class:`_BoundedLoader` on libyaml's events: the same composer (limits), constructors
        and resolvers, the scanning and parsing in C (a rig file: ~1 ms instead of ~9)."""

        def __init__(self, stream: str) -> None:
            _CParser.__init__(self, stream)
            yaml.composer.Composer.__init__(self)
            SafeConstructor.__init__(self)
            Resolver.__init__(self)
            self._depth = 0
            self._sizes = {}


def _children(node: yaml.Node) -> list[yaml.Node]:
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    if isinstance(node, yaml.MappingNode):
        return [n for pair in node.value for n in pair]
    return []


def _construct_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode) -> dict:
    seen: dict[Any, int] = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node)
        try:
            first = seen.get(key)
        except TypeError:  # an unhashable key; construct_mapping explains it
            continue
        if first is not None:
            raise yaml.constructor.ConstructorError(
                None,
                None,
                f"duplicate key {_short(repr(key))} (first on line {first})",
                key_node.start_mark,
            )
        seen[key] = key_node.start_mark.line + 1
    return loader.construct_mapping(node)


def _construct_int(loader: yaml.SafeLoader, node: yaml.ScalarNode) -> int:
    """PyYAML's int, with Python's digit limit (4300) refused at the node's line."""
    try:
        return loader.construct_yaml_int(node)
    except ValueError:
        raise yaml.constructor.ConstructorError(
            None,
            None,
            f"an integer of {len(node.value)} characters is no rig value",
            node.start_mark,
        ) from None


def _short(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


_LOADERS = (_BoundedLoader,) if _CParser is None else (_FastLoader, _BoundedLoader)
for _loader in _LOADERS:
    _loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
    _loader.add_constructor("tag:yaml.org,2002:int", _construct_int)
    # YAML 1.2 floats: PyYAML (YAML 1.1) reads `1e6` or `2e-3` as strings, a trap for gains.
    _loader.add_implicit_resolver(
        "tag:yaml.org,2002:float",
        re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
        list("-+0123456789"),
    )


def parse_yaml(text: str) -> Any:
    """The YAML document in ``text``; raises ``yaml.YAMLError`` with a position on refusal.

    Errors a constructor raises outside PyYAML's own hierarchy (an integer over Python's
    4300-digit conversion limit, a recursion limit) come back as ``yaml.YAMLError`` too.
    """
    if _CParser is not None:
        try:
            return yaml.load(text, Loader=_FastLoader)
        except Exception:  # refused or not, the reference below decides, and words the error
            pass
    try:
        return yaml.load(text, Loader=_BoundedLoader)
    except yaml.YAMLError:
        raise
    except (ValueError, OverflowError, RecursionError, MemoryError, TypeError) as exc:
        raise yaml.YAMLError(f"{type(exc).__name__}: {_short(str(exc), 120)}") from None
