"""Reading a YAML config that may be hostile: bounded in size, depth, aliases and values.

:func:`read_config_text` reads only a regular file of at most :data:`MAX_BYTES`, opened
without blocking (a FIFO or a device is refused, never waited on), and requires UTF-8.
:func:`load_yaml` parses with :class:`BoundedLoader`, PyYAML's safe loader with limits:
nesting depth, alias count and the size of the document with every alias expanded
(a "billion laughs" bomb is refused before anything walks it), number of digits in an
integer, and no duplicate keys in a mapping (both lines named); YAML 1.1's base-60 and
leading-zero octal numbers (``1:30`` is 90, ``010`` is 8) are refused, not misread. Every
refusal is a :class:`YamlRefused` whose message names the line; nothing here raises
anything else.
"""

from __future__ import annotations

import codecs
import os
import stat
from typing import Any

import yaml

__all__ = ["MAX_BYTES", "MAX_DEPTH", "MAX_ALIASES", "MAX_NODES", "MAX_DIGITS",
           "YamlRefused", "BoundedLoader", "read_config_text", "load_yaml", "show"]

MAX_BYTES = 1 << 20  # a config file, 1 MiB (the bundled ones are ~4 kB)
MAX_DEPTH = 16  # nested collections (a config has 2 levels, a list value 3)
MAX_ALIASES = 100  # *alias references in one document
MAX_NODES = 5_000  # values in one document, every alias expanded (a config has ~100)
MAX_DIGITS = 30  # digits of one integer


class YamlRefused(ValueError):
    """A config text was refused; the message says where and why (no file name)."""


