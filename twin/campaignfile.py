"""Campaign files (``runs/sim/*.yaml``): the paper's simulation protocol as a validated, frozen
:class:`CampaignSpec`. ``runs/sim/table1.yaml`` is the commented example of every field; the
expansion into runs is :func:`twin.apps.campaign.expand`.

Every error is a :class:`CampaignError` naming the file, the field and what was expected; the
``run`` section holds run-file sections and is checked by :func:`twin.runfile.parse_run`, with its
errors reported as ``run.<field>``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from twin.photometric import METHODS
from twin.resources import locate
from twin.runfile import (SCENES, RunFileError, RunSpec, input_digests, parse_method_options, parse_methods,
                          parse_run)
from twin.uncertainty import Prior, Unknown, Unknowns, parse_unknowns
from twin.validate import FieldError, InputError, choice, from_mapping, keys, located, mapping, number, text, vector
from twin.yamlio import read_yaml

#: bump when the expansion algorithm changes (part of the config hash: old results are not resumed).
SAMPLER_VERSION = "twin-campaign-sampler/2"
#: Table I values as printed in the paper: CS (%), TL, TA, CN (see twin/apps/table.py on units).
PAPER_METRICS = ("cs", "tl", "ta", "cn")
#: Run-file sections a campaign's ``run`` may hold (``calib`` is the run file's camera.calib).
RUN_SECTIONS = ("camera", "feature", "control", "loop", "render", "safety", "sensor", "calib")
#: The unknown of a campaign ensemble that is not a run-file field: the seed of the pose sampling.
POSE_SEED = "campaign.seed"
#: Scene parameters a campaign's unknowns may set: they change how the scene looks, not where its
#: bodies are (the pose sampling sees the scene file's geometry).
CAMPAIGN_SCENE_PARAMS = ("texture_scale", "texture_detail")


class CampaignError(InputError):
    """A malformed campaign file or an impossible sampling; the message names the file and field."""


def _range(v, fld, lo=0.0, hi=None):
    a, b = vector(v, fld, 2, lo=lo, hi=hi)
    if b < a:
        raise FieldError(fld, "[low, high] with low <= high", list(v))
    return (a, b)


@dataclass(frozen=True)
class PoseSampling:
    """How desired poses and start poses are drawn (see :mod:`twin.apps.campaign`).

    Attributes:
        height_m: range of the rig origin's height (world z) of desired poses (m).
        clearance_m: desired pose: the whole camera (rig origin, body, lenses) this far from every
            obstacle (m).
        start_clearance_m: start pose: the whole camera this far from every obstacle, the rig origin
            inside the scene's bounds (m).
        path_clearance_m: and the rig origin's straight line start -> desired this far (m); None:
            not checked.
        min_separation_m: desired poses at least this far apart (m).
        yaw_deg: range of the yaw about world z (deg).
        roll_pitch_deg: roll and pitch uniform in +- this (deg).
        max_tries: draws before a pose is declared impossible.
    """

    height_m: tuple[float, float] = (1.0, 1.6)
    clearance_m: float = 0.5
    start_clearance_m: float = 0.3
    path_clearance_m: float | None = None
    min_separation_m: float = 0.0
    yaw_deg: tuple[float, float] = (-180.0, 180.0)
    roll_pitch_deg: float = 5.0
    max_tries: int = 20000

    def __post_init__(self):
        def put(name, v):
            object.__setattr__(self, name, v)

        put("height_m", _range(self.height_m, "height_m", lo=-100.0, hi=100.0))
        put("yaw_deg", _range(self.yaw_deg, "yaw_deg", lo=-180.0, hi=180.0))
        for k in ("clearance_m", "start_clearance_m", "min_separation_m"):
            put(k, number(getattr(self, k), k, lo=0.0, hi=10.0, unit="m"))
        if self.path_clearance_m is not None:
            put("path_clearance_m", number(self.path_clearance_m, "path_clearance_m", lo=0.0, hi=10.0, unit="m"))
        put("roll_pitch_deg", number(self.roll_pitch_deg, "roll_pitch_deg", lo=0.0, hi=90.0, unit="deg"))
        put("max_tries", number(self.max_tries, "max_tries", lo=1, hi=1_000_000, integer=True))


@dataclass(frozen=True)
class Difficulty:
    """d_k: each |t_i| in t_range_m and each |θu_i| in r_range_deg, random signs."""

    name: str
    t_range_m: tuple
    r_range_deg: tuple


@dataclass(frozen=True)
class CampaignSpec:
    """A validated campaign file.

    Attributes:
        name: the campaign's name (it prefixes the run names).
        scene, scene_seed: where the rig flies.
        n_poses: desired poses; seed: the one generator's seed.
        poses: :class:`PoseSampling`; difficulties: d1..dK; methods: servo methods.
        run: the run-file sections every run shares (plain data, hashed).
        title: free text; paper: Table I as printed (method -> d_k -> {cs, tl, ta, cn}).
        source: the file.
    """

    name: str
    scene: str
    scene_seed: int
    n_poses: int
    seed: int
    poses: PoseSampling
    difficulties: tuple  # of Difficulty, d1..dK
    methods: tuple
    run: dict  # base run settings (camera, feature, control, loop, render, safety, sensor, calib)
    title: str = ""
    method_options: dict = field(default_factory=dict)  # method -> its options (plain data, as in the file)
    paper: dict = field(default_factory=dict)  # method -> d_k -> {cs, tl, ta, cn} as printed in Table I
    uncertain: Unknowns = Unknowns()  # run-file paths, and campaign.seed (the pose seed)
    source: str = ""

    def ensemble_unknowns(self) -> Unknowns:
        """The unknowns ``--ensemble`` samples: the file's, or the pose seed alone."""
        return self.uncertain or Unknowns((Unknown(POSE_SEED, Prior("seed")),))

    def to_dict(self) -> dict:
        """Normalised, JSON-able form (the config hash is computed from it)."""
        return {
            "campaign": self.name, "title": self.title, "scene": {"name": self.scene, "seed": self.scene_seed},
            "n_poses": self.n_poses, "seed": self.seed,
            "poses": {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.poses.__dict__.items()},
            "difficulties": {d.name: {"t_range_m": list(d.t_range_m), "r_range_deg": list(d.r_range_deg)}
                             for d in self.difficulties},
            "methods": list(self.methods), "run": self.run, "paper": self.paper,
            **({"method_options": self.method_options} if self.method_options else {}),
            **({"uncertain": self.uncertain.to_doc()} if self.uncertain else {}),
        }


