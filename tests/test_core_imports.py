"""The numeric core imports no PyBullet."""

import subprocess
import sys

CORE = ["twin.camera", "twin.calib", "twin.geometry", "twin.photometric", "twin.control", "twin.analytic",
        "twin.methods", "twin.methods.base", "twin.methods.paper", "twin.methods.robust", "twin.methods.depth",
        "twin.methods.pgm"]


def test_core_does_not_import_pybullet():
    code = "import sys\n" + "".join(f"import {m}\n" for m in CORE) + "assert 'pybullet' not in sys.modules, 'pybullet imported'\n"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_nothing_above_the_world_layer_imports_pybullet():
    """Only twin/world/ talks to PyBullet; everything above asks its named methods."""
    import pathlib
    import re

    root = pathlib.Path(__file__).resolve().parent.parent / "twin"
    offenders = [str(f.relative_to(root)) for f in root.rglob("*.py")
                 if "world" not in f.relative_to(root).parts
                 and re.search(r"^\s*(import pybullet|from pybullet)", f.read_text(), re.M)]
    assert offenders == []
