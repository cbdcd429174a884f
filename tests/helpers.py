"""Helpers shared by the bad-input tests."""

import copy

import pytest


def mutate(doc, path, value, delete=KeyError):
    """A deep copy of ``doc`` with the field at ``path`` (list of keys) set to ``value``, or
    removed when ``value is delete``."""
    d = copy.deepcopy(doc)
    node = d
    for k in path[:-1]:
        node = node[k]
    if value is delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


def assert_refuses_unreadable_and_invalid_yaml(load, error, tmp_path, broken_text="key: [unclosed\n"):
    """``load`` raises ``error`` naming the problem for a missing file and for a file that is not
    YAML."""
    with pytest.raises(error, match="cannot read"):
        load(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text(broken_text)
    with pytest.raises(error, match="not valid YAML"):
        load(bad)
