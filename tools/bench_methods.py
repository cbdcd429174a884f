"""Control-law cost of every registered method at one width (ms per step, median over repeats).

    OPENBLAS_NUM_THREADS=1 python tools/bench_methods.py [--width 200] [--repeats 200] [--cv2-threads N]
        [--run 60]

The control-law time is step()'s timings_ms['feature_L'] + ['solve'] (pre-blur, s, e, L, weights,
normal equations, solve) on a fixed analytic-world acquisition 0.1 m / 3 deg from the desired
pose. dhpgm is timed at every lambda_g level of its schedule. Prints one line per method and
the ratio to dhpvs (medians of the totals); numbers go to docs/methods.md by hand (no file is written).
With --run N, also the mean control-law time per step over an N-iteration closed-loop run of each
method from a d1-size start (0.25 m / ~10 deg; dhpgm then spends its iterations across its levels).
"""

from __future__ import annotations

import argparse
import os

import numpy as np


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--width", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=200, help="rounds; each steps every method once")
    ap.add_argument("--cv2-threads", type=int, default=None, help="cv2.setNumThreads (default: OpenCV's own)")
    ap.add_argument("--run", type=int, default=0, help="also time N-iteration closed-loop runs (0 = off)")
    a = ap.parse_args(argv)

    import cv2

    import twin.methods as tm
    from twin.apps.bench import analytic_setup, bench_methods
    from twin.control import ControlConfig
    from twin.geometry import pose_error, pose_from_tu, se3_exp
    from twin.photometric import FeatureConfig

    if a.cv2_threads is not None:
        cv2.setNumThreads(a.cv2_threads)
    out = bench_methods(width=a.width, repeats=a.repeats)  # what `twin bench --section control` reports
    print(f"width {a.width}, cv2 threads {cv2.getNumThreads()}, OPENBLAS_NUM_THREADS "
          f"{os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}, {a.repeats} interleaved steps per method")
    for label, row in out["by_method"].items():
        print(f"{label:28s} feature_L {row['feature_L_ms']:6.2f}  solve {row['solve_ms']:5.2f}  total {row['ms']:6.2f} ms"
              f"  x{row['ratio_to_dhpvs']:.2f}")
    rig, world, T_des = analytic_setup(a.width)

    def acq(T):
        return world.acquire(rig, T)

    im_d, r_d = acq(T_des)
    if a.run:
        print(f"closed-loop runs, {a.run} iterations from a d1-size start: mean control-law ms per step")
        T0 = T_des @ pose_from_tu([0.25, -0.2, 0.15], [6.0, -5.0, 7.0])
        base = None
        for name in tm.names():
            m = tm.get(name)
            sv = m.build(rig.cameras, rig.T_flange_camera, im_d, FeatureConfig(), ControlConfig(gain=0.7), None, r_d)
            T, ms = T0, []
            for _ in range(a.run):
                im_k, r_k = acq(T)
                st = sv.step(im_k, r_k if m.needs_ranges else None)
                ms.append(st.timings_ms["feature_L"] + st.timings_ms["solve"])
                T = T @ se3_exp(st.v_rig)
            base = float(np.mean(ms)) if base is None else base
            te, re = pose_error(T, T_des)
            print(f"{name:28s} {np.mean(ms):6.2f} ms  x{np.mean(ms) / base:.2f}   final {1e3 * np.linalg.norm(te):.3f} mm "
                  f"{np.linalg.norm(re):.4f} deg" + (f", lambda_g {st.extra['lambda_g_px']:g} px" if "lambda_g_px" in st.extra else ""))


if __name__ == "__main__":
    main()
