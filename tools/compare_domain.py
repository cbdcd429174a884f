"""Convergence domain of servo methods in the analytic world, on seeded displacements.

    OPENBLAS_NUM_THREADS=1 python tools/compare_domain.py [--methods dhpvs dhpgm 'dhpgm[lambda_start_px=2]']
        [--starts 10] [--width 80] [--iterations 150] [--gain 0.7] [--difficulty d2 d3 d4]

Each start displaces the desired rig pose (0.3, 0.2, 1.3) m in the analytic box room by the
paper's protocol (Sec. IV): every |t_i| uniform in the difficulty's range (d1: 0-0.33 m, d2:
0.33-0.66 m, d3: 0.66-1.0 m) and every |thetau_i| in (d1: 0-7.5 deg, d2: 7.5-15, d3: 15-22.5),
random signs; d4 (beyond the paper) keeps d3's translations with 22.5-30 deg. Draws come from
numpy.random.default_rng(seed + 1000 * level + k), redrawn while a lens would start within 0.1 m
of a wall. A method is NAME or NAME[field=value,...] (its options, values read as YAML). The rig
flies freely, T <- T exp(v_rig),
no saturation. Converged = final error < 1 cm and < 1 deg (the paper's CS). A start that drives
a lens out of the room counts as a failure. Prints one line per start and the counts; writes
nothing.
"""

from __future__ import annotations

import argparse

import numpy as np

DIFFICULTIES = {"d1": ((0.0, 0.33), (0.0, 7.5)), "d2": ((0.33, 0.66), (7.5, 15.0)), "d3": ((0.66, 1.0), (15.0, 22.5)),
                "d4": ((0.66, 1.0), (22.5, 30.0))}


def parse_method(text: str) -> tuple[str, dict]:
    """'name' or 'name[field=value,...]' -> (name, options)."""
    import yaml

    name, _, rest = text.partition("[")
    opts = {}
    if rest:
        if not rest.endswith("]"):
            raise SystemExit(f"--methods: expected NAME[field=value,...], got {text!r}")
        for item in filter(None, rest[:-1].split(",")):
            k, eq, v = item.partition("=")
            if not eq:
                raise SystemExit(f"--methods: expected field=value in {text!r}, got {item!r}")
            opts[k.strip()] = yaml.safe_load(v)
    return name, opts


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--methods", nargs="+", default=["dhpvs", "dhpgm"])
    ap.add_argument("--difficulty", nargs="+", default=["d2", "d3"], choices=sorted(DIFFICULTIES))
    ap.add_argument("--starts", type=int, default=10, help="starts per difficulty")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--width", type=int, default=80)
    ap.add_argument("--iterations", type=int, default=150)
    ap.add_argument("--gain", type=float, default=0.7)
    a = ap.parse_args(argv)

    import twin.methods as tm
    from twin.analytic import lens_poses
    from twin.apps.bench import analytic_setup
    from twin.control import ControlConfig, DegenerateInteraction
    from twin.geometry import pose_error, pose_from_tu, se3_exp
    from twin.photometric import FeatureConfig

    specs = [(text, *parse_method(text)) for text in a.methods]
    rig, world, T_des = analytic_setup(a.width)

    def acq(T):
        return world.acquire(rig, T)

    im_d, r_d = acq(T_des)
    control = ControlConfig(gain=a.gain)
    counts = {(label, d): 0 for label, _, _ in specs for d in a.difficulty}
    for d in a.difficulty:
        (t_lo, t_hi), (r_lo, r_hi) = DIFFICULTIES[d]
        for k in range(a.starts):
            g = np.random.default_rng(a.seed + 1000 * int(d[1]) + k)
            while True:
                t = g.uniform(t_lo, t_hi, 3) * g.choice([-1.0, 1.0], 3)
                r = g.uniform(r_lo, r_hi, 3) * g.choice([-1.0, 1.0], 3)
                T0 = T_des @ pose_from_tu(t, r)
                if all(world.contains(T[:3, 3], 0.1) for T in lens_poses(T0, rig.T_flange_camera)):
                    break
            row = []
            for label, name, opts in specs:
                method = tm.get(name)
                servo = method.build(rig.cameras, rig.T_flange_camera, im_d, FeatureConfig(), control, opts, r_d)
                T, why = T0, "ran"
                try:
                    for _ in range(a.iterations):
                        im, rg = acq(T)
                        T = T @ se3_exp(servo.step(im, rg if method.needs_ranges else None).v_rig)
                except ValueError:
                    why = "left the room"
                except DegenerateInteraction:
                    why = "degenerate"
                te, re = pose_error(T, T_des)
                ok = why == "ran" and np.linalg.norm(te) < 0.01 and np.linalg.norm(re) < 1.0
                counts[(label, d)] += ok
                row.append(f"{label} {'OK ' if ok else 'no '}{1e3 * np.linalg.norm(te):8.1f} mm "
                           f"{np.linalg.norm(re):6.2f} deg{'' if why == 'ran' else ' (' + why + ')'}")
            print(f"{d} #{k:02d} t={np.round(t, 2)} r={np.round(r, 1)} | " + " | ".join(row), flush=True)
    for d in a.difficulty:
        print(d + ": " + ", ".join(f"{m} {counts[(m, d)]}/{a.starts}" for m in a.methods))


if __name__ == "__main__":
    main()
