"""Helpers shared by the bad-input tests."""

import copy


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
