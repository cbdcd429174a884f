"""The numeric core imports no PyBullet."""

import subprocess
import sys

CORE = ["twin.camera", "twin.calib", "twin.geometry", "twin.photometric", "twin.control", "twin.analytic"]


def test_core_does_not_import_pybullet():
    code = "import sys\n" + "".join(f"import {m}\n" for m in CORE) + "assert 'pybullet' not in sys.modules, 'pybullet imported'\n"
    subprocess.run([sys.executable, "-c", code], check=True)
