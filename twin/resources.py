"""Where the shipped data lives: the robot model (``robots/``), the rig calibration (``calib/``) and
the run and campaign files (``runs/``).

In a source checkout (or an editable install) they are the repository's top-level directories. A
wheel carries a copy of each inside the package, ``twin/_shipped/<name>/`` (``pyproject.toml`` maps
the top-level directories there when it builds), so an installed twin finds them from any working
directory.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

#: The shipped data directories: top-level in the repository, under ``twin/_shipped/`` in a wheel.
SHIPPED = ("robots", "calib", "runs")
#: The A0509 model inside the robots directory.
URDF_RELATIVE = Path("a0509") / "a0509.urdf"
#: The package directory a wheel puts them in (relative to ``twin/``).
INSTALLED = "_shipped"


def source_root() -> Path | None:
    """The checkout that holds this ``twin`` package (the directory with ``pyproject.toml`` beside
    ``twin/``), or None for an installed package."""
    root = Path(__file__).resolve().parent.parent
    return root if (root / "pyproject.toml").is_file() else None


def installed_root() -> Path:
    """``twin/_shipped`` of the imported package (it exists in an installed wheel only)."""
    return Path(str(resources.files("twin").joinpath(INSTALLED)))


def shipped_dir(name: str) -> Path:
    """The directory ``name`` (one of :data:`SHIPPED`): the checkout's top-level one when running
    from a checkout, else the installed package's copy.

    Raises:
        ValueError: ``name`` is not a shipped directory.
        FileNotFoundError: naming every path that was tried.
    """
    if name not in SHIPPED:
        raise ValueError(f"shipped directory: expected one of {', '.join(SHIPPED)}, got {name!r}")
    tried = []
    root = source_root()
    if root is not None:
        if (root / name).is_dir():
            return root / name
        tried.append(str(root / name))
    cand = installed_root() / name
    if cand.is_dir():
        return cand
    tried.append(str(cand))
    raise FileNotFoundError(f"shipped directory {name!r} not found; tried: " + "; ".join(tried))


def robots_dir() -> Path:
    """The directory holding ``a0509/a0509.urdf``: the environment variable ``TWIN_ROBOTS_DIR``, else
    the shipped ``robots/`` (:func:`shipped_dir`).

    Raises:
        FileNotFoundError: naming every path that was tried.
    """
    tried = []
    env = os.environ.get("TWIN_ROBOTS_DIR")
    if env:
        cand = Path(env).expanduser()
        if (cand / URDF_RELATIVE).is_file():
            return cand
        tried.append(f"{cand / URDF_RELATIVE} (from TWIN_ROBOTS_DIR)")
    try:
        cand = shipped_dir("robots")
    except FileNotFoundError as exc:
        tried.append(str(exc))
    else:
        if (cand / URDF_RELATIVE).is_file():
            return cand
        tried.append(str(cand / URDF_RELATIVE))
    raise FileNotFoundError(
        "A0509 URDF not found; tried: " + "; ".join(tried)
        + ". Set TWIN_ROBOTS_DIR to the directory that holds a0509/a0509.urdf.")


def locate(path) -> Path:
    """A file path as given, or, for a relative path that does not exist from the working directory
    and starts with a shipped directory (``runs/real/exp1.yaml``, ``calib/insta360_one_x2.yaml``),
    the shipped copy of that file when it exists. Anything else comes back unchanged, so the
    reader's error names the path the user gave."""
    p = Path(path).expanduser()
    if p.is_absolute() or p.exists() or not p.parts or p.parts[0] not in SHIPPED:
        return p
    try:
        cand = shipped_dir(p.parts[0]).joinpath(*p.parts[1:])
    except FileNotFoundError:
        return p
    return cand if cand.exists() else p


__all__ = ["SHIPPED", "URDF_RELATIVE", "source_root", "installed_root", "shipped_dir", "robots_dir", "locate"]
