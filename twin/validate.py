"""Validation of what a user writes: one-line errors that name the file, the field and what was
expected.

Two error classes carry every refusal:

* :class:`InputError` -- bad input (a run, campaign, calibration or scene file, a flag, an
  impossible start). The command line turns every InputError into one line on stderr and exit
  code 2. The per-file error classes (``RunFileError``, ``CalibrationError``...) subclass it.
* :class:`FieldError` -- one invalid field of a configuration, raised by the configuration
  classes' own checks (``__post_init__``) with the field's name; :func:`from_mapping` adds the
  file and the section and turns it into the file's InputError.

The checks (:func:`number`, :func:`vector`, :func:`boolean`, :func:`choice`, :func:`text`) refuse
non-finite numbers and values out of range, so that a configuration built from Python is held to
the same rules as one read from a file. Values are echoed cut to a readable length
(:func:`show`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import reprlib
import types
import typing
from typing import Any

_MISSING = object()

_REPR = reprlib.Repr()
_REPR.maxstring = 60
_REPR.maxother = 60
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 6
_REPR.maxlevel = 3

#: Echoed values are cut to this many characters.
SHOW_MAX = 80


def show(value: Any, limit: int = SHOW_MAX) -> str:
    """A readable, bounded representation of a value for an error message."""
    try:
        s = _REPR.repr(value)
    except Exception:  # noqa: BLE001 - a value whose repr fails is still named
        s = f"<{type(value).__name__}>"
    s = s.replace("\n", "\\n")
    return s if len(s) <= limit else s[: limit - 1] + "…"


class InputError(ValueError):
    """Bad input from a user: the message is one line naming the file (or flag), the field and
    what was expected."""


class FieldError(ValueError):
    """One invalid field of a configuration.

    Attributes:
        field: the field's dotted name relative to the configuration (``gain``, ``light.ambient``).
        expected: what was expected ("a positive number (1/s)").
        value: the value given (absent: the field is missing).
    """

    def __init__(self, field: str, expected: str, value: Any = _MISSING):
        self.field, self.expected, self.value = field, expected, value
        super().__init__(self.describe(field))

    def describe(self, field: str | None = None) -> str:
        return f"{field or self.field}: {self.detail}"

    @property
    def detail(self) -> str:
        """'expected ..., got ...' without the field name."""
        got = "" if self.value is _MISSING else f", got {show(self.value)}"
        if isinstance(self.value, bool) and "true or false" not in self.expected:
            got += " (YAML reads an unquoted yes / no / on / off as true / false: quote the word, e.g. 'off')"
        return f"expected {self.expected}{got}"


def located(error: type[Exception], source, field: str, message: str) -> Exception:
    """``error("<source>: field '<field>': <message>")``, the form every file error takes."""
    return error(f"{source}: field '{field}': {message}" if field else f"{source}: {message}")


def join(section: str, field: str) -> str:
    """'section.field' (or just one of them)."""
    return f"{section}.{field}" if section and field else (section or field)


# ---------------------------------------------------------------------------------- checks
def is_number(v) -> bool:
    """A real number that is not a bool (numpy scalars included)."""
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and type(v).__name__ != "bool_"


def number(value, field: str, *, lo=None, hi=None, lo_open: bool = False, hi_open: bool = False,
           integer: bool = False, unit: str = "") -> float | int:
    """A finite number (int with ``integer``) in [lo, hi] (open ends with lo_open / hi_open)."""
    kind = "an integer" if integer else "a number"
    if lo is not None and hi is not None:
        want = f"{kind} in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    elif lo is not None:
        want = f"{kind} {'>' if lo_open else '>='} {lo:g}"
    elif hi is not None:
        want = f"{kind} {'<' if hi_open else '<='} {hi:g}"
    else:
        want = f"a finite {kind[2:] if kind.startswith('a ') else kind[3:]}"
    if unit:
        want += f" ({unit})"
    if not is_number(value):
        raise FieldError(field, want, value)
    try:
        f = float(value)
    except (OverflowError, ValueError):
        raise FieldError(field, want, value) from None
    if not math.isfinite(f):
        raise FieldError(field, want if want.startswith("a finite") else "a finite " + want.split(" ", 1)[1], value)
    if integer and not f.is_integer():
        raise FieldError(field, want, value)
    if lo is not None and (f <= lo if lo_open else f < lo):
        raise FieldError(field, want, value)
    if hi is not None and (f >= hi if hi_open else f > hi):
        raise FieldError(field, want, value)
    return int(value) if integer else f


def optional_number(value, field: str, **kw):
    """None, or :func:`number`."""
    return None if value is None else number(value, field, **kw)


def boolean(value, field: str) -> bool:
    """true or false (a Python or numpy bool)."""
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return bool(value)
    raise FieldError(field, "true or false", value)


class Switch(str):
    """A field annotation: 'on' or 'off' (:func:`switch`)."""


def switch(value, field: str) -> str:
    """'on' or 'off'; YAML's unquoted on / off (read as true / false) mean the same."""
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return "on" if value else "off"
    return choice(value, field, ("off", "on"))


