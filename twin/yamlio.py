"""The one YAML reader of the twin: every file it reads (run, campaign, calibration, scene files)
goes through :func:`read_yaml`.

Limits, each refused with one line naming the file:

* only regular files (a device such as /dev/zero or a FIFO would block or never end), at most
  :data:`MAX_BYTES`;
* UTF-8 text;
* YAML syntax errors as ``line L, column C: problem``;
* nesting depth at most :data:`MAX_DEPTH`, and at most :data:`MAX_NODES` values once aliases are
  expanded (an alias bomb, the "billion laughs", is refused before it is built);
* a key given twice in one mapping (YAML would silently keep the last);
* a mapping at the top.

Numbers as a user writes them: ``1e-3``, ``1e1`` and ``-2E+5`` are floats (YAML 1.1, and so
PyYAML, reads an exponent without a dot as a string).
"""

from __future__ import annotations

import os
import re
import stat
from pathlib import Path

import yaml

from twin.validate import InputError, show

#: Largest file read (bytes): run, campaign, calibration and scene files are a few kB.
MAX_BYTES = 1_000_000
#: Deepest nesting of mappings and lists.
MAX_DEPTH = 32
#: Most values (scalars, lists, mappings) in a document, aliases expanded.
MAX_NODES = 200_000


class _Limit(Exception):
    pass


class _Loader(yaml.SafeLoader):
    """SafeLoader with depth, expanded-size and duplicate-key checks."""

    def __init__(self, stream):
        super().__init__(stream)
        self._depth = 0
        self._sizes: dict[int, int] = {}

    def compose_node(self, parent, index):
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise _Limit(f"nesting deeper than {MAX_DEPTH} levels")
            node = super().compose_node(parent, index)
        finally:
            self._depth -= 1
        if id(node) not in self._sizes:
            if isinstance(node, yaml.SequenceNode):
                size = 1 + sum(self._sizes.get(id(c), 1) for c in node.value)
            elif isinstance(node, yaml.MappingNode):
                size = 1 + sum(self._sizes.get(id(k), 1) + self._sizes.get(id(v), 1) for k, v in node.value)
            else:
                size = 1
            if size > MAX_NODES:
                raise _Limit(f"more than {MAX_NODES} values once its aliases are expanded")
            self._sizes[id(node)] = size
        return node

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen = {}
            for k, _ in node.value:
                if isinstance(k, yaml.ScalarNode):
                    key = (k.tag, k.value)
                    if key in seen:
                        raise _Limit(f"key {show(k.value, 40)} appears twice in one mapping (lines "
                                     f"{seen[key] + 1} and {k.start_mark.line + 1})")
                    seen[key] = k.start_mark.line
        return super().construct_mapping(node, deep=deep)


#: Floats with an exponent but no dot (1e1, 1e-320, -2E+5), which YAML 1.1 leaves as strings.
_Loader.add_implicit_resolver("tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+$"),
                              list("-+0123456789"))


def _one_line(s: str, n: int = 160) -> str:
    s = " ".join(str(s).split())
    return s if len(s) <= n else s[: n - 1] + "…"


def parse_yaml_text(text: str, where: str, error: type[Exception] = InputError):
    """The document parsed from ``text`` with the limits of the module (``where`` names it)."""
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader
    except _Limit as exc:
        raise error(f"{where}: not accepted: {exc}") from None
    except yaml.MarkedYAMLError as exc:
        m = exc.problem_mark
        at = f" at line {m.line + 1}, column {m.column + 1}" if m is not None else ""
        what = exc.problem or exc.context or "syntax error"
        raise error(f"{where}: not valid YAML{at}: {_one_line(what)}") from None
    except yaml.YAMLError as exc:
        raise error(f"{where}: not valid YAML: {_one_line(exc)}") from None
    except RecursionError:
        raise error(f"{where}: not accepted: nesting too deep") from None


def file_digest(path, what: str, error: type[Exception] = InputError) -> str:
    """sha256 (hex) of the bytes of a regular file; refusals name the file (one line)."""
    import hashlib

    path = Path(path)
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"{path}: cannot read {what}: not a regular file")
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    except OSError as exc:
        raise error(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    return h.hexdigest()


def read_text(path, what: str, error: type[Exception] = InputError, max_bytes: int = MAX_BYTES) -> str:
    """The UTF-8 text of a regular file of at most ``max_bytes``; refusals name the file."""
    path = Path(path)
    try:
        st = os.stat(path)
    except OSError as exc:
        raise error(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a directory" if stat.S_ISDIR(st.st_mode) else "not a regular file (a device, FIFO or socket)"
        raise error(f"{path}: cannot read {what}: {kind}")
    if st.st_size > max_bytes:
        raise error(f"{path}: cannot read {what}: {st.st_size} bytes, more than the {max_bytes} a {what} may have")
    try:
        with open(path, "rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as exc:
        raise error(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    if len(data) > max_bytes:
        raise error(f"{path}: cannot read {what}: more than the {max_bytes} bytes a {what} may have")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: cannot read {what}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset "
                    f"{exc.start})") from None


def read_yaml(path, what: str, error: type[Exception] = InputError, top_mapping: bool = True):
    """The parsed YAML document of ``path`` (a mapping unless ``top_mapping`` is false).

    Args:
        path: the file.
        what: what the file is, for the message ("calibration file", "run file", ...).
        error: the exception class to raise (an InputError subclass).

    Raises:
        error: see the module docstring; the message names the file.
    """
    doc = parse_yaml_text(read_text(path, what, error), str(path), error)
    if top_mapping and not isinstance(doc, dict):
        raise error(f"{path}: not a {what}: expected a mapping of fields at the top, got {show(doc)}")
    return doc