def parse_campaign(doc: Any, path="<campaign>") -> CampaignSpec:
    """Validate a campaign document (already YAML-loaded); errors name the file and the field."""
    try:
        keys(doc, "", ("campaign", "scene", "n_poses", "seed", "difficulties"), ("title", "poses", "methods", "run",
                                                                                  "paper", "method_options", "uncertain"))
        name = text(doc["campaign"], "campaign", max_len=48, allow_empty=False)
        if name.startswith(".") or not all(c.isalnum() or c in "._-" for c in name):
            raise FieldError("campaign", "a name of letters, digits, '.', '_' and '-' (it names the runs)", name)
        title = text(doc.get("title", ""), "title", max_len=300)
        sc = keys(doc["scene"], "scene", ("name",), ("seed",))
        choice(sc["name"], "scene.name", SCENES)
        scene_seed = number(sc.get("seed", 0), "scene.seed", lo=0, hi=2**31 - 1, integer=True)
        n_poses = number(doc["n_poses"], "n_poses", lo=1, hi=10_000, integer=True)
        seed = number(doc["seed"], "seed", lo=0, hi=2**63 - 1, integer=True)
        dd = doc["difficulties"]
        if not isinstance(dd, dict) or not dd or len(dd) > 20:
            raise FieldError("difficulties", "a mapping d1: {t_range_m, r_range_deg}, d2: ... (1..20 entries)", dd)
        diffs = []
        for i, (k, d) in enumerate(dd.items(), start=1):
            if k != f"d{i}":
                raise FieldError(f"difficulties.{k}" if isinstance(k, str) else "difficulties",
                                 f"the difficulties named d1, d2, ... in order (entry {i} is {k!r:.20})")
            keys(d, f"difficulties.{k}", ("t_range_m", "r_range_deg"))
            diffs.append(Difficulty(k, _range(d["t_range_m"], f"difficulties.{k}.t_range_m", hi=10.0),
                                    _range(d["r_range_deg"], f"difficulties.{k}.r_range_deg", hi=180.0)))
        run = keys(doc.get("run"), "run", (), RUN_SECTIONS)
        for k, v in run.items():
            if k == "calib":
                text(v, "run.calib", max_len=4096, allow_empty=False)
            else:
                mapping(v, f"run.{k}")
        run = json.loads(json.dumps(run))  # plain data (hashable as JSON)
        paper = {}
        for m, per in keys(doc.get("paper"), "paper", (), METHODS).items():
            paper[m] = {}
            for dk, vals in keys(per, f"paper.{m}", (), [d.name for d in diffs]).items():
                paper[m][dk] = {mk: number(v, f"paper.{m}.{dk}.{mk}", lo=0.0, hi=1e6)
                                for mk, v in keys(vals, f"paper.{m}.{dk}", (), PAPER_METRICS).items()}
    except FieldError as exc:
        raise located(CampaignError, path, exc.field, exc.detail) from None
    poses = from_mapping(PoseSampling, doc.get("poses"), source=path, section="poses", error=CampaignError)
    methods = parse_methods(path, doc, error=CampaignError)
    parse_method_options(path, doc, methods, error=CampaignError)
    method_options = json.loads(json.dumps(doc.get("method_options") or {}))
    spec = CampaignSpec(name=name, title=title, scene=sc["name"], scene_seed=scene_seed, n_poses=n_poses, seed=seed,
                        poses=poses, difficulties=tuple(diffs), methods=methods, run=run, paper=paper, source=str(path),
                        method_options=method_options)
    check = run_spec(spec, (0.0,) * 6, (0.0,) * 6, "check")  # validates the run settings now
    if doc.get("uncertain") is not None:
        spec = dataclasses.replace(spec, uncertain=_unknowns(doc["uncertain"], check, path))
    return spec


