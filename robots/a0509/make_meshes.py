"""Write the arm's visual meshes (robots/a0509/meshes/A0509_*.stl) from Doosan's STL files.

Usage (from the repository root, with a clone of DoosanRobotics/doosan-robot2 at commit ec92425,
bare or not, and ``pip install fast-simplification``):

    python robots/a0509/make_meshes.py VENDOR_GIT_DIR [--keep 0.1] [--weld-mm 0.5]

Each mesh is read from ``dsr_description2/mujoco_models/a0509/assets/A0509_<n>.stl`` (raw vertices
in mm; the URDF scales them by 0.001). A0509_2_1 holds two parts with two materials in the
vendor's DAE (``meshes/a0509_white/A0509_2_1.dae``: the upper-arm tube, then the Doosan logo);
the STL lists the tube's triangles first, so it is split at the tube's triangle count read from the
DAE into ``A0509_2_1.stl`` and ``A0509_2_1_mark.stl``. Every part is then decimated to ``--keep``
of its triangles (vertices welded on a ``--weld-mm`` grid, then quadric edge collapse with
fast-simplification) and written as binary STL with facet normals. ``--keep 1`` copies the triangles unchanged.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

ASSETS = "dsr_description2/mujoco_models/a0509/assets"
DAE_2_1 = "dsr_description2/meshes/a0509_white/A0509_2_1.dae"
MESHES = ("0_0", "1_0", "1_1", "1_2", "2_0", "2_1", "2_2", "3_0", "3_1", "4_0", "4_1", "5_0", "5_1", "6_0")
OUT = Path(__file__).resolve().parent / "meshes"
_STL = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])


def _git_show(git_dir: str, path: str) -> bytes:
    return subprocess.run(["git", "-C", git_dir, "show", f"HEAD:{path}"], check=True, capture_output=True).stdout


def read_stl(data: bytes) -> np.ndarray:
    """Triangles (M, 3, 3) of a binary STL file."""
    n = int(np.frombuffer(data, "<i4", 1, 80)[0])
    if len(data) != 84 + 50 * n:
        raise ValueError("not a binary STL file")
    return np.frombuffer(data, _STL, n, 84)["v"].astype(np.float64)


def write_stl(path: Path, tris: np.ndarray, header: str) -> None:
    """Binary STL with facet normals (right-hand rule, as the input's winding)."""
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    rec = np.zeros(len(tris), _STL)
    rec["n"], rec["v"] = n, tris
    path.write_bytes(header.encode()[:80].ljust(80, b" ") + np.int32(len(tris)).tobytes() + rec.tobytes())


def decimate(tris: np.ndarray, keep: float, weld_mm: float) -> np.ndarray:
    """The triangles after welding the vertices that fall in one ``weld_mm`` grid cell (the first
    one stays; slivers and sub-millimetre steps, which block edge collapses, disappear) and
    collapsing edges down to ``keep`` of the input's triangle count."""
    if keep >= 1.0:
        return tris
    import fast_simplification

    V = tris.reshape(-1, 3)
    _, first, inv = np.unique(np.round(V / weld_mm), axis=0, return_index=True, return_inverse=True)
    faces = inv.reshape(-1, 3)
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    reduction = max(0.0, 1.0 - keep * len(tris) / len(faces))
    p2, f2 = fast_simplification.simplify(V[first], faces, target_reduction=reduction)
    return p2[f2]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("vendor_git_dir")
    ap.add_argument("--keep", type=float, default=0.1, help="fraction of the triangles kept (1: all)")
    ap.add_argument("--weld-mm", type=float, default=0.5, help="vertex welding grid before decimation (mm)")
    a = ap.parse_args(argv)
    tube = int(re.search(rb'<triangles material="[^"]*" count="(\d+)"', _git_show(a.vendor_git_dir, DAE_2_1)).group(1))
    for name in MESHES:
        tris = read_stl(_git_show(a.vendor_git_dir, f"{ASSETS}/A0509_{name}.stl"))
        parts = {name: tris} if name != "2_1" else {"2_1": tris[:tube], "2_1_mark": tris[tube:]}
        for part, t in parts.items():
            out = decimate(t, a.keep, a.weld_mm)
            write_stl(OUT / f"A0509_{part}.stl", out, f"Doosan A0509_{name} (doosan-robot2 ec92425, BSD-3-Clause), mm")
            print(f"A0509_{part}: {len(t)} -> {len(out)} triangles")
    return 0


if __name__ == "__main__":
    sys.exit(main())
