"""The wheel's packages: ``twin*`` from the source tree, and the repository's top-level data
directories (robots/, calib/, runs/) mapped to ``twin/_shipped/<name>/`` so that an installed twin
carries them (:mod:`twin.resources` finds them there; in a checkout it reads the top-level ones).

pyproject.toml holds the project metadata; a mapping of directories outside ``twin/`` into the
package needs ``package_dir`` with a computed package list, which is why it is here.
"""

from pathlib import Path

from setuptools import find_namespace_packages, setup

SHIPPED = ("robots", "calib", "runs")
#: Files of the data trees: URDF and meshes, YAML, the vendor's licence, READMEs and the mesh script.
DATA = ("*.urdf", "*.yaml", "*.stl", "*.STL", "*.obj", "*.mtl", "*.dae", "*.png", "*.jpg", "*.md", "LICENSE*",
        "*.txt", "*.py")


def shipped_packages():
    """{package: directory} for every directory of the data trees (each becomes a data package)."""
    out = {}
    for top in SHIPPED:
        for d in [Path(top), *sorted(p for p in Path(top).rglob("*") if p.is_dir() and p.name != "__pycache__")]:
            out[".".join(("twin", "_shipped", *d.parts))] = d.as_posix()
    return out


shipped = shipped_packages()
setup(
    packages=find_namespace_packages(include=["twin", "twin.*"], exclude=["*.__pycache__"]) + list(shipped),
    package_dir=shipped,
    package_data={"twin": ["data/*.yaml", "data/**/*.yaml"], **{pkg: list(DATA) for pkg in shipped}},
)
