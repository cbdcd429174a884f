"""The replay tables of docs/results.md side by side: one column per set-up, from each set-up's
``replay.json`` (written by ``twin replay``), with the agreement counts per set-up.

    python tools/results_table.py "realistic (default)=out/r-real" "ideal=out/r-ideal" \
        "realistic, every pixel=out/r-real-nm" "ideal, every pixel=out/r-ideal-nm"

A cell reads ``outcome (violation kind), final error, iterations`` and ✓ / ✗ when the paper reports
the cell (same class of outcome as the paper or not, twin.apps.replay's agreement).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    setups = []
    for a in argv:
        label, _, d = a.partition("=")
        rows = json.loads((Path(d) / "replay.json").read_text())
        setups.append((label, {(r["experiment"], r["method"]): r for r in rows}))
    keys = list(setups[0][1])
    head = "| exp | method | paper | " + " | ".join(lbl for lbl, _ in setups) + " |"
    print(head)
    print("|" + "---|" * (3 + len(setups)))
    for key in keys:
        first = setups[0][1][key]
        paper = first["paper"] + (f" ({first['paper_error']})" if first.get("paper_error", "-") != "-" else "")
        cells = []
        for _, rows in setups:
            r = rows.get(key)
            if r is None:
                cells.append("–")
                continue
            mark = {"agree": " ✓", "disagree": " ✗"}.get(r["agreement"], "")
            cells.append(f"{r['twin']}, {r['twin_error']}, {r['iterations']} it{mark}")
        print(f"| {key[0].removeprefix('exp')} | {key[1]} | {paper} | " + " | ".join(cells) + " |")
    print()
    for label, rows in setups:
        rep = [r for r in rows.values() if r["agreement"] != "n/a"]
        ok = sum(r["agreement"] == "agree" for r in rep)
        print(f"- {label}: {ok} of {len(rep)} reported cells agree")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