def vector(value, field: str, n: int, **kw) -> tuple:
    """A list of ``n`` numbers, each checked by :func:`number` with ``kw``."""
    if isinstance(value, (str, bytes, dict)) or not hasattr(value, "__len__") or len(value) != n:
        raise FieldError(field, f"a list of {n} numbers", value)
    return tuple(number(x, f"{field}[{i}]", **kw) for i, x in enumerate(value))


def choice(value, field: str, choices) -> Any:
    """One of ``choices``."""
    try:
        ok = value in choices
    except TypeError:
        ok = False
    if not ok or isinstance(value, bool) != any(isinstance(c, bool) for c in choices if c == value):
        raise FieldError(field, f"one of {', '.join(map(str, choices))}", value)
    return value


def text(value, field: str, *, max_len: int = 200, allow_empty: bool = True, forbid: str = "") -> str:
    """A string of at most ``max_len`` characters without control characters (nor ``forbid``)."""
    want = f"a {'' if allow_empty else 'non-empty '}string of at most {max_len} characters"
    if forbid:
        want += f" without {' or '.join(repr(c) for c in forbid)}"
    if not isinstance(value, str) or len(value) > max_len or (not allow_empty and not value):
        raise FieldError(field, want, value)
    if any(ord(c) < 32 and c not in "\t" for c in value) or "\x7f" in value or any(c in value for c in forbid):
        raise FieldError(field, want + " (no control characters)", value)
    return value


def mapping(value, field: str) -> dict:
    """A mapping (None is the empty one)."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise FieldError(field or "document", "a mapping of fields", value)
    for k in value:
        if not isinstance(k, str):
            raise FieldError(join(field, show(k, 30)), "field names that are strings", k)
    return value


def keys(value, field: str, required=(), optional=()) -> dict:
    """A mapping whose keys are all in required + optional, with every required key present."""
    d = mapping(value, field)
    for k in required:
        if k not in d:
            raise FieldError(join(field, k), "this field (it is missing)")
    allowed = (*required, *optional)
    for k in d:
        if k not in allowed:
            raise FieldError(join(field, k), f"one of the fields {', '.join(allowed)} (unknown field)")
    return d


def sequence(value, field: str, *, max_len: int, min_len: int = 0) -> list:
    """A list of ``min_len``..``max_len`` items."""
    if value is None and min_len == 0:
        return []
    if not isinstance(value, (list, tuple)) or not min_len <= len(value) <= max_len:
        want = (f"a list of exactly {min_len} items" if min_len == max_len else
                f"a list of {min_len}..{max_len} items" if min_len else f"a list of at most {max_len} items")
        raise FieldError(field, want, value)
    return list(value)


# ---------------------------------------------------------------------------------- dataclasses
def _unwrap_optional(tp):
    """(inner type, optional?) of ``X | None`` / ``Optional[X]``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0], True
    return tp, False


