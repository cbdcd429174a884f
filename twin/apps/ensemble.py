"""Ensembles: every (experiment, method) cell run over K samples of what the twin does not know.

``twin replay {1..6|all|PATH} --ensemble K`` samples each run file's ``uncertain:`` section
(:mod:`twin.uncertainty`) K times and runs every method of the file on every sample (the methods of
a sample share it: their outcomes are compared on the same unknowns). ``twin campaign FILE
--ensemble K`` does the same for a campaign (:func:`twin.apps.campaign.campaign_ensemble`): sample
k draws its own pose set (``campaign.seed``) and the file's other unknowns, and expands into the
whole campaign. Each run is an ordinary run
(``DIR/runs/<run id>/summary.json``, no recording unless ``--record``); every finished run is one
row of ``DIR/results.sqlite`` (:mod:`twin.campaign_store`, the campaign's engine
:func:`twin.apps.campaign.run_runs`: process pool or Ray, SIGINT / SIGTERM, ``--resume``).

Samples: one scrambled Sobol design (:func:`replay_design`, seeded by ``SeedSequence([S,
crc32('replay')])``'s first word, S the ensemble seed ``--seed``) lays every unknown on its own
dimension: first those of the cell files the run files name (``cell:``,
:class:`twin.runfile.CellSpec`: the camera, the sensor), once per cell file, then each run file's
own (its ``uncertain:``). Sample k of every experiment and method naming a cell file gets the
cell's k-th draw (one camera per sample); each experiment's own unknowns are drawn once per
(experiment, k) and shared by its methods. Prefix-stable in K. A run's ``unknowns`` hold both
(the cell's first); the meta's experiments list which are shared. A campaign's design uses S itself. Run order, sample-major so that a
partial ensemble covers every cell evenly::

    replay:   for k = 1..K: for each run file: for each method: run '<experiment>-k<k:03d>-<method>'
    campaign: for k = 1..K: the campaign of sample k, run 'k<k:03d>-p<p:02d>-d<d>-<method>'

K is not part of the config hash: the first K samples of a design do not depend on K, so
``--resume`` with a larger K adds samples to an ensemble and keeps every finished run.
"""

from __future__ import annotations

import hashlib
import json
import zlib
from pathlib import Path

import numpy as np

from twin.apps.campaign import (ENSEMBLE_VERSION, CampaignRun, EnsembleError, check_k, check_options, finish_ensemble,
                                interrupted_message, run_runs)
from twin.campaign_store import replay_run_id
from twin.runfile import CellSpec, RunSpec, load_run, spec_input_digests
from twin.uncertainty import DESIGN_VERSION, Unknown, Unknowns

#: How a replay ensemble lays its unknowns on the design (part of its config hash).
REPLAY_SCHEME = "joint-sobol/1"


def experiment_seed(seed: int, experiment: str) -> int:
    """The seed of a named design stream of an ensemble of seed ``seed`` (the replay design: 'replay')."""
    return int(np.random.SeedSequence([int(seed), zlib.crc32(experiment.encode())]).generate_state(1)[0])


def cell_key(cell: CellSpec) -> str:
    return str(Path(cell.source).resolve())


