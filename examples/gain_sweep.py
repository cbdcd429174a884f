"""Gain sweep on real experiment 1 with DHPVS: one run per gain, then the results as one table.

    python examples/gain_sweep.py [--gains 5 15 30] [--width 96] [--max-iter 300] [--out out/gain-sweep]
"""

import argparse

from twin import api

parser = argparse.ArgumentParser(description="DHPVS gain sweep on real experiment 1")
parser.add_argument("--gains", type=float, nargs="+", default=[5.0, 15.0, 30.0], help="lambda (1/s)")
parser.add_argument("--width", type=int, default=96, help="px per lens")
parser.add_argument("--max-iter", type=int, default=300)
parser.add_argument("--out", default="out/gain-sweep")
args = parser.parse_args()

spec = api.load_run(1)                                        # runs/real/exp1.yaml
for gain in args.gains:
    s = api.run(spec, method="dhpvs", out=f"{args.out}/gain-{gain:g}", record=False,
                fields={"control.gain": gain, "camera.width": args.width, "loop.max_iterations": args.max_iter})
    print(f"gain {gain:g}: {s.outcome} after {s.iterations} it, final {s.final_error.words()}")

rows = api.read_results(args.out, fields=["configuration.control.gain"], frame=False)
for r in sorted(rows, key=lambda r: r["control.gain"]):
    print(f"{r['control.gain']:6g}  {r['outcome']:15s} {r['iterations']:4d} it  {r['final_t_mm']:8.2f} mm  "
          f"{r['final_r_deg']:6.3f} deg  TL {r['trajectory_length_m']:.3f} m")
