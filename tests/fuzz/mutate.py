"""Mutations of the twin's input files, for the fuzz run (tests/fuzz/run_fuzz.py) and the
property-based tests (tests/test_fuzz.py).

A mutant is (text, must_refuse): the file's text and whether every correct loader must refuse it
(a value of the wrong type, not finite, out of any range, an unknown field, broken YAML...) or may
accept it (a number moved within plausible bounds, a field removed that has a default).
"""

from __future__ import annotations

import copy
import random

import yaml

#: Replacement values: (value, must_refuse). Non-finite or astronomically large numbers, control
#: characters, 1000-character strings, unknown sub-fields and deep lists fit no field of the twin;
#: the others (null, 0, -1, 2.5, "", [], a 7-list, a string) fit some fields and not others.
POISON = [(float("nan"), True), (float("inf"), True), (-float("inf"), True), (1e300, True), (-1e300, True),
          ("x" * 5000, True), ("a\x00b", True), ({"bogus": 1}, True), ([[[[1]]]], True), ([float("nan")] * 3, True),
          (None, False), (0, False), (-1, False), (2.5, False), ("", False), ([], False), ({}, False),
          ([1, 2, 3, 4, 5, 6, 7], False), ("seven", False), (True, False), (10**12, False)]


def paths(doc, prefix=()):
    """Every (path, value) of a nested document (mappings and lists)."""
    out = [(prefix, doc)]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += paths(v, prefix + (i,))
    return out


def get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


def put(doc, path, value):
    d = copy.deepcopy(doc)
    if not path:
        return value
    node = get(d, path[:-1])
    node[path[-1]] = value
    return d


def delete(doc, path):
    d = copy.deepcopy(doc)
    node = get(d, path[:-1])
    del node[path[-1]]
    return d


def dump(doc) -> str:
    return yaml.safe_dump(doc, sort_keys=False, allow_unicode=True)


def structural(doc, rng: random.Random, big=(1000, 200_000)):
    """One structural mutant (doc', must_refuse, what); ``big``: the lengths a "big list" mutant draws
    from (200 000 items pass the YAML reader's node bound, and take seconds to write and read)."""
    leaves = [(p, v) for p, v in paths(doc) if p]
    p, v = rng.choice(leaves)
    op = rng.choice(["poison", "poison", "poison", "scale", "delete", "unknown", "type", "nest", "biglist"])
    if op == "poison":
        bad, sure = rng.choice(POISON)
        return put(doc, p, bad), sure, f"poison {p!r} = {bad!r:.30}"
    if op == "scale" and isinstance(v, (int, float)) and not isinstance(v, bool):
        f = rng.choice([1e6, -1e6, 1e-9, 3.0, -1.0])
        seed = any(isinstance(k, str) and k.endswith("seed") for k in p)  # a seed (also a prior's choices of one)
        return put(doc, p, v * f), abs(v * f) > 1e6 and not seed, f"scale {p!r} x{f:g}"
    if op == "delete":
        return delete(doc, p), False, f"delete {p!r}"
    if op == "unknown" and isinstance(get(doc, p[:-1]) if p[:-1] else doc, dict):
        parent = p[:-1]
        node = copy.deepcopy(get(doc, parent) if parent else doc)
        node["bogus_field_" + str(rng.randrange(100))] = 1
        return put(doc, parent, node) if parent else node, True, f"unknown field under {parent!r}"
    if op == "type":
        bad = {int: "seven", float: "seven", str: 12345, list: "a list", dict: "a dict", bool: "yes"}.get(type(v), 3.5)
        return put(doc, p, bad), type(v) in (int, float, str, dict, bool), f"type {p!r} -> {bad!r}"
    if op == "nest":
        deep = v
        for _ in range(rng.choice([5, 60])):
            deep = [deep]
        return put(doc, p, deep), True, f"nest {p!r}"
    if op == "biglist":
        return put(doc, p, list(range(rng.choice(big)))), True, f"big list at {p!r}"
    bad, sure = rng.choice(POISON[:5])
    return put(doc, p, bad), sure, f"poison {p!r}"


def textual(text: str, rng: random.Random):
    """One text-level mutant (bytes, must_refuse, what)."""
    op = rng.choice(["utf8", "truncate", "syntax", "bomb", "duplicate", "tab", "empty", "list"])
    b = text.encode()
    if op == "utf8":
        i = rng.randrange(len(b))
        return b[:i] + b"\xe9\xff" + b[i:], True, "non-UTF-8 bytes"
    if op == "truncate":
        return b[: rng.randrange(1, max(2, len(b) // 2))], False, "truncated"
    if op == "syntax":
        i = rng.randrange(len(b))
        return b[:i] + rng.choice([b": [unclosed", b"\n  - ]", b"{{", b"\x00"]) + b[i:], False, "syntax damage"
    if op == "bomb":
        bomb = 'x: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n'
        prev = "a"
        for n in "bcdefghi":
            bomb += f"{n}: &{n} [" + ",".join([f"*{prev}"] * 9) + "]\n"
            prev = n
        return (bomb + text).encode(), True, "alias bomb"
    if op == "duplicate":
        first = text.splitlines()[0] if not text.startswith("#") else next(ln for ln in text.splitlines()
                                                                            if ln and not ln.startswith("#"))
        return (text + "\n" + first + "\n").encode(), True, "duplicate key"
    if op == "tab":
        return text.replace("  ", "\t", 1).encode(), False, "tab indentation"
    if op == "empty":
        return b"", True, "empty file"
    return b"- just\n- a list\n", True, "a list at the top"
