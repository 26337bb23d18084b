"""Reading the user's files (scenario and mapping YAML, pose tables) with one set of checks.

* ``read_user_file``: only a regular file (not a folder, device, FIFO or socket), at most
  ``max_bytes`` long (read with that limit, so a ``/proc`` file that reports size 0 cannot
  grow past it either); every problem is one error naming the file.
* ``YamlLoader``: PyYAML's ``SafeLoader`` with the YAML 1.2 float syntax. PyYAML follows
  YAML 1.1, whose floats need a dot *and* a signed exponent, so ``1e-2``, ``1.0e6``,
  ``1.5e3`` and ``2.e5`` would be strings there (and then "not a valid number").
* ``load_yaml``: both, decoding UTF-8 and reporting malformed YAML with its line and column.
"""

from __future__ import annotations

import difflib
import os
import re
import reprlib
import stat
from collections.abc import Sequence
from pathlib import Path

import yaml

#: Largest scenario or mapping file read (1 MB; the shipped ones are about 2 kB).
MAX_YAML_BYTES = 1_000_000

# YAML 1.2 core schema float (https://yaml.org/spec/1.2.2/#10214-floating-point), with the
# underscores YAML 1.1 allows between digits. Integers (no dot, no exponent) stay ints.
_FLOAT_12 = re.compile(r"""^[-+]?(?:
    [0-9][0-9_]*\.[0-9_]*(?:[eE][-+]?[0-9]+)?   # 1.  1.5  2.e5  1.0e6
  | \.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?          # .5  .5e3
  | [0-9][0-9_]*[eE][-+]?[0-9]+                 # 1e-2  1E6
  | \.(?:inf|Inf|INF)                           # .inf
  )$|^\.(?:nan|NaN|NAN)$""", re.VERBOSE)


class YamlLoader(yaml.SafeLoader):
    """``SafeLoader`` that reads every YAML 1.2 float as a float (``1.0e6``, ``2.e5``...)
    and refuses a key given twice in one mapping (YAML forbids it; PyYAML would keep the
    last value silently, so an edited field would quietly lose to a stale copy)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:  # type: ignore[override]
        seen: dict[object, yaml.Mark] = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # ``<<: *base`` may be overridden
                continue
            key = self.construct_object(key_node, deep=deep)  # type: ignore[no-untyped-call]
            try:
                first = seen.get(key)
            except TypeError:  # an unhashable key: SafeLoader reports it itself
                continue
            if first is not None:
                raise yaml.constructor.ConstructorError(
                    None, None, f"key {show_value(key)} given twice (first at line "
                    f"{first.line + 1}); expected each field once", key_node.start_mark)
            seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep=deep)


# YAML 1.2 core schema integer, decimal only (with YAML 1.1's underscores): YAML 1.1 also
# reads 0310 as octal 200, 3:20 as sexagesimal 200 and 0x_c8 as 200, which no engineer
# writing a gain means; those now stay strings, which the schemas refuse with a message.
_INT_12 = re.compile(r"^[-+]?[0-9][0-9_]*$")


def _construct_int(loader: yaml.SafeLoader, node: yaml.ScalarNode) -> int:
    return int(str(loader.construct_scalar(node)).replace("_", ""), 10)  # 0310 is 310


# Replace (not add to) the float and int resolvers: the first resolver that matches a
# scalar wins, and YAML 1.1's float pattern matches a subset of the 1.2 one.
_NUMBERS = ("tag:yaml.org,2002:float", "tag:yaml.org,2002:int")
YamlLoader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag not in _NUMBERS]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()}
YamlLoader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_12,
                                 list("-+0123456789."))
YamlLoader.add_implicit_resolver("tag:yaml.org,2002:int", _INT_12, list("-+0123456789"))
YamlLoader.add_constructor("tag:yaml.org,2002:int", _construct_int)


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxstring, _REPR.maxother = 3, 60, 60
_REPR.maxtuple = _REPR.maxlist = _REPR.maxdict = _REPR.maxset = 4


def show_value(value: object, limit: int = 60) -> str:
    """``repr(value)`` for a message, at most ``limit`` characters; nested and shared
    YAML structures (aliases) are cut short, never walked in full."""
    text = _REPR.repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def read_user_file(path: Path, what: str, max_bytes: int,
                   error: type[Exception] = ValueError) -> bytes:
    """The bytes of the regular file ``path``, at most ``max_bytes`` of them; else ``error``
    (called with one message naming the file and what was expected)."""
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    if not stat.S_ISREG(info.st_mode):
        raise error(f"{path}: is {_kind(info.st_mode)}; expected a {what} (a regular file)")
    if info.st_size > max_bytes:
        raise error(f"{path}: {info.st_size} bytes; expected a {what} of at most "
                    f"{max_bytes} bytes")
    try:
        with open(path, "rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as exc:
        raise error(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    if len(data) > max_bytes:
        raise error(f"{path}: more than {max_bytes} bytes; expected a {what} of at most "
                    f"{max_bytes} bytes")
    return data


def unknown_field(name: str, fields: Sequence[str]) -> str:
    """The expectation for an unknown field: the nearest known name first (a typo such as
    ``plate_thicknes_mm``), then all of them."""
    near = difflib.get_close_matches(name, list(fields), n=1, cutoff=0.75)
    hint = f"did you mean {near[0]!r}? " if near else ""
    return f"unknown field; {hint}expected one of: {', '.join(fields)}"


def load_yaml(path: Path, what: str, error: type[Exception] = ValueError,
              expected: str = "", max_bytes: int = MAX_YAML_BYTES) -> object:
    """Parsed YAML of the file ``path`` (``YamlLoader``); every problem is one ``error``
    naming the file: not readable, too large, not UTF-8, malformed (with line and column;
    ``expected`` is appended, e.g. "; expected a YAML mapping of scenario fields")."""
    data = read_user_file(path, what, max_bytes, error)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: byte {exc.start + 1} is not UTF-8 ({exc.reason}); expected a "
                    f"{what} in UTF-8 text") from None
    try:
        return yaml.load(text, Loader=YamlLoader)  # a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise error(f"{path}: {where}malformed YAML ({problem}){expected}") from None
    except RecursionError:
        raise error(f"{path}: malformed YAML (nested too deeply){expected}") from None


__all__ = ["MAX_YAML_BYTES", "YamlLoader", "load_yaml", "read_user_file", "show_value",
           "unknown_field"]
