"""Strict YAML: the one parser for every YAML file labrig reads (rig, calibration and sweep files).

``yaml.safe_load`` builds no objects but trusts the document's shape, and YAML 1.1 reads some
things no one writing a rig file means. This parser keeps safe_load's semantics (plain data: dict,
list, str, int, float, bool, None) and refuses, with one line naming the file, the line and the
key, what a hostile or unlucky file can do:

* a mapping key given twice at any depth (safe_load keeps the last value silently);
* aliases that expand the document beyond ``max_nodes`` nodes ("billion laughs": ten aliases of ten
  aliases ... are counted as they are composed, so such a tree fails at once, not after expanding),
  and an alias inside its own anchor (a recursive structure);
* nesting deeper than ``max_depth`` (PyYAML's composer recurses: ~300 levels end in RecursionError);
* an integer of more than ``max_digits`` digits (Python refuses to convert 4300 and more);
* explicit tags other than the core ones (``!!binary``, ``!!timestamp``, ``!!set``, ``!foo``).

Scalars resolve by the YAML 1.2 core schema, as people write numbers: ``1e-3`` and ``1.0e-3`` are
both floats (PyYAML's 1.1 resolver reads ``1e-3`` as a string); ``1:30`` is the string '1:30', not
the sexagesimal 90; ``yes``/``no``/``on``/``off`` are strings, not booleans; ``010`` is ten, not
octal eight; ``1_000`` is a string; dates stay strings.

Errors are :class:`labrig.errors.ConfigError` (a BadInput, a ValueError: exit 2). ``parse`` takes
the text and the source name only, so a reader that may not import labrig (``calibration/``) can be
handed it and catch ``ValueError``. :func:`dump` writes what ``parse`` reads back unchanged
(``yaml.safe_dump`` leaves a string such as ``1e3`` or ``0o17`` unquoted: a number to the core
schema).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml
from yaml.composer import Composer
from yaml.constructor import ConstructorError, SafeConstructor
from yaml.events import AliasEvent, MappingStartEvent, ScalarEvent, SequenceStartEvent
from yaml.nodes import MappingNode, ScalarNode, SequenceNode
from yaml.parser import Parser
from yaml.reader import Reader
from yaml.resolver import BaseResolver
from yaml.scanner import Scanner

from labrig.errors import ConfigError, clip

MAX_DEPTH = 32          # rig files nest 4 deep (sim.faults[0].channel), calibration files 5
MAX_NODES = 100_000     # every node of the document as read, aliases expanded (a rig file has ~300)
MAX_DIGITS = 32         # a 64-bit seed has 20
MAX_BYTES = 1 << 20     # a rig file is ~4 KiB; a calibration file with every raw point ~100 KiB

_TAG = "tag:yaml.org,2002:"
_CORE_TAGS = {_TAG + t for t in ("null", "bool", "int", "float", "str", "seq", "map")}

_INT = re.compile(r"^(?:[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+)$")
_FLOAT = re.compile(r"^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?"
                    r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$")
_BOOL = re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$")
_NULL = re.compile(r"^(?:~|null|Null|NULL|)$")


class _CoreResolver(BaseResolver):
    """YAML 1.2 core schema (https://yaml.org/spec/1.2.2/#103-core-schema).

    No merge keys, no dates.
    """


_CoreResolver.yaml_implicit_resolvers = {}
_CoreResolver.add_implicit_resolver(_TAG + "bool", _BOOL, list("tTfF"))
# int before float: "1" is an int.
_CoreResolver.add_implicit_resolver(_TAG + "int", _INT, list("-+0123456789"))
_CoreResolver.add_implicit_resolver(_TAG + "float", _FLOAT, list("-+0123456789."))
_CoreResolver.add_implicit_resolver(_TAG + "null", _NULL, ["~", "n", "N", ""])


class _Refused(Exception):
    """Raised inside the loader; turned into a ConfigError with the source name by :func:`parse`."""

    def __init__(self, key: str, problem: str) -> None:
        super().__init__(problem)
        self.key, self.problem = key, problem


def _line(node_or_event: Any) -> int:
    return node_or_event.start_mark.line + 1


class _StrictComposer(Composer):
    """PyYAML's composer with bounds on depth and expanded size, and no recursive aliases."""

    def __init__(self, max_depth: int, max_nodes: int) -> None:
        super().__init__()
        self._max_depth, self._max_nodes = max_depth, max_nodes
        self._depth = 0
        self._nodes = 0                     # nodes of the document with every alias expanded
        self._size: dict[int, int] = {}     # id(node) -> its expanded size (for aliases of it)
        self._open: set[str] = set()        # anchors whose node is still being composed

    def _count(self, n: int, where: Any) -> None:
        self._nodes += n
        if self._nodes > self._max_nodes:
            raise _Refused(f"line {_line(where)}", f"expands to more than {self._max_nodes} nodes "
                           "(aliases of aliases): not accepted")

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(AliasEvent):
            event = self.get_event()
            anchor = event.anchor
            if anchor in self._open:
                raise _Refused(f"line {_line(event)}",
                               f"alias *{_clip(anchor)} lies inside its own anchor "
                               "(a recursive structure): not accepted")
            if anchor not in self.anchors:
                raise _Refused(f"line {_line(event)}",
                               f"alias *{_clip(anchor)} is not defined above")
            node = self.anchors[anchor]
            self._count(self._size[id(node)], event)
            return node
        event = self.peek_event()
        self._depth += 1
        try:
            if self._depth > self._max_depth:
                raise _Refused(f"line {_line(event)}",
                               f"nests deeper than {self._max_depth} levels: not accepted")
            anchor = event.anchor
            if anchor is not None and anchor in self.anchors:
                raise _Refused(f"line {_line(event)}", f"anchor &{_clip(anchor)} is defined twice "
                               f"(first at line {_line(self.anchors[anchor])})")
            if anchor is not None:
                self._open.add(anchor)
            before = self._nodes
            self._count(1, event)
            self.descend_resolver(parent, index)
            if self.check_event(ScalarEvent):
                node = self.compose_scalar_node(anchor)
            elif self.check_event(SequenceStartEvent):
                node = self.compose_sequence_node(anchor)
            elif self.check_event(MappingStartEvent):
                node = self.compose_mapping_node(anchor)
            else:   # pragma: no cover - the parser yields nothing else here
                raise _Refused(f"line {_line(event)}", "is not a YAML node")
            self.ascend_resolver()
            self._size[id(node)] = self._nodes - before
            if anchor is not None:
                self._open.discard(anchor)
            return node
        finally:
            self._depth -= 1


class _StrictConstructor(SafeConstructor):
    """safe_load's constructor for the core tags only, with bounded integers."""

    def __init__(self, max_digits: int) -> None:
        super().__init__()
        self._max_digits = max_digits

    def construct_object(self, node: Any, deep: bool = False) -> Any:
        if node.tag not in _CORE_TAGS:
            raise _Refused(f"line {_line(node)}",
                           f"tag {_clip(node.tag)} is not accepted (plain data only)")
        return super().construct_object(node, deep)

    def construct_core_int(self, node: Any) -> int:
        text = self.construct_scalar(node)
        if not _INT.match(text):
            raise _Refused(f"line {_line(node)}", f"{_clip(text)!r} is not an integer")
        digits = len(text.lstrip("+-"))
        if digits > self._max_digits:
            raise _Refused(f"line {_line(node)}", f"an integer of {digits} digits is too long "
                           f"(at most {self._max_digits}): not accepted")
        if text.startswith(("0o", "0x")):
            return int(text[2:], 8 if text[1] == "o" else 16)
        return int(text, 10)

    def construct_core_float(self, node: Any) -> float:
        text = self.construct_scalar(node)
        if not _FLOAT.match(text) and not _INT.match(text):
            raise _Refused(f"line {_line(node)}", f"{_clip(text)!r} is not a number")
        if len(text) > 4 * self._max_digits:
            raise _Refused(f"line {_line(node)}", f"a number of {len(text)} characters is too long "
                           f"(at most {4 * self._max_digits}): not accepted")
        low = text.lower()
        if low.lstrip("+-") == ".inf":
            return float("-inf") if low.startswith("-") else float("inf")
        if low == ".nan":
            return float("nan")
        if _INT.match(text) and text.startswith(("0o", "0x")):
            return float(self.construct_core_int(node))
        return float(text)

    def construct_core_bool(self, node: Any) -> bool:
        text = self.construct_scalar(node)
        if not _BOOL.match(text):
            raise _Refused(f"line {_line(node)}", f"{_clip(text)!r} is not true or false")
        return text.lower() == "true"


_StrictConstructor.yaml_constructors = dict(SafeConstructor.yaml_constructors)
for _name in ("int", "float", "bool"):
    _StrictConstructor.add_constructor(_TAG + _name,
                                       getattr(_StrictConstructor, f"construct_core_{_name}"))


# libyaml's parser: much faster, and its scanner's look-ahead is C, so a hostile flow line of many
# opening brackets is cheap to refuse.
try:
    from yaml._yaml import CParser as _FastParser
except ImportError:     # pragma: no cover - PyYAML built without libyaml
    _FastParser = None


class _PyParser(Reader, Scanner, Parser):
    def __init__(self, text: str) -> None:
        Reader.__init__(self, text)
        Scanner.__init__(self)
        Parser.__init__(self)


def _make_loader(parser: type) -> type:
    """The loader class on ``parser`` (libyaml's or PyYAML's own). The composer's get_single_node
    must be ours, not CParser's (which composes in C): hence the order of the bases."""

    class _Loader(_StrictComposer, _StrictConstructor, _CoreResolver, parser):  # type: ignore[misc, valid-type]
        def __init__(self, text: str, max_depth: int, max_nodes: int, max_digits: int) -> None:
            parser.__init__(self, text)
            _StrictComposer.__init__(self, max_depth, max_nodes)
            _StrictConstructor.__init__(self, max_digits)
            _CoreResolver.__init__(self)

    return _Loader


_Loader = _make_loader(_FastParser if _FastParser is not None else _PyParser)


def _clip(text: Any, limit: int = 40) -> str:
    return clip(str(text), limit)


def _key_text(node: ScalarNode) -> str:
    return node.value if node.tag == _TAG + "str" else str(node.value)


def _check_keys(loader: Any, node: Any, path: str, seen: set[int]) -> None:
    """Refuse a mapping key given twice (at any depth, named by its dotted path) and non-scalar
    keys."""
    if id(node) in seen:
        return
    seen.add(id(node))
    if isinstance(node, SequenceNode):
        for i, child in enumerate(node.value):
            _check_keys(loader, child, f"{path}[{i}]", seen)
    elif isinstance(node, MappingNode):
        first: dict[Any, ScalarNode] = {}
        for key_node, value_node in node.value:
            if not isinstance(key_node, ScalarNode):
                raise _Refused(f"line {_line(key_node)}",
                               f"{path or 'the top level'} has a key that is a "
                               "list or a mapping: keys must be plain names")
            key = loader.construct_object(key_node)
            dotted = f"{path}.{_key_text(key_node)}" if path else _key_text(key_node)
            try:
                earlier = first.get(key)
            except TypeError:   # pragma: no cover - scalars are hashable
                earlier = None
            if earlier is not None:
                raise _Refused(dotted, f"is given twice (lines {_line(earlier)} and "
                               f"{_line(key_node)}): each key once")
            first[key] = key_node
            _check_keys(loader, value_node, dotted, seen)


def parse(text: str, src: str = "<string>", *, max_depth: int = MAX_DEPTH,
          max_nodes: int = MAX_NODES, max_digits: int = MAX_DIGITS) -> Any:
    """The plain data of one YAML document (None for an empty one), or ConfigError (one line)."""
    loader = _Loader(text, max_depth, max_nodes, max_digits)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_keys(loader, node, "", set())
        return loader.construct_document(node)
    except _Refused as exc:
        raise ConfigError(src, exc.key, exc.problem, show_value=False) from None
    except (yaml.YAMLError, ConstructorError) as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(src, where, f"is not valid YAML ({_clip(problem, 80)})",
                          show_value=False) from None
    except RecursionError:   # pragma: no cover - the depth bound comes first
        raise ConfigError(src, "", f"nests deeper than {max_depth} levels: not accepted",
                          show_value=False) from None
    finally:
        loader.dispose()


class _Dumper(yaml.SafeDumper):
    """safe_dump, with every string :func:`parse` would read as something else quoted."""


_RESOLVE = _CoreResolver()


def _represent_str(dumper: yaml.SafeDumper, data: str) -> Any:
    # PyYAML quotes what YAML 1.1 would misread ('yes', '1:30'); a string that only the core schema
    # reads as a number or a boolean ('1e3', '0o17', 'True') is quoted too, so it comes back a
    # string.
    plain = _RESOLVE.resolve(ScalarNode, data, (True, False))
    return dumper.represent_scalar(_TAG + "str", data, style="'" if plain != _TAG + "str" else None)


_Dumper.add_representer(str, _represent_str)


def dump(data: Any, stream: Any = None, **kw: Any) -> Any:
    """``yaml.safe_dump`` whose output :func:`parse` reads back as the same data (``kw``:
    safe_dump's)."""
    return yaml.dump(data, stream, Dumper=_Dumper, **kw)


def read_text(path: Path, src: str, *, max_bytes: int = MAX_BYTES) -> str:
    """A regular file's UTF-8 text, at most ``max_bytes`` long; ConfigError (one line) otherwise."""
    path = Path(path)
    try:
        if not path.is_file():
            raise ConfigError(src, "", "is not a regular file", show_value=False)
        with open(path, "rb") as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        error = f"{exc.__class__.__name__}: {_clip(exc.strerror, 60)}"
        raise ConfigError(src, "", f"cannot be read ({error})", show_value=False) from None
    if len(data) > max_bytes:
        raise ConfigError(src, "", f"is larger than {max_bytes // 1024} KiB: not accepted",
                          show_value=False)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(src, "", f"is not UTF-8 text (byte {exc.start})",
                          show_value=False) from None


def load(path: Path, src: str | None = None, **bounds: Any) -> Any:
    """``parse(read_text(path))``: the plain data of a YAML file; ConfigError (one line) on any
    problem."""
    src = str(path) if src is None else src
    return parse(read_text(path, src), src, **bounds)
