"""What the twin does not know: priors over run-file fields (a run or campaign file's ``uncertain:``
section), their seeded sample design, and the statistics that summarise outcomes over the samples.

Syntax (each key a run-file field path as :meth:`twin.runfile.RunSpec.with_fields` takes it,
``.N`` indexing a list; each value one prior)::

    uncertain:
      sensor.vignetting_strength: {uniform: [0.0, 0.6]}          # float, uniform on [a, b]
      events.0.iteration: {integer: [100, 125]}                  # integer, uniform on a..b
      sensor.ae_time_constant_s: {normal: {mean: 0.4, std: 0.15, clip: [0.1, 1.0]}}
      plant.desired_joints_deg: {choice: [[...6 deg...], [...]]}  # one of the values, equally likely
      scene.seed: seed                                           # an integer seed per sample

``normal`` with ``clip`` is the normal truncated to [lo, hi] (drawn by the inverse CDF over the
kept range: no probability piles up at the ends).

Design: a scrambled Sobol sequence (:class:`scipy.stats.qmc.Sobol`), one dimension per unknown
that is not a seed, in file order; point k of the sequence is sample k. Why Sobol rather than a
Latin hypercube: with K = 2^m points every unknown's range is cut into K equal strata holding one
point each (as a Latin hypercube does) and every pair of unknowns is also well spread; and the
first K points do not depend on K, so an ensemble of K samples is the prefix of one of 2K (an
ensemble grows without redrawing what already ran). K not a power of two keeps the prefix
property but loses the exact balance. Seeds do not take a dimension: each seed unknown has its own
``PCG64`` stream from ``SeedSequence([ensemble seed, crc32(path)])``, also prefix-stable.
Same priors + same ensemble seed -> the same samples.
"""

from __future__ import annotations

import copy
import math
import re
import warnings
import zlib
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from twin.validate import FieldError, InputError, is_number, located, mapping, number, sequence, show

#: Bump when the design changes (part of every ensemble's config hash: old results are not resumed).
DESIGN_VERSION = "twin-ensemble-sobol/1"
KINDS = ("uniform", "integer", "normal", "choice", "seed")
#: Seeds are drawn in [0, SEED_MAX].
SEED_MAX = 2**31 - 1
MAX_UNKNOWNS = 64
MAX_CHOICES = 100
#: Run-file sections no prior may cover (what a run is, not what it does not know).
FIXED_SECTIONS = ("experiment", "title", "methods", "method_options", "paper", "cell", "uncertain")
_PATH = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.([A-Za-z_][A-Za-z0-9_]*|[0-9]+))*$")
#: z of a two-sided 95 % interval.
Z95 = 1.959963984540054


def _plain(v, field: str, depth: int = 0):
    """A choice value as plain data (numbers, strings, bools, null, lists and mappings of them)."""
    if depth > 4:
        raise FieldError(field, "plain values nested at most 4 deep")
    if v is None or isinstance(v, (bool, str)) or is_number(v):
        if is_number(v) and not math.isfinite(float(v)):
            raise FieldError(field, "finite numbers", v)
        return v
    if isinstance(v, (list, tuple)):
        return [_plain(x, f"{field}[{i}]", depth + 1) for i, x in enumerate(v)]
    if isinstance(v, dict):
        return {str(k): _plain(x, f"{field}.{k}", depth + 1) for k, x in mapping(v, field).items()}
    raise FieldError(field, "numbers, strings, true/false, null or lists of them", v)


