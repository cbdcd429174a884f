"""Replay speed of one source tree against another: exp 1 DHPVS with recording, 300 iterations.

    OPENBLAS_NUM_THREADS=1 python tools/replay_speed.py --src . --src /tmp/old --rounds 3 [--width 200]
        [--renderer gl --renderer tiny] [--workers 0 --workers 2] [--out FILE.jsonl]

For a before/after comparison: ``git worktree add /tmp/old REV`` and pass both trees. Each round
runs every (renderer, workers, tree) once, interleaved, so all see the same machine load. A run is
``python -m twin.cli replay`` of the tree's own ``runs/real/exp1.yaml`` with DHPVS only, exactly 300
iterations (``loop.min_iterations = max_iterations = 300``), in a fresh process; it/s is 1000 / the
sum of the summary's per-stage ms (the loop, without set-up). Prints one JSON line per run and,
at the end, the medians over rounds.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml


def run_file(src: Path, dst: Path) -> Path:
    doc = yaml.safe_load((src / "runs" / "real" / "exp1.yaml").read_text())
    doc.pop("uncertain", None)
    doc.pop("cell", None)
    doc["methods"] = ["dhpvs"]
    doc.setdefault("loop", {}).update(max_iterations=300, min_iterations=300)
    path = dst / f"exp1-{abs(hash(str(src)))}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def one(src: Path, path: Path, out: Path, width: int, renderer: str, workers: int) -> dict:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONPATH=str(src))
    cmd = [sys.executable, "-m", "twin.cli", "replay", str(path), "--method", "dhpvs", "--width", str(width),
           "--renderer", renderer, "--render-workers", str(workers), "--out", str(out)]
    subprocess.run(cmd, env=env, capture_output=True, check=True, cwd=src)
    summary = json.loads(next(out.glob("*/summary.json")).read_text())
    t = summary["timings_ms"]
    rrd = next(out.glob("*/recording.rrd"), None)
    return {"src": str(src), "renderer": renderer, "workers": workers, "width": width,
            "iterations": summary["iterations"], "it_per_s": round(1000 / sum(v for k, v in t.items() if "/" not in k), 1),
            "timings_ms": {k: round(v, 2) for k, v in t.items()},
            "rrd_mb": round(rrd.stat().st_size / 1e6, 2) if rrd else None, "load": round(os.getloadavg()[0], 2)}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--src", action="append", type=Path, required=True, help="a source tree (repeat)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--width", type=int, default=200)
    ap.add_argument("--renderer", action="append", choices=("tiny", "gl"))
    ap.add_argument("--workers", action="append", type=int, choices=(0, 2))
    ap.add_argument("--out", type=Path, help="also append the JSON lines here")
    a = ap.parse_args(argv)
    srcs = [s.resolve() for s in a.src]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        files = {s: run_file(s, tmp) for s in srcs}
        for rnd in range(a.rounds):
            for renderer in a.renderer or ["gl", "tiny"]:
                for workers in a.workers or [0, 2]:
                    for s in srcs:
                        out = tmp / f"r{rnd}-{renderer}-{workers}-{srcs.index(s)}"
                        row = dict(one(s, files[s], out, a.width, renderer, workers), round=rnd)
                        rows.append(row)
                        line = json.dumps(row)
                        print(line, flush=True)
                        if a.out:
                            with open(a.out, "a") as f:
                                f.write(line + "\n")
    print("medians over rounds (it/s):")
    for key in sorted({(r["renderer"], r["workers"], r["src"]) for r in rows}):
        same = [r for r in rows if (r["renderer"], r["workers"], r["src"]) == key]
        print(f"  {key[0]:4s} workers {key[1]}  {key[2]}: {statistics.median(r['it_per_s'] for r in same):.1f}")


if __name__ == "__main__":
    main()
