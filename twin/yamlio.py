"""Reading YAML documents (calibration, run, campaign files) with errors that name the file."""

from __future__ import annotations

from pathlib import Path

import yaml


def read_yaml(path, what: str, error: type[Exception] = ValueError):
    """The parsed YAML document of ``path``.

    Args:
        path: the file.
        what: what the file is, for the message ("calibration file", "run file", ...).
        error: the exception class to raise.

    Raises:
        error: the file cannot be read, or is not valid YAML (the message names the file).
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise error(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise error(f"{path}: not valid YAML: {exc}") from None
