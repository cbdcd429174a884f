"""The servo-method protocol: what a method is, what its servo returns, how options are checked.

A method bundles the four choices of a direct visual servo: the feature s (and so e = s - s*), its
interaction matrix L (transposed, rig frame), the per-row residual weighting and the solver step
(twin.control.solve_twist: GN or LM from ControlConfig). Built-ins and plug-ins implement the same
two protocols, :class:`Method` and :class:`Servo`; :func:`check_method` checks an object against
them (as Gymnasium's env checker does for environments).

This module imports no PyBullet (numeric core).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, is_dataclass
from typing import Mapping, Protocol, Sequence, runtime_checkable

import numpy as np

from twin.validate import from_mapping, show
from twin.control import ControlConfig, ControlStep, condition_number, solve_twist
from twin.photometric import FeatureConfig


@dataclass(frozen=True)
class Linearization:
    """A servo's feature and interaction matrix at one acquisition, for tests and diagnostics.

    Attributes:
        s: (N,) the feature at the acquisition.
        LT: (6, N) float32, L transposed in the rig frame, evaluated at this acquisition (whatever
            ControlConfig.L_at says), so that ds = L v_rig dt.
        weights: None, or (N,) the diagonal of W the step would use (H = L^T W L, g = L^T W e).
    """

    s: np.ndarray
    LT: np.ndarray
    weights: np.ndarray | None = None


@runtime_checkable
class Servo(Protocol):
    """A built control law holding its desired acquisition (and any state, e.g. a schedule)."""

    def step(self, images: Sequence[np.ndarray], ranges: Sequence[np.ndarray] | None = None,
             exclude: Sequence[np.ndarray | None] | None = None) -> ControlStep:
        """One iteration from the full (c1, c2) acquisition (unused lenses may be blank); returns
        v_rig (rig frame), e, cost = ||e||^2, cond(L), timings_ms {'feature_L', 'solve'} and extra.

        ``exclude`` (per lens (H, W) bool, or None): pixels to leave out of s and L -- the arm's own
        links with ``feature.self_mask`` (the loop passes it only when there are such pixels);
        :func:`twin.photometric.keep_images` grows it by the filters' reach. Their values must not
        change the twist (tests/test_self_mask.py holds every built-in to that).

        Raises:
            twin.control.DegenerateInteraction: no safe twist exists.
        """
        ...

    def linearize(self, images: Sequence[np.ndarray], ranges: Sequence[np.ndarray] | None = None) -> Linearization:
        """s, L (at these images) and the row weights, without changing the servo's state."""
        ...


@runtime_checkable
class Method(Protocol):
    """A registered servo method.

    Attributes:
        name: registry key (lower case, '-' separated).
        lenses: lenses it uses, (0, 1), (0,) or (1,); the others may be left unrendered.
        needs_ranges: True if step() needs the renderer's range maps.
        Options: frozen dataclass of its options (defaults for all fields; __post_init__ raises
            ValueError("<field>: expected ..., got ...")).
        summary: one line for listings.
    """

    name: str
    lenses: tuple
    needs_ranges: bool
    Options: type
    summary: str

    def build(self, cameras, T_rig_lenses, desired_images, feature: FeatureConfig, control: ControlConfig,
              options=None, desired_ranges=None) -> Servo:
        """A servo for the desired acquisition (full (c1, c2) pair of images)."""
        ...


@dataclass(frozen=True)
class NoOptions:
    """A method without options."""


# --- options ------------------------------------------------------------------------------------


def make_options(method: Method, options=None, source: str | None = None, section: str = "options",
                 error: type[Exception] = ValueError):
    """``method.Options`` from None (defaults), a mapping of field values, or an instance.

    A mapping is checked by :func:`twin.validate.from_mapping` (types, unknown fields, the class's
    own range checks), errors naming ``source`` (default: the method) and ``section``.

    Raises:
        ``error`` (a ValueError by default): an unknown field or a bad value.
    """
    cls = method.Options
    if options is None:
        return cls()
    if isinstance(options, cls):
        return options
    if not isinstance(options, Mapping):
        raise error(f"options of method '{method.name}': expected a mapping or {cls.__name__}, got {show(options)}")
    return from_mapping(cls, dict(options), source=source or f"method '{method.name}'", section=section, error=error)


def check_method(method) -> None:
    """Raise TypeError if ``method`` does not implement :class:`Method` (attributes and types)."""
    missing = [a for a in ("name", "lenses", "needs_ranges", "Options", "summary", "build") if not hasattr(method, a)]
    if missing:
        raise TypeError(f"not a twin method: missing {', '.join(missing)}")
    name = method.name
    if not (isinstance(name, str) and name and name == name.strip().lower() and " " not in name):
        raise TypeError(f"method name: expected a non-empty lower-case name without spaces, got {name!r}")
    if tuple(method.lenses) not in ((0, 1), (0,), (1,)):
        raise TypeError(f"method '{name}': lenses: expected (0, 1), (0,) or (1,), got {method.lenses!r}")
    if not isinstance(method.needs_ranges, bool):
        raise TypeError(f"method '{name}': needs_ranges: expected a bool, got {method.needs_ranges!r}")
    if not (isinstance(method.Options, type) and is_dataclass(method.Options)
            and method.Options.__dataclass_params__.frozen):
        raise TypeError(f"method '{name}': Options: expected a frozen dataclass")
    try:
        method.Options()
    except Exception as exc:  # noqa: BLE001 - any failure means the defaults are unusable
        raise TypeError(f"method '{name}': Options() without arguments fails: {exc}") from None
    if not callable(method.build):
        raise TypeError(f"method '{name}': build is not callable")


# --- shared step machinery -----------------------------------------------------------------------


def solve_step(H, g, e, control: ControlConfig, n_rows, t0: float, t1: float, extra: dict | None = None,
               cost: float | None = None) -> ControlStep:
    """The solver half of a step: cond(L), the twist of ControlConfig's law (eq. 10) and the record.

    Args:
        H, g: (weighted) normal equations in the rig frame, float64.
        e: the error vector recorded in the step.
        n_rows: (effective) number of rows of L, for the texture-less test of solve_twist.
        t0, t1: perf_counter at the start of the step and after the feature and L.
        cost: ||e||^2 if already known.
    """
    cond = condition_number(H)
    v = solve_twist(H, g, control, n_rows=n_rows)
    if cost is None:
        cost = float(np.dot(e.astype(np.float64), e))
    t2 = time.perf_counter()
    return ControlStep(v_rig=v, e=e, cost=cost, cond=cond,
                       timings_ms={"feature_L": 1e3 * (t1 - t0), "solve": 1e3 * (t2 - t1)}, extra=extra or {})


def require_ranges(name: str, ranges, lenses) -> list:
    """The range maps of ``lenses`` from the full pair, or ValueError naming the method."""
    if ranges is None or any(ranges[i] is None for i in lenses):
        raise ValueError(f"method '{name}' needs the range maps of lenses {tuple(lenses)} (needs_ranges is True)")
    return [ranges[i] for i in lenses]


__all__ = ["Linearization", "Method", "NoOptions", "Servo", "check_method", "make_options", "require_ranges",
           "solve_step"]
