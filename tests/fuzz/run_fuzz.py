"""The fuzz run behind docs/reliability.md: mutants of every input file the twin reads, through the
loaders, and a sample of command lines, each classified.

    python -m tests.fuzz.run_fuzz --per-file 220 --cli 600 --seed 1 --out docs/reliability-fuzz.json

Classes: 'refused' (an InputError: one line naming the file -- or the flag -- and, for a field,
the field), 'refused, unclear' (an InputError that is not one line, or names neither), 'ran' (a
mutant every correct loader may accept was accepted), 'traceback' (any other exception),
'hang' (longer than the time bound) and 'accepted nonsense' (a mutant no correct loader may accept
was accepted: see tests/fuzz/mutate.py).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import yaml

from tests.fuzz.mutate import structural, textual

ROOT = Path(__file__).resolve().parent.parent.parent
TIME_BOUND_S = 10.0
CLASSES = ("refused", "refused, unclear", "ran", "traceback", "hang", "accepted nonsense")


class _Timeout(Exception):
    pass


def _alarm(signum, frame):
    raise _Timeout()


def classify(fn, must_refuse: bool, where: str, bound_s: float = TIME_BOUND_S) -> tuple[str, str]:
    """(class, message) of calling ``fn()`` on a mutant."""
    from twin.validate import InputError

    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, bound_s)
    t0 = time.perf_counter()
    try:
        fn()
    except _Timeout:
        return "hang", f"> {bound_s:g} s"
    except InputError as exc:
        msg = str(exc)
        clear = "\n" not in msg and len(msg) <= 500 and where in msg
        return ("refused" if clear else "refused, unclear"), msg[:300]
    except Exception as exc:  # noqa: BLE001 - what the fuzz is looking for
        return "traceback", f"{type(exc).__name__}: {str(exc)[:200]}"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    dt = time.perf_counter() - t0
    if dt > bound_s:
        return "hang", f"{dt:.1f} s"
    return ("accepted nonsense" if must_refuse else "ran"), ""


def mutants(text: str, n: int, rng: random.Random):
    """n (bytes, must_refuse, what) mutants of a YAML file's text: 3 structural for 1 textual."""
    doc = yaml.safe_load(text)
    for k in range(n):
        if k % 4 == 3:
            yield textual(text, rng)
        else:
            d, sure, what = structural(doc, rng)
            yield yaml.safe_dump(d, sort_keys=False, allow_unicode=True).encode(), sure, what


def input_files() -> list[tuple[str, Path]]:
    files = [("run file", p) for p in sorted((ROOT / "runs" / "real").glob("exp*.yaml"))]
    files += [("cell file", ROOT / "runs" / "real" / "cell.yaml")]
    files += [("campaign file", p) for p in sorted((ROOT / "runs" / "sim").glob("*.yaml"))]
    files += [("calibration file", ROOT / "calib" / "insta360_one_x2.yaml")]
    files += [("scene file", p) for p in sorted((ROOT / "twin" / "data" / "scenes").glob("*.yaml"))]
    return files


def loader(kind: str, scene_dir: Path):
    from twin.calib import load_rig
    from twin.campaignfile import load_campaign
    from twin.runfile import load_run
    from twin.world import catalog

    if kind == "run file":
        return load_run
    if kind == "cell file":   # read through the run file that names it
        return lambda p: load_run(Path(p).parent / "exp1.yaml")
    if kind == "campaign file":
        return load_campaign
    if kind == "calibration file":
        return load_rig

    def scene(path):
        target = scene_dir / Path(path).name
        shutil.copy(path, target)
        catalog.scenes_dir = lambda: scene_dir
        return catalog.scene_params(target.stem)
    return scene


def fuzz_files(per_file: int, seed: int, log) -> dict:
    rng = random.Random(seed)
    table: dict[str, Counter] = {}
    work = Path(tempfile.mkdtemp(prefix="twin-fuzz-"))
    scene_dir = work / "scenes"
    scene_dir.mkdir()
    for p in (ROOT / "twin" / "data" / "scenes").glob("*.yaml"):
        shutil.copy(p, scene_dir / p.name)
    from twin.world import catalog

    real_dir = catalog.scenes_dir
    try:
        for kind, src in input_files():
            fn = loader(kind, scene_dir)
            counts = table.setdefault(kind, Counter())
            for k, (data, sure, what) in enumerate(mutants(src.read_text(), per_file, rng)):
                path = (work / f"m{k}") / src.name
                path.parent.mkdir(exist_ok=True)
                path.write_bytes(data)
                if kind in ("run file", "cell file"):   # the cell file beside the run file that names it
                    other = "exp1.yaml" if kind == "cell file" else "cell.yaml"
                    shutil.copy(ROOT / "runs" / "real" / other, path.parent / other)
                where = str(scene_dir / src.name) if kind == "scene file" else str(path)
                cls, msg = classify(lambda: fn(path), sure, where)
                counts[cls] += 1
                if cls in ("traceback", "hang", "accepted nonsense", "refused, unclear"):
                    log.append({"kind": kind, "file": src.name, "mutation": what, "class": cls, "message": msg})
                for q in (scene_dir / src.name,):
                    if kind == "scene file":
                        shutil.copy(src, q)       # restore the original scene
    finally:
        catalog.scenes_dir = real_dir
        shutil.rmtree(work, ignore_errors=True)
    return table