def _unknowns(doc, check: RunSpec, path) -> Unknowns:
    """A campaign's ``uncertain:``: run-file field paths (every run of a sample gets the sample's
    values) and ``campaign.seed``, the pose seed (a seed, or integers)."""
    def pose_seed(prior):
        ok = prior.kind == "seed" or (prior.kind == "integer" and prior.args[0] >= 0) or (
            prior.kind == "choice" and all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 2**63
                                           for v in prior.args))
        if not ok:
            raise FieldError(f"uncertain.{POSE_SEED}", "seed, or integers >= 0 (integer: [a, b] or a choice of them)",
                             prior.to_doc())

    def run_check(changes):
        for k in changes:
            if k.startswith("campaign."):
                raise CampaignError(f"{path}: field '{k}': expected {POSE_SEED} (the pose seed) or a run-file field")
            if k.startswith("scene.params.") and k.split(".")[2] not in CAMPAIGN_SCENE_PARAMS:
                raise CampaignError(f"{path}: field '{k}': expected one of scene.params.{', scene.params.'.join(CAMPAIGN_SCENE_PARAMS)} "
                                    f"in a campaign (the pose sampling sees the scene file's geometry)")
            if k == "scene.params":
                raise CampaignError(f"{path}: field '{k}': expected a single scene parameter (scene.params.<name>)")
            if k.split(".")[0] in ("plant", "displacement", "events"):
                raise CampaignError(f"{path}: field '{k}': expected a field the campaign does not set per run "
                                    f"(plant and displacement come from the pose sampling)")
        return check.with_fields(changes, str(path))

    return parse_unknowns(doc, source=path, error=CampaignError, check=run_check, reserved={POSE_SEED: pose_seed})


def load_campaign(path) -> CampaignSpec:
    """Read and validate a campaign file."""
    path = locate(path)
    return parse_campaign(read_yaml(path, "campaign file", CampaignError), path)


def run_spec(spec: CampaignSpec, desired, displacement, run_id: str, width: int | None = None) -> RunSpec:
    """The RunSpec of one campaign run: the campaign's ``run`` settings, plant 'free' at the desired
    pose (t, θu), the displacement; validated by :func:`twin.runfile.parse_run` (its errors are
    reported against the campaign file's ``run.*`` fields)."""
    run = spec.run
    cam = dict(run.get("camera", {}) or {})
    if width is not None:
        cam["width"] = int(width)
    if run.get("calib") is not None:
        cam["calib"] = run["calib"]
    doc = {
        "experiment": f"{spec.name}-{run_id}",
        "title": f"{spec.name} {run_id}",
        "scene": {"name": spec.scene, "seed": spec.scene_seed},
        "plant": {"kind": "free", "desired_pose": {"t_m": list(desired[:3]), "thetau_deg": list(desired[3:])}},
        "displacement": {"t_m": list(displacement[:3]), "thetau_deg": list(displacement[3:])},
        "methods": list(spec.methods),
        "method_options": spec.method_options,
        "camera": cam,
        "seed": spec.seed,
    }
    for k in ("feature", "control", "loop", "render", "safety", "sensor"):
        if run.get(k) is not None:
            doc[k] = run[k]
    try:
        return parse_run(doc, spec.source)
    except RunFileError as exc:
        msg = str(exc)
        pre = f"{spec.source}: field '"
        if msg.startswith(pre):  # the run settings live under run.* (camera.calib is run.calib)
            rest = msg[len(pre):]
            rest = rest.replace("camera.calib", "calib", 1) if rest.startswith("camera.calib") else rest
            msg = f"{pre}run.{rest}"
        raise CampaignError(msg) from None


def config_hash(spec: CampaignSpec, width: int | None = None) -> str:
    """sha256 of everything that determines the runs (not the title, the paper's values or the
    unknowns, which only ``--ensemble`` samples; the ``--width`` override is included; ``--limit``
    is not: it only selects a prefix), with the contents of the files the runs read
    (:func:`twin.runfile.input_digests`: calibration, scene files)."""
    d = spec.to_dict()
    d.pop("title")
    d.pop("paper")
    d.pop("uncertain", None)
    d["width_override"] = width
    d["sampler"] = SAMPLER_VERSION
    d["inputs"] = input_digests(spec.run.get("calib"), spec.scene, arm=False)   # campaigns fly a free rig
    return hashlib.sha256(json.dumps(d, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
