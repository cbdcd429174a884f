"""The long randomized fault run: SIGKILL a replay at seeded random moments, then check what is left.

    OPENBLAS_NUM_THREADS=1 python tools/fault_soak.py [--kills 40] [--seed 1] [--checkpoint-every 5]

Each kill: a fresh `twin replay` of the analytic-scene run file of tests/test_faults_outputs.py
(W = 48, a long budget) into a reused directory, SIGKILLed once its checkpoint has passed a random
iteration (uniform in [1, 80]) plus a random delay (0-0.5 s). Then: summary.json must be a whole
'incomplete' checkpoint whose trace.npz has as many rows, nothing of the earlier run may be left
(images/final.png, recording.rrd), every recording segment must pass `rerun rrd verify`, and
`twin repair` must join them into a recording that passes it too. Prints one line per kill and
the count of failures (exit code 1 if any).
"""

from __future__ import annotations

import argparse
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.test_faults_outputs import run_file, twin, wait_for  # noqa: E402
from twin.rundir import read_summary  # noqa: E402
from twin.sinks.rerun_sink import rerun_cli, segments_dir  # noqa: E402


def check(run: Path) -> str | None:
    s = read_summary(run)
    if s.outcome != "incomplete":
        return f"summary outcome {s.outcome}"
    with np.load(run / "trace.npz") as tr:
        if len(tr["iteration"]) != s.iterations:
            return f"trace has {len(tr['iteration'])} rows, the summary {s.iterations} iterations"
    if (run / "images" / "final.png").exists() or (run / "recording.rrd").exists():
        return "a file of the earlier run is left"
    for p in sorted(segments_dir(run / "recording.rrd").glob("*.rrd")):
        r = subprocess.run([*rerun_cli(), "rrd", "verify", str(p)], capture_output=True, text=True)
        if r.returncode:
            return f"{p.name} fails rerun rrd verify: {r.stderr.strip()[-200:]}"
    r = subprocess.run([sys.executable, "-m", "twin.cli", "repair", str(run)], capture_output=True, text=True)
    if r.returncode:
        return f"twin repair: {r.stderr.strip()[-200:]}"
    r = subprocess.run([*rerun_cli(), "rrd", "verify", str(run / "recording.rrd")], capture_output=True, text=True)
    return f"joined recording fails rerun rrd verify: {r.stderr.strip()[-200:]}" if r.returncode else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=40)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--checkpoint-every", type=int, default=5)
    a = ap.parse_args(argv)
    rng = random.Random(a.seed)
    bad = 0
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        path = run_file(tmp, checkpoint_every=a.checkpoint_every)
        out = tmp / "out"
        run = out / "fault-dhpvs"
        for k in range(a.kills):
            target, delay = rng.randint(1, 80), rng.uniform(0.0, 0.5)
            sp = run / "summary.json"
            before = sp.stat().st_mtime_ns if sp.exists() else None
            proc = twin("replay", path, "--out", out)
            try:                     # this run's checkpoint (not the summary the previous kill left)
                wait_for(lambda: sp.stat().st_mtime_ns != before and read_summary(run).iterations >= target)
                time.sleep(delay)
            finally:
                proc.send_signal(signal.SIGKILL)
                proc.communicate(timeout=60)
            why = check(run)
            bad += why is not None
            print(f"kill {k + 1}/{a.kills}: after iteration >= {target} + {delay:.2f} s: "
                  f"{read_summary(run).iterations} iterations checkpointed, " + (why or "ok"), flush=True)
            (run / "images" / "final.png").parent.mkdir(parents=True, exist_ok=True)
            (run / "images" / "final.png").write_bytes(b"stale")   # the next run must remove it
    print(f"{bad} of {a.kills} kills left something wrong")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