def coerce(value, tp, field: str, source="", error: type[Exception] = InputError):
    """``value`` checked and converted to the annotated type ``tp`` (bool, int, float, str,
    tuples of those, nested config dataclasses, Optional of any of them)."""
    tp, optional = _unwrap_optional(tp)
    if value is None:
        if optional:
            return None
        raise FieldError(field, f"a value ({_type_name(tp)}), not null", value)
    if dataclasses.is_dataclass(tp):
        return from_mapping(tp, value, source=source, section=field, error=error)
    if tp is bool:
        return boolean(value, field)
    if tp is int:
        return number(value, field, integer=True)
    if tp is float:
        return number(value, field)
    if tp is Switch:
        return switch(value, field)
    if tp is str:
        return text(value, field)
    origin = typing.get_origin(tp)
    if tp is tuple or origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise FieldError(field, f"a list ({_type_name(tp)})", value)
        if len(args) == 2 and args[1] is Ellipsis:
            if len(value) > 10_000:
                raise FieldError(field, "a list of at most 10000 items", value)
            return tuple(coerce(v, args[0], f"{field}[{i}]", source, error) for i, v in enumerate(value))
        if args:
            if len(value) != len(args):
                raise FieldError(field, f"a list of {len(args)} items ({_type_name(tp)})", value)
            return tuple(coerce(v, a, f"{field}[{i}]", source, error) for i, (v, a) in enumerate(zip(value, args)))
        return tuple(value)
    return value


def _type_name(tp) -> str:
    tp, opt = _unwrap_optional(tp)
    if tp is float:
        s = "a number"
    elif tp is int:
        s = "an integer"
    elif tp is bool:
        s = "true or false"
    elif tp is str:
        s = "a string"
    elif dataclasses.is_dataclass(tp):
        s = "a mapping"
    elif typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            s = f"a list of {_type_name(args[0])}s"
        elif args and all(a is float for a in args):
            s = f"{len(args)} numbers"
        else:
            s = "a list of " + ", ".join(_type_name(a) for a in args)
    else:
        s = getattr(tp, "__name__", str(tp))
    return s + " or null" if opt else s


@functools.lru_cache(maxsize=256)
def _type_hints(cls) -> dict:
    """``typing.get_type_hints`` of a configuration class, resolved once (string annotations are
    evaluated on every call otherwise; configurations are checked many times per run file)."""
    return typing.get_type_hints(cls)


def from_mapping(cls, data, *, source="<input>", section: str = "", error: type[Exception] = InputError,
                 base=None, aliases: dict | None = None):
    """A configuration dataclass ``cls`` from a mapping of its fields.

    Missing fields keep their defaults (or ``base``'s values) but those the class lists in a
    ``REQUIRED`` class attribute; unknown fields, values of the wrong
    type and the class's own range checks (:class:`FieldError` from its ``__post_init__``) become
    ``error("<source>: field '<section>.<field>': expected ..., got ...")``.

    Args:
        cls: a dataclass whose fields are annotated (bool, int, float, str, tuples, nested
            configuration dataclasses, ``X | None``).
        data: the mapping (None: all defaults).
        source: the file (or flag) the mapping came from, for the message.
        section: the mapping's field path in that file (``control``, ``run.loop``).
        error: the InputError subclass to raise.
        base: an instance of ``cls`` whose values replace the defaults.
        aliases: {name in the file: field name} for fields spelt differently in files.
    """
    try:
        d = mapping(data, section)
        hints = _type_hints(cls)
        names = [f.name for f in dataclasses.fields(cls) if f.init and not f.name.startswith("_")]
        aliases = aliases or {}
        allowed = [k for k in names if k not in aliases.values()] + list(aliases)
        for k in getattr(cls, "REQUIRED", ()):
            if k not in d:
                rev = {f: a for a, f in aliases.items()}
                raise FieldError(join(section, rev.get(k, k)), "this field (it is missing)")
        kw = {}
        for k, v in d.items():
            name = aliases.get(k, k)
            if name not in names or (k not in aliases and k in aliases.values()):
                raise FieldError(join(section, k), f"one of the fields {', '.join(allowed)} (unknown field)" if allowed
                                 else "no field here (unknown field)")
            kw[name] = coerce(v, hints[name], join(section, k), source, error)
        obj = dataclasses.replace(base, **kw) if base is not None else cls(**kw)
    except FieldError as exc:
        rev = {f: a for a, f in (aliases or {}).items()}
        head, sep, tail = exc.field.partition("[")
        name = rev.get(head, head) + sep + tail
        fld = name if (section and name.startswith(section + ".")) or name == section or not section else join(section, name)
        raise located(error, source, fld, exc.detail) from None
    except (TypeError, ValueError) as exc:
        if isinstance(exc, InputError):
            raise
        msg = " ".join(str(exc).split())
        raise located(error, source, section, msg if len(msg) <= 200 else msg[:199] + "…") from None
    return obj
