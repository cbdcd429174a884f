"""Helpers shared by the tests: bad-input mutations, the analytic world for the method tests."""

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


def rrd_chunks(path) -> list[dict]:
    """The chunks of a Rerun recording as ``rerun rrd print -vvv`` shows them: one dict per chunk
    with ``store`` ('Recording' or 'Blueprint'), ``entity`` and ``rows`` ({column: cell text})."""
    import os
    import re
    import subprocess
    import sys

    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    out = subprocess.run([rerun, "rrd", "print", "-vvv", str(path)], check=True, capture_output=True,
                         text=True).stdout
    chunks, store, header, data_store = [], None, None, None
    for line in out.splitlines():
        s = line.strip()
        if s in ("Blueprint,", "Recording,"):    # inside a StoreInfo: the chunks that follow are that store's
            store = s[:-1]
            data_store = store if store == "Recording" else data_store
        elif s.startswith("BlueprintActivationCommand"):   # the blueprint is complete: back to the data
            store = data_store
        elif s.startswith("Chunk("):
            chunks.append({"store": store, "entity": re.search(r" - (/\S*)", s).group(1), "rows": []})
            header = None
        elif chunks and s.startswith("│ │") and "┆" in s:
            cells = [c.strip(" │") for c in s.strip("│ ").split("┆")]
            if cells[0] == "RowId":
                header = cells
            elif header is not None and cells[0].startswith("row_"):
                chunks[-1]["rows"].append(dict(zip(header, cells)))
    return chunks


def analytic_world(width: int, seed: int, T_world_rig):
    """(rig, acq, T_world_rig): the default rig at ``width`` px in the analytic room of ``seed``;
    ``acq(T)`` is its acquisition at rig pose T, ([images], [ranges])."""
    from twin.analytic import AnalyticBoxWorld
    from twin.calib import load_rig

    rig = load_rig(width=width)
    box = AnalyticBoxWorld(seed=seed)
    return rig, (lambda T: box.acquire(rig, T)), T_world_rig