def replay_design(specs: list[RunSpec], k: int, seed: int) -> list[list[dict]]:
    """[sample][spec]: the unknowns' values of the first ``k`` samples of a replay ensemble.

    One scrambled Sobol design over every dimension (:meth:`twin.uncertainty.Unknowns.design`,
    ensemble seed :func:`experiment_seed` (S, 'replay')): first each cell file's unknowns (once per
    cell file, whichever run files name it), then each run file's own, each on its own dimensions.
    Separate designs would not do: the same dimension of two differently scrambled Sobol
    sequences puts the samples of one 1/8 stratum of one into one 1/8 stratum of the other (8 of 64
    bin pairs filled), so the designs' unknowns would be coupled. Seeds get their own streams, per
    experiment. Prefix-stable in k."""
    items, order = [], []
    for spec in specs:
        if spec.cell is not None and ("cell", cell_key(spec.cell)) not in order:
            order.append(("cell", cell_key(spec.cell)))
            items += [Unknown(f"{Path(spec.cell.source).name}/{u.path}", u.prior) for u in spec.cell.uncertain.items]
    for i, spec in enumerate(specs):
        items += [Unknown(f"{i}:{spec.experiment}/{u.path}", u.prior) for u in spec.uncertain.items]
    samples = Unknowns(tuple(items)).design(k, experiment_seed(seed, "replay"))
    out = []
    for smp in samples:
        row = []
        for i, spec in enumerate(specs):
            v = {}
            if spec.cell is not None:
                pre = f"{Path(spec.cell.source).name}/"
                v.update({u.path: smp.values[pre + u.path] for u in spec.cell.uncertain.items})
            v.update({u.path: smp.values[f"{i}:{spec.experiment}/{u.path}"] for u in spec.uncertain.items})
            row.append(v)
        out.append(row)
    return out


def expand_replay(specs: list[RunSpec], k: int, seed: int = 0, method: str = "all",
                  record: bool = False, shared: dict | None = None, first: int = 1) -> list[CampaignRun]:
    """The runs of a replay ensemble, in the module docstring's order.

    ``shared`` {cell key: [values of sample first .. first + k - 1]} replaces the cell files' draws
    (a calibration round's resampled cameras); ``first``: the number of the first sample (samples
    ``first`` .. ``first + k - 1``: the design's points of those numbers for everything else).
    """
    check_k(k)
    designs = []
    for spec in specs:
        if not spec.uncertain and spec.cell is None:
            raise EnsembleError(f"{spec.source}: field 'uncertain': expected the unknowns to sample (the run file "
                                f"declares none and names no cell file; docs/ensembles.md)")
        methods = spec.methods if method == "all" else (method,)
        designs.append((spec, spec.replace(uncertain=Unknowns(), cell=None), methods))
    design = replay_design(specs, k + first - 1, seed)
    runs: list[CampaignRun] = []
    for j in range(k):
        i = j + first - 1
        for n, (spec, base, methods) in enumerate(designs):
            values = dict(design[i][n])
            if shared is not None and spec.cell is not None:
                values.update(shared[cell_key(spec.cell)][j])
            run_spec = base.with_fields(values, spec.source)
            for m in methods:
                runs.append(CampaignRun(len(runs), replay_run_id(spec.experiment, i + 1, m), 1, "real", m, run_spec,
                                        sample=i + 1, experiment=spec.experiment, unknowns=values, record=record))
    return runs


def shared_paths(spec: RunSpec) -> list[str]:
    """The unknowns of ``spec`` that its cell file shares with the cell's other experiments."""
    return [] if spec.cell is None else list(spec.cell.uncertain.paths)


def all_unknowns(spec: RunSpec) -> Unknowns:
    """The cell file's unknowns, then the run file's own."""
    return Unknowns((spec.cell.uncertain.items if spec.cell is not None else ()) + spec.uncertain.items)


def run_doc(spec: RunSpec, method: str) -> dict:
    """The run file as the ensemble runs it (command-line changes applied, its own unknowns, the
    methods it runs; the cell file apart): what a calibration round reruns."""
    d = spec.replace(cell=None).to_doc()
    if method != "all":
        d["methods"] = [method]
    return d


def replay_hash(specs: list[RunSpec], seed: int, method: str) -> str:
    """sha256 of what determines a replay ensemble's runs (each run file as resolved, with its
    unknowns and the contents of the files it reads (:func:`twin.runfile.input_digests`); the
    seed; the method filter) -- not K, nor the titles or the paper's values."""
    docs = []
    for s in specs:
        d = s.to_doc()
        d.pop("title")
        d.pop("paper")
        d["inputs"] = spec_input_digests(s)
        if s.cell is not None:
            d["cell"] = {"file": Path(s.cell.source).name, "uncertain": s.cell.uncertain.to_doc()}
        docs.append(d)
    blob = {"kind": "replay-ensemble", "version": ENSEMBLE_VERSION, "design": DESIGN_VERSION, "scheme": REPLAY_SCHEME,
            "seed": int(seed),
            "method": method, "runs": docs}
    return hashlib.sha256(json.dumps(blob, sort_keys=True, separators=(",", ":"), default=str).encode()).hexdigest()