@dataclass(frozen=True)
class Prior:
    """One prior. ``args``: uniform / integer (lo, hi); normal (mean, std, lo, hi) with lo / hi
    None when unclipped; choice: the values; seed: ()."""

    kind: str
    args: tuple = ()

    @property
    def has_dimension(self) -> bool:
        """Does it take a dimension of the design (all but seeds)?"""
        return self.kind != "seed"

    def value(self, u: float):
        """The value at design coordinate u in [0, 1)."""
        u = min(max(float(u), 1e-12), 1.0 - 1e-12)
        k, a = self.kind, self.args
        if k == "uniform":
            return float(a[0] + u * (a[1] - a[0]))
        if k == "integer":
            return int(min(a[1], a[0] + math.floor(u * (a[1] - a[0] + 1))))
        if k == "normal":
            from scipy.stats import norm

            mean, std, lo, hi = a
            plo = 0.0 if lo is None else norm.cdf((lo - mean) / std)
            phi = 1.0 if hi is None else norm.cdf((hi - mean) / std)
            x = float(mean + std * norm.ppf(plo + u * (phi - plo)))
            return x if lo is None else min(max(x, lo), hi)
        if k == "choice":
            return copy.deepcopy(a[min(len(a) - 1, int(math.floor(u * len(a))))])
        raise ValueError(f"a seed prior has no design coordinate ({k})")

    def extremes(self) -> list:
        """Values that bound what the prior can give (every value for a choice), and one inside a
        continuous prior (not a whole number): checking these checks the prior's whole support
        against the run file's field ranges and types."""
        k, a = self.kind, self.args
        inside = 1.0 / math.pi
        if k == "integer":
            return [a[0], a[1]] if a[0] != a[1] else [a[0]]
        if k == "uniform":
            return [a[0], a[1], self.value(inside)]
        if k == "normal":
            mean, std, lo, hi = a
            return [lo if lo is not None else mean - 8 * std, hi if hi is not None else mean + 8 * std,
                    self.value(inside)]
        if k == "choice":
            return [copy.deepcopy(v) for v in a]
        return [0, SEED_MAX]

    def to_doc(self):
        """The prior as its file form."""
        k, a = self.kind, self.args
        if k == "seed":
            return "seed"
        if k == "normal":
            d = {"mean": a[0], "std": a[1]}
            if a[2] is not None:
                d["clip"] = [a[2], a[3]]
            return {"normal": d}
        if k == "choice":
            return {"choice": copy.deepcopy(list(a))}
        return {k: [a[0], a[1]]}

    def describe(self) -> str:
        """One short line: 'uniform [0, 0.6]', 'choice of 5', ..."""
        k, a = self.kind, self.args
        if k == "uniform":
            return f"uniform [{a[0]:g}, {a[1]:g}]"
        if k == "integer":
            return f"integer {show(a[0], 24)}..{show(a[1], 24)}"
        if k == "normal":
            return f"normal {a[0]:g} ± {a[1]:g}" + (f", in [{a[2]:g}, {a[3]:g}]" if a[2] is not None else "")
        if k == "choice":
            return f"choice of {len(a)}"
        return "seed"


def parse_prior(doc, field: str) -> Prior:
    """A prior from its file form (FieldError naming ``field``)."""
    want = ("'seed' or a mapping with one of uniform: [a, b], integer: [a, b], normal: {mean, std, clip}, "
            "choice: [...]")
    if doc == "seed":
        return Prior("seed")
    if not isinstance(doc, dict) or len(doc) != 1 or next(iter(doc)) not in KINDS[:-1]:
        raise FieldError(field, want, doc)
    kind, v = next(iter(doc.items()))
    f = f"{field}.{kind}"
    if kind in ("uniform", "integer"):
        integer = kind == "integer"
        if isinstance(v, (str, bytes, dict)) or not hasattr(v, "__len__") or len(v) != 2:
            raise FieldError(f, "[low, high]", v)
        lo = number(v[0], f"{f}[0]", integer=integer)
        hi = number(v[1], f"{f}[1]", integer=integer)
        if hi < lo or (not integer and hi == lo):
            raise FieldError(f, "[low, high] with low < high" if not integer else "[low, high] with low <= high", v)
        return Prior(kind, (lo, hi))
    if kind == "normal":
        if not isinstance(v, dict):
            raise FieldError(f, "a mapping {mean, std, clip: [lo, hi]}", v)
        for k in v:
            if k not in ("mean", "std", "clip"):
                raise FieldError(f"{f}.{k}", "one of the fields mean, std, clip (unknown field)")
        for k in ("mean", "std"):
            if k not in v:
                raise FieldError(f"{f}.{k}", "this field (it is missing)")
        mean = number(v["mean"], f"{f}.mean")
        std = number(v["std"], f"{f}.std", lo=0.0, lo_open=True)
        lo = hi = None
        if v.get("clip") is not None:
            c = v["clip"]
            if isinstance(c, (str, bytes, dict)) or not hasattr(c, "__len__") or len(c) != 2:
                raise FieldError(f"{f}.clip", "[low, high]", c)
            lo, hi = number(c[0], f"{f}.clip[0]"), number(c[1], f"{f}.clip[1]")
            from scipy.stats import norm

            if hi <= lo:
                raise FieldError(f"{f}.clip", "[low, high] with low < high", c)
            if norm.cdf((hi - mean) / std) - norm.cdf((lo - mean) / std) < 1e-9:
                raise FieldError(f"{f}.clip", f"a range holding some of the normal's mass (mean {mean:g}, std {std:g})", c)
        return Prior("normal", (mean, std, lo, hi))
    values = sequence(v, f, min_len=1, max_len=MAX_CHOICES)
    return Prior("choice", tuple(_plain(x, f"{f}[{i}]") for i, x in enumerate(values)))