#: flags whose values the CLI sample replaces, per verb, with the base arguments of a quick run
CLI_BASE = {
    "servo": (["servo", "--plant", "free", "--scene", "analytic", "--displacement", "0.05", "0", "0", "0", "0", "2",
               "--width", "16", "--max-iter", "1", "--no-record"],
              {"--displacement": 6, "--width": 1, "--gain": 1, "--seed": 1, "--max-iter": 1, "--method": 1,
               "--desired-pose": 6, "--scene": 1, "--plant": 1, "--renderer": 1}),
    "replay": (["replay", "1", "--method", "dhpvs", "--width", "16", "--max-iter", "1", "--no-record"],
               {"--width": 1, "--max-iter": 1, "--seed": 1, "--preset": 1, "--render-workers": 1, "--method": 1,
                "--renderer": 1}),
    "snapshot": (["snapshot", "--scene", "house", "--width", "16"],
                 {"--scene": 1, "--width": 1, "--joints": 6, "--pose": 6, "--time": 1, "--iteration": 1, "--seed": 1}),
    "plan-desired": (["plan-desired", str(ROOT / "runs" / "real" / "exp1.yaml"), "--samples", "1"],
                     {"--samples": 1, "--seed": 1, "--tube": 1, "--tube-deg": 1}),
    "campaign": (["campaign", str(ROOT / "runs" / "sim" / "table1-small.yaml"), "--dry-run"],
                 {"--workers": 1, "--width": 1, "--limit": 1}),
    "domain": (["domain", str(ROOT / "runs" / "sim" / "table1-small.yaml"), "--method", "dhpvs", "--translation-m",
                "0", "0.1", "--rotation-deg", "0", "1", "--per-bin", "1"],
               {"--per-bin": 1, "--workers": 1, "--width": 1, "--seed": 1, "--translation-m": 2, "--rotation-deg": 2,
                "--method": 1}),
}
CLI_POISON = [("nan", True), ("inf", True), ("-inf", True), ("1e300", True), ("-5", False), ("0", False),
              ("bogus", True), ("", True), ("1e9", True), ("20000", False), ("2", False), ("0.5", False), ("-0.1", False)]


def fuzz_cli(n: int, seed: int, log) -> Counter:
    from click.testing import CliRunner

    from twin.cli import cli

    rng = random.Random(seed + 1)
    counts = Counter()
    work = Path(tempfile.mkdtemp(prefix="twin-fuzz-cli-"))
    try:
        for k in range(n):
            verb = rng.choice(sorted(CLI_BASE))
            base, flags = CLI_BASE[verb]
            flag = rng.choice(sorted(flags))
            vals = [rng.choice(CLI_POISON) for _ in range(flags[flag])]
            args = list(base)
            if flag in args:
                i = args.index(flag)
                del args[i: i + 1 + flags[flag]]
            args += [flag, *[v for v, _ in vals]]
            if verb in ("servo", "replay"):
                args += ["--out", str(work / f"o{k}")]
            if verb == "snapshot":
                args += ["--out", str(work / f"s{k}.png")]
            sure = any(s for _, s in vals)
            res = {}

            def call():
                r = CliRunner().invoke(cli, args, catch_exceptions=True)
                res["r"] = r
                if r.exception is not None and not isinstance(r.exception, SystemExit):
                    raise r.exception
            cls, msg = classify(call, sure, flag, bound_s=60.0)
            r = res.get("r")
            if cls in ("ran", "accepted nonsense") and r is not None and r.exit_code == 2:
                lines = [ln for ln in r.output.splitlines() if ln.strip() and "pybullet build time" not in ln]
                cls = "refused" if len(lines) == 1 and lines[0].startswith("twin: error:") else "refused, unclear"
                msg = r.output[-300:]
            elif cls in ("ran", "accepted nonsense") and r is not None and r.exit_code not in (0, 2):
                cls, msg = "traceback", r.output[-300:]
            counts[cls] += 1
            if cls in ("traceback", "hang", "accepted nonsense", "refused, unclear"):
                log.append({"kind": "cli", "args": args, "class": cls, "message": msg})
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return counts


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-file", type=int, default=220)
    ap.add_argument("--cli", type=int, default=600)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    log: list = []
    t0 = time.perf_counter()
    table = fuzz_files(a.per_file, a.seed, log)
    table["command line"] = fuzz_cli(a.cli, a.seed, log)
    rows = {k: {c: v.get(c, 0) for c in CLASSES} for k, v in table.items()}
    total = {c: sum(r[c] for r in rows.values()) for c in CLASSES}
    print("| input class | cases | " + " | ".join(CLASSES) + " |")
    print("|---|---|" + "---|" * len(CLASSES))
    for k, r in list(rows.items()) + [("all", total)]:
        print(f"| {k} | {sum(r.values())} | " + " | ".join(str(r[c]) for c in CLASSES) + " |")
    print(f"{time.perf_counter() - t0:.0f} s")
    for e in log[:40]:
        print(json.dumps(e)[:400])
    if a.out:
        Path(a.out).write_text(json.dumps({"seed": a.seed, "per_file": a.per_file, "cli": a.cli, "rows": rows,
                                           "total": total, "findings": log}, indent=1))
    return 0 if not any(total[c] for c in ("traceback", "hang", "accepted nonsense")) else 1


if __name__ == "__main__":
    sys.exit(main())