def show(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters, safe for any loaded value (huge
    integers, deep or shared structures)."""
    if isinstance(value, int) and not isinstance(value, bool) and \
            value.bit_length() > 3 * MAX_DIGITS * 4:
        return f"an integer of about {int(value.bit_length() * 0.30103)} digits"
    if isinstance(value, (list, tuple, dict)):
        return f"a {'mapping' if isinstance(value, dict) else 'list'} of {len(value)} item(s)"
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 5] + "…" + text[-4:]


_BOMS = ((codecs.BOM_UTF32_LE, "UTF-32"), (codecs.BOM_UTF32_BE, "UTF-32"),
         (codecs.BOM_UTF16_LE, "UTF-16"), (codecs.BOM_UTF16_BE, "UTF-16"))


def read_config_text(path: str | os.PathLike) -> str:
    """The text of the config file ``path``: a regular file, at most MAX_BYTES, UTF-8.

    Raises OSError (cannot open) or :class:`YamlRefused` (what it is and what is allowed).
    """
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | os.O_NOCTTY)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = ("a directory" if stat.S_ISDIR(st.st_mode) else
                    "a FIFO" if stat.S_ISFIFO(st.st_mode) else
                    "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else
                    "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
            raise YamlRefused(f"is {kind}; a config is a regular YAML file")
        if st.st_size > MAX_BYTES:
            raise YamlRefused(f"is {st.st_size} bytes; a config is at most {MAX_BYTES} "
                              f"bytes (1 MiB)")
        data = bytearray()
        while len(data) <= MAX_BYTES:
            part = os.read(fd, MAX_BYTES + 1 - len(data))
            if not part:
                break
            data += part
        if len(data) > MAX_BYTES:
            raise YamlRefused(f"is longer than {MAX_BYTES} bytes; a config is at most "
                              f"1 MiB")
    finally:
        os.close(fd)
    return decode_utf8(bytes(data))


def decode_utf8(data: bytes) -> str:
    """``data`` as UTF-8 text (a UTF-8 byte-order mark is allowed), or YamlRefused."""
    for bom, name in _BOMS:
        if data.startswith(bom):
            raise YamlRefused(f"is {name} text; a config must be UTF-8 (save it as UTF-8)")
    if data.startswith(codecs.BOM_UTF8):
        data = data[len(codecs.BOM_UTF8):]
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise YamlRefused(f"line {line}: byte {data[exc.start]:#04x} is not UTF-8; a "
                          f"config must be UTF-8 text (Latin-1 or another encoding? save "
                          f"it as UTF-8)") from None


class BoundedLoader(yaml.SafeLoader):
    """PyYAML's SafeLoader with the limits of this module (see the module docstring)."""

    def __init__(self, stream: str):
        super().__init__(stream)
        self._depth = 0
        self._aliases = 0
        self._nodes = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        mark = self.peek_event().start_mark
        if self.check_event(yaml.AliasEvent):
            self._aliases += 1
            if self._aliases > MAX_ALIASES:
                raise YamlRefused(f"line {mark.line + 1}: more than {MAX_ALIASES} aliases "
                                  f"(*name); a config needs few or none")
        else:
            self._nodes += 1
            if self._nodes > MAX_NODES:
                raise YamlRefused(f"line {mark.line + 1}: more than {MAX_NODES} values; a "
                                  f"config has about a hundred")
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise YamlRefused(f"line {mark.line + 1}: nested deeper than {MAX_DEPTH} "
                                  f"levels; a config is sections of keys")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def compose_mapping_node(self, anchor: Any) -> Any:
        node = super().compose_mapping_node(anchor)
        first: dict[tuple, int] = {}
        for key, _ in node.value:
            if isinstance(key, yaml.ScalarNode):
                line = key.start_mark.line + 1
                seen = first.setdefault((key.tag, key.value), line)
                if seen != line:
                    raise YamlRefused(f"line {line}: duplicate key {show(key.value)} (first "
                                      f"at line {seen}); each key may appear once")
        return node

    def compose_document(self) -> Any:
        node = super().compose_document()
        if node is not None:
            _expanded_size(node, {}, set(), 0)
        return node

    def construct_yaml_int(self, node: Any) -> Any:
        digits = sum(ch.isalnum() for ch in str(node.value))
        if digits > MAX_DIGITS:
            raise YamlRefused(f"line {node.start_mark.line + 1}: an integer of {digits} "
                              f"digits; numbers in a config have at most {MAX_DIGITS}")
        value = super().construct_yaml_int(node)
        _refuse_surprising_number(node, value)
        return value

    def construct_yaml_float(self, node: Any) -> Any:
        value = super().construct_yaml_float(node)
        _refuse_surprising_number(node, value)
        return value


BoundedLoader.add_constructor("tag:yaml.org,2002:int", BoundedLoader.construct_yaml_int)
BoundedLoader.add_constructor("tag:yaml.org,2002:float", BoundedLoader.construct_yaml_float)


def _refuse_surprising_number(node: Any, value: Any) -> None:
    """YamlRefused for the YAML 1.1 numbers nobody means in a config: base 60 (``1:30`` is
    90) and octal by a leading zero (``010`` is 8); 0o10, 0x10 and 1_000 stay numbers."""
    text = str(node.value).replace("_", "").lstrip("+-")
    where = f"line {node.start_mark.line + 1}: {node.value}"
    if ":" in text:
        raise YamlRefused(f"{where} is a base-60 number in YAML 1.1 (= {value}); write "
                          f"{value} for that number, or quote it to mean text")
    decimal = str(node.value).replace("_", "")
    if isinstance(value, int) and text[:1] == "0" and text[1:].isdigit() and \
            int(decimal, 10) != value:
        raise YamlRefused(f"{where} is an octal number in YAML 1.1 (= {value}, not "
                          f"{int(decimal, 10)}); write the number without the leading zero, "
                          f"or quote it to mean text")


def _expanded_size(node: Any, memo: dict[int, int], open_: set[int], total: int) -> int:
    """Values in ``node`` with every alias expanded (shared nodes counted each time they
    are reached); YamlRefused past MAX_NODES or for an alias inside its own anchor.
    ``memo`` holds the size of each node done, ``open_`` the nodes being walked."""
    key = id(node)
    if key in open_:
        raise YamlRefused(f"line {node.start_mark.line + 1}: an alias inside its own "
                          f"anchor (a recursive structure); a config is a tree")
    if key in memo:
        size = memo[key]
    else:
        open_.add(key)
        size = 1
        children = node.value if isinstance(node, (yaml.SequenceNode, yaml.MappingNode)) \
            else ()
        for child in children:
            for sub in (child if isinstance(child, tuple) else (child,)):
                size += _expanded_size(sub, memo, open_, total + size)
        open_.discard(key)
        memo[key] = size
    if total + size > MAX_NODES:
        raise YamlRefused(f"line {node.start_mark.line + 1}: the document expands to more "
                          f"than {MAX_NODES} values through its aliases (an alias bomb?)")
    return size


def load_yaml(text: str) -> Any:
    """Parse ``text`` (one YAML document) within the limits; YamlRefused otherwise (the
    message of a syntax error included)."""
    loader = None
    try:
        loader = BoundedLoader(text)  # its reader refuses control characters at once
        return loader.get_single_data()
    except YamlRefused:
        raise
    except yaml.YAMLError as exc:
        raise YamlRefused(f"not valid YAML: {exc}") from None
    except (ValueError, TypeError, RecursionError, MemoryError) as exc:
        raise YamlRefused(f"cannot be read as YAML: {type(exc).__name__}: "
                          f"{show(str(exc), 200)}") from None
    finally:
        if loader is not None:
            loader.dispose()