@dataclass(frozen=True)
class Unknown:
    """A run-file field the twin does not know, and its prior."""

    path: str
    prior: Prior


@dataclass(frozen=True)
class Sample:
    """Sample ``index`` (0-based) of a design: ``values`` {path: value} for the run, ``units`` {path:
    design coordinate in [0, 1)} of the unknowns that take a dimension."""

    index: int
    values: dict
    units: dict


@dataclass(frozen=True)
class Unknowns:
    """The unknowns of a file, in file order."""

    items: tuple = ()

    def __bool__(self) -> bool:
        return bool(self.items)

    def __len__(self) -> int:
        return len(self.items)

    @property
    def paths(self) -> tuple:
        return tuple(u.path for u in self.items)

    def get(self, path: str) -> Unknown | None:
        return next((u for u in self.items if u.path == path), None)

    def without(self, *paths) -> "Unknowns":
        return Unknowns(tuple(u for u in self.items if u.path not in paths))

    def to_doc(self) -> dict:
        return {u.path: u.prior.to_doc() for u in self.items}

    def design(self, k: int, seed: int = 0) -> list[Sample]:
        """The first ``k`` samples of the design for ensemble seed ``seed`` (module docstring)."""
        from scipy.stats import qmc

        k = int(k)
        if k < 1:
            raise ValueError(f"k: expected a positive number of samples, got {k!r}")
        dims = [u for u in self.items if u.prior.has_dimension]
        pts = np.zeros((k, 0))
        if dims:
            eng = qmc.Sobol(d=len(dims), scramble=True,
                            rng=np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), 0]))))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # balance needs k = 2^m; the prefix is still right
                pts = eng.random(k)
        seeds = {u.path: np.random.Generator(np.random.PCG64(np.random.SeedSequence(
            [int(seed), 1, zlib.crc32(u.path.encode())]))).integers(0, SEED_MAX, size=k, endpoint=True)
            for u in self.items if not u.prior.has_dimension}
        out = []
        for i in range(k):
            values, units, j = {}, {}, 0
            for u in self.items:
                if u.prior.has_dimension:
                    units[u.path] = float(pts[i, j])
                    values[u.path] = u.prior.value(pts[i, j])
                    j += 1
                else:
                    values[u.path] = int(seeds[u.path][i])
            out.append(Sample(i, values, units))
        return out


def parse_unknowns(doc, *, source, section: str = "uncertain", error: type[Exception] = InputError,
                   check: Callable[[dict], Any] | None = None, reserved: dict | None = None) -> Unknowns:
    """Validate an ``uncertain:`` section.

    Args:
        doc: the section (a mapping path -> prior; None: no unknowns).
        source: the file, for messages.
        section: the section's field path in the file.
        error: the file's InputError subclass.
        check: ``check(changes)`` validates a run with ``changes`` {path: value} applied (raises an
            InputError naming the field); it sees both ends of every range, a value inside it and
            every choice (:func:`_check_values`).
        reserved: {path: check(prior) -> None or raises FieldError} for paths that are not run-file
            fields (a campaign's ``campaign.seed``).

    Raises:
        error: ``<source>: field '<section>.<path>': ...``, one line.
    """
    reserved = reserved or {}
    try:
        d = mapping(doc, section)
        if len(d) > MAX_UNKNOWNS:
            raise FieldError(section, f"at most {MAX_UNKNOWNS} unknowns", len(d))
    except FieldError as exc:
        raise located(error, source, exc.field, exc.detail) from None
    items = []
    for path, pdoc in d.items():
        fld = f"{section}.{path}"
        try:
            if not _PATH.match(path) or len(path) > 200:
                raise FieldError(fld, "a dotted run-file field path (section.field, .N for a list item)")
            head = path.split(".")[0]
            if head in FIXED_SECTIONS:
                raise FieldError(fld, f"a field the run does not fix ({head!r} says what the run is)")
            for other in items:
                if path.startswith(other.path + ".") or other.path.startswith(path + "."):
                    raise FieldError(fld, f"a field that {section}.{other.path} does not already cover")
            prior = parse_prior(pdoc, fld)
            if path in reserved:
                reserved[path](prior)
        except FieldError as exc:
            raise located(error, source, exc.field, exc.detail) from None
        items.append(Unknown(path, prior))
    unknowns = Unknowns(tuple(items))
    if check is not None:
        _check_values(unknowns, check, source, section, error, reserved)
    return unknowns