def replay_ensemble(specs: list[RunSpec], k: int, out, *, seed: int = 0, method: str = "all", workers=None,
                    ray=None, resume: bool = False, record: bool = False, progress=None, stop=None):
    """Run a replay ensemble into ``out``; returns the :class:`twin.apps.campaign.CampaignReport`."""
    from twin import __version__

    check_options(workers=workers, error=EnsembleError)
    if resume:
        _refuse_calibrated(Path(out))
    runs = expand_replay(specs, k, seed, method, record)
    experiments = [{"experiment": s.experiment, "run_file": s.source, "title": s.title,
                    "methods": list(s.methods if method == "all" else (method,)), "paper": s.paper,
                    "unknowns": all_unknowns(s).to_doc(), "shared": shared_paths(s),
                    "cell": None if s.cell is None else s.cell.source, "design_seed": experiment_seed(seed, "replay"),
                    "run_doc": run_doc(s, method)}
                   for s in specs]
    cells = {cell_key(s.cell): {"file": s.cell.source, "title": s.cell.title, "unknowns": s.cell.uncertain.to_doc()}
             for s in specs if s.cell is not None}
    ens = {"k": k, "seed": int(seed), "design": DESIGN_VERSION, "version": ENSEMBLE_VERSION, "experiments": experiments,
           "cells": list(cells.values())}
    meta = {"kind": "replay-ensemble", "name": "replay-ensemble", "config_json": ens, "ensemble": ens,
            "config_path": ", ".join(s.source for s in specs), "n_runs": len(runs),
            "run_order": [r.run_id for r in runs], "twin_version": __version__}
    return run_runs(Path(out), runs, runs, replay_hash(specs, seed, method), meta, resume=resume, workers=workers,
                    ray=ray, progress=progress, stop=stop)


def _refuse_calibrated(out: Path) -> None:
    """A store that calibration rounds have grown is not resumed as an ensemble (its sample numbers
    after the design's are the rounds')."""
    from twin.campaign_store import DB_NAME, CampaignStore

    if not (out / DB_NAME).is_file():
        return
    with CampaignStore.open_read(out) as st:
        rounds = st.meta().get("calibration_rounds")
    if rounds:
        raise EnsembleError(f"{out}: --resume: {len(rounds)} calibration round(s) added samples from "
                            f"{rounds[0]['first']} on (twin calibrate --rounds): grow it with twin calibrate, or "
                            f"choose another --out directory")


def ensemble_main(which, method, width, max_iter, out, preset, seed, renderer, k, workers, ray, resume, record,
                  progress=None, self_mask=None) -> int | None:
    """`twin replay WHICH --ensemble K ...`: run, report, and the exit code (None: 0)."""
    from twin.apps.replay import flag_changes

    specs = load_specs(which, flag_changes(width, max_iter, preset, renderer=renderer, self_mask=self_mask))  # --seed: the ensemble's
    out = Path(out) if out is not None else Path("out") / "ensemble" / "replay"
    rep = None
    try:
        rep = replay_ensemble(specs, k, out, seed=seed, method=method, workers=workers, ray=ray, resume=resume,
                              record=record, progress=progress)
        return finish_ensemble(rep, out)
    except KeyboardInterrupt as exc:  # outside the runs' own stop (SIGINT while they run stops them cleanly)
        import click

        from twin.apps.cliutil import interrupt_code

        click.echo(interrupted_message(rep), err=True)
        return interrupt_code(exc)


def load_specs(which: str, changes: dict) -> list[RunSpec]:
    """The run files of ``which`` (1..6, all, a path) with the command line's changes applied."""
    from twin.apps.replay import resolve_runs

    specs = [load_run(p) for p in resolve_runs(which)]
    return [s.with_fields(changes) if changes else s for s in specs]