def _check_values(unknowns: Unknowns, check, source, section, error, reserved) -> None:
    """Every value that bounds a prior (:meth:`Prior.extremes`) validated as a run: run k sets each
    unknown to its k-th such value (cycling), so that max(#values) runs check them all and every
    run is a combination the design could draw; a refused run is then checked one unknown at a time
    to name the one at fault (or, if each alone passes, the combination)."""
    values = {u.path: u.prior.extremes() for u in unknowns.items if u.path not in reserved}
    if not values:
        return
    pre = f"{source}: "
    for k in range(max(len(v) for v in values.values())):
        changes = {p: v[k % len(v)] for p, v in values.items()}
        try:
            check(changes)
            continue
        except InputError as exc:
            joint = str(exc)
        for u in unknowns.items:
            for v in values.get(u.path, ()):
                try:
                    check({u.path: v})
                except InputError as exc:
                    msg = str(exc)
                    msg = msg[len(pre):] if msg.startswith(pre) else msg
                    raise located(error, source, f"{section}.{u.path}",
                                  f"{u.prior.describe()} gives {show(v, 40)}, which the run refuses: {msg}") from None
        joint = joint[len(pre):] if joint.startswith(pre) else joint
        raise located(error, source, section, f"the unknowns together make a run the file refuses: {joint}")


# ---------------------------------------------------------------------------------- statistics
def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a proportion k / n (95 % by default); (0, 1) when n = 0.

    ``(p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)``, p = k / n (Wilson 1927): unlike
    p -+ z sqrt(p(1-p)/n) it stays inside [0, 1] and is not empty at k = 0 or k = n.
    """
    if n <= 0:
        return 0.0, 1.0
    if not 0 <= k <= n:
        raise ValueError(f"k: expected 0..{n}, got {k}")
    p = k / n
    z2 = z * z
    den = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / den
    return (0.0 if k == 0 else max(0.0, centre - half)), (1.0 if k == n else min(1.0, centre + half))


def correlation_ratio(y, groups) -> float:
    """eta^2 = between-group variance / total variance of ``y`` (0 when y is constant): the share of
    y's variance the grouping explains, the binned estimate of a first-order sensitivity index."""
    y = np.asarray(y, float)
    g = np.asarray(groups)
    tot = float(((y - y.mean()) ** 2).sum())
    if y.size == 0 or tot <= 0:
        return 0.0
    between = 0.0
    for v in np.unique(g):
        m = g == v
        between += m.sum() * (y[m].mean() - y.mean()) ** 2
    return float(between / tot)


def permutation_p(y, groups, n_perm: int = 2000, seed: int = 0) -> float:
    """One-sided permutation p-value of :func:`correlation_ratio` (how often shuffled outcomes
    explain as much), with the (count + 1) / (n + 1) correction; 1 when y is constant. Seeded."""
    y = np.asarray(y, float)
    obs = correlation_ratio(y, groups)
    if obs <= 0:
        return 1.0
    rng = np.random.Generator(np.random.PCG64(seed))
    onehot = np.eye(len(np.unique(groups)))[np.unique(np.asarray(groups), return_inverse=True)[1]]
    counts = onehot.sum(axis=0)
    perms = np.stack([rng.permutation(y) for _ in range(n_perm)])
    m = y.mean()
    between = (((perms @ onehot) / counts - m) ** 2 * counts).sum(axis=1)
    eta2 = between / float(((y - m) ** 2).sum())
    return (int((eta2 >= obs - 1e-12).sum()) + 1) / (n_perm + 1)


__all__ = ["Prior", "Unknown", "Unknowns", "Sample", "parse_prior", "parse_unknowns", "wilson", "correlation_ratio",
           "permutation_p", "DESIGN_VERSION"]
