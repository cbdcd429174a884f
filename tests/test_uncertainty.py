"""Unknowns: the ``uncertain:`` syntax and its refusals, the seeded Sobol design, the statistics of
the ensemble report (Wilson interval against hand-computed values, eta^2, permutation p)."""

import copy

import numpy as np
import pytest
import yaml

from twin.runfile import RunFileError, load_run, parse_run, runs_dir
from twin.uncertainty import (Prior, Unknowns, correlation_ratio, parse_prior, parse_unknowns, permutation_p,
                              wilson)
from twin.validate import FieldError, InputError

REAL = runs_dir() / "real"


# ------------------------------------------------------------------------------ Wilson
@pytest.mark.parametrize("k, n, lo, hi", [
    # by hand: centre = (p + z^2/2n) / (1 + z^2/n), half = z sqrt(p(1-p)/n + z^2/4n^2) / (1 + z^2/n), z = 1.959964
    (0, 10, 0.0, 0.277533),    # centre = half = 0.1920729 / 1.3841459
    (5, 10, 0.236593, 0.763407),
    (10, 10, 0.722467, 1.0),
    (1, 16, 0.011119, 0.283287),  # centre 0.147204, half 0.136082
    (3, 17, 0.061911, 0.410295),  # centre 0.236103, half 0.174192
])
def test_wilson_interval_matches_hand_computed_values(k, n, lo, hi):
    a, b = wilson(k, n)
    assert a == pytest.approx(lo, abs=2e-6) and b == pytest.approx(hi, abs=2e-6)


def test_wilson_edges():
    assert wilson(0, 0) == (0.0, 1.0)
    assert wilson(0, 5)[0] == 0.0 and wilson(5, 5)[1] == 1.0
    with pytest.raises(ValueError):
        wilson(6, 5)


# ------------------------------------------------------------------------------ priors and design
UNK = {
    "sensor.vignetting_strength": {"uniform": [0.0, 0.6]},
    "events.0.iteration": {"integer": [100, 125]},
    "sensor.ae_time_constant_s": {"normal": {"mean": 0.4, "std": 0.15, "clip": [0.1, 1.0]}},
    "scene.seed": {"choice": [0, 1, 2, 3]},
    "seed": "seed",
}


def unknowns(doc=UNK) -> Unknowns:
    return parse_unknowns(copy.deepcopy(doc), source="u.yaml")


def test_design_is_seeded_stratified_and_prefix_stable():
    u = unknowns()
    a, b = u.design(16, seed=3), u.design(16, seed=3)
    assert [s.values for s in a] == [s.values for s in b]  # same priors + seed -> same samples
    assert [s.values for s in u.design(16, seed=4)] != [s.values for s in a]
    assert [s.values for s in u.design(8, seed=3)] == [s.values for s in a[:8]]  # K samples: prefix of 2K
    # 16 = 2^4 scrambled Sobol points: every unknown's 16 strata hold one point each
    for path in ("sensor.vignetting_strength", "events.0.iteration", "sensor.ae_time_constant_s", "scene.seed"):
        strata = sorted(int(s.units[path] * 16) for s in a)
        assert strata == list(range(16)), path
    assert sorted(s.values["scene.seed"] for s in a) == [0] * 4 + [1] * 4 + [2] * 4 + [3] * 4
    v = np.array([s.values["sensor.vignetting_strength"] for s in a])
    assert np.all((v >= 0) & (v <= 0.6)) and np.all(np.diff(np.sort(v)) > 0)
    it = [s.values["events.0.iteration"] for s in a]
    assert all(isinstance(x, int) and 100 <= x <= 125 for x in it)
    tau = np.array([s.values["sensor.ae_time_constant_s"] for s in a])
    assert np.all((tau >= 0.1) & (tau <= 1.0))
    seeds = [s.values["seed"] for s in a]
    assert len(set(seeds)) == 16 and all(isinstance(x, int) and 0 <= x < 2**31 for x in seeds)
    assert "seed" not in a[0].units  # a seed takes no dimension of the design


def test_prior_values_cover_their_supports():
    assert Prior("integer", (0, 3)).value(0.0) == 0 and Prior("integer", (0, 3)).value(0.999999) == 3
    assert Prior("uniform", (1.0, 4.0)).value(0.5) == pytest.approx(2.5)
    n = Prior("normal", (0.4, 0.15, None, None))
    assert n.value(0.5) == pytest.approx(0.4) and n.value(0.8413447) == pytest.approx(0.55, abs=1e-6)
    t = Prior("normal", (0.4, 0.15, 0.3, 1.0))  # truncated: u = 0 is the lower clip, not a pile-up below it
    assert t.value(0.0) == pytest.approx(0.3, abs=1e-6) and t.value(1.0) == pytest.approx(1.0, abs=1e-5)
    assert Prior("choice", ([1, 2], [3, 4])).value(0.7) == [3, 4]


@pytest.mark.parametrize("doc, field", [
    ({"x.y": {"gauss": 1}}, "uncertain.x.y"),
    ({"x.y": {"uniform": [1.0]}}, "uncertain.x.y.uniform"),
    ({"x.y": {"uniform": [2.0, 1.0]}}, "uncertain.x.y.uniform"),
    ({"x.y": {"uniform": [0, "a"]}}, "uncertain.x.y.uniform[1]"),
    ({"x.y": {"integer": [0.5, 2]}}, "uncertain.x.y.integer[0]"),
    ({"x.y": {"normal": {"mean": 0, "std": 0}}}, "uncertain.x.y.normal.std"),
    ({"x.y": {"normal": {"mean": 0}}}, "uncertain.x.y.normal.std"),
    ({"x.y": {"normal": {"mean": 0, "std": 1, "clip": [50, 60]}}}, "uncertain.x.y.normal.clip"),
    ({"x.y": {"normal": {"mean": 0, "std": 1, "skew": 2}}}, "uncertain.x.y.normal.skew"),
    ({"x.y": {"choice": []}}, "uncertain.x.y.choice"),
    ({"x.y": {"choice": [1, float("nan")]}}, "uncertain.x.y.choice[1]"),
    ({"x.y": "seeds"}, "uncertain.x.y"),
    ({"x..y": "seed"}, "uncertain.x..y"),
    ({"paper.dhpvs": "seed"}, "uncertain.paper.dhpvs"),
    ({"sensor": {"choice": [{}]}, "sensor.read_noise_dn": {"uniform": [0, 1]}}, "uncertain.sensor.read_noise_dn"),
])
def test_malformed_priors_name_the_field(doc, field):
    with pytest.raises(InputError) as ei:
        parse_unknowns(doc, source="u.yaml")
    assert str(ei.value).startswith(f"u.yaml: field '{field}'"), str(ei.value)
    assert "\n" not in str(ei.value)


def test_parse_prior_round_trips():
    for doc in UNK.values():
        assert parse_prior(parse_prior(doc, "f").to_doc(), "f") == parse_prior(doc, "f")
    with pytest.raises(FieldError):
        parse_prior({"uniform": [0, 1], "integer": [0, 1]}, "f")


# ------------------------------------------------------------------------------ in a run file
def exp_doc(n=5):
    return yaml.safe_load((REAL / f"exp{n}.yaml").read_text())


@pytest.mark.parametrize("uncertain, field, says", [
    ({"sensor.vignetting_strength": {"uniform": [0.0, 1.2]}}, "uncertain.sensor.vignetting_strength",
     "gives 1.2, which the run refuses: field 'sensor.vignetting_strength': expected a number in [0, 1)"),
    ({"camera.widht": {"integer": [64, 96]}}, "uncertain.camera.widht", "'camera.widht': expected one of the fields"),
    ({"seed.x": "seed"}, "uncertain.seed.x", "seed is a value, not a section"),
    ({"events.9.iteration": {"integer": [1, 2]}}, "uncertain.events.9.iteration", "events is a list of"),
    ({"plant.desired_joints_deg": {"choice": [[0, 0, 0, 0, 0, 0], [1, 2, 3]]}}, "uncertain.plant.desired_joints_deg",
     "gives [1, 2, 3]"),
    ({"scene.params.texture_scale": {"uniform": [0.0, 4.0]}}, "uncertain.scene.params.texture_scale",
     "'scene.params.texture_scale': expected a number in (0, 100]"),
    ({"scene.params.texture_detail": {"choice": [0, 2]}}, "uncertain.scene.params.texture_detail", "gives 2"),
    ({"scene.params.colour": "seed"}, "uncertain.scene.params.colour", "(unknown field)"),
    ({"loop.max_iterations": {"uniform": [10, 20]}}, "uncertain.loop.max_iterations", "integer, got 13.18"),
    ({"methods": {"choice": [["dhpvs"]]}}, "uncertain.methods", "a field the run does not fix"),
])
def test_run_file_priors_are_checked_against_the_run_file(tmp_path, uncertain, field, says):
    doc = exp_doc()
    doc["uncertain"] = uncertain
    p = tmp_path / "u.yaml"
    p.write_text(yaml.safe_dump(doc))
    with pytest.raises(RunFileError) as ei:
        load_run(p)
    msg = str(ei.value)
    assert msg.startswith(f"{p}: field '{field}'") and says in msg and "\n" not in msg, msg


def test_uncertain_section_round_trips_and_samples_are_runs():
    spec = load_run(REAL / "exp6.yaml")
    assert spec.uncertain and spec.cell, "the shipped run files declare their unknowns, and name the cell file"
    assert parse_run(spec.to_doc(), spec.source) == spec
    assert spec.with_fields({"camera.width": 32}).cell == spec.cell
    base = spec.replace(uncertain=Unknowns())
    for s in spec.uncertain.design(4, seed=1):
        run = base.with_fields(s.values)
        assert not run.uncertain
        for path, v in s.values.items():
            node = run.to_doc()
            for part in path.split("."):
                node = node[int(part)] if isinstance(node, list) else node[part]
            assert node == v, path


def test_with_fields_indexes_lists_and_refuses_paths_into_values():
    spec = load_run(REAL / "exp6.yaml")
    s = spec.with_fields({"events.1.iteration": 140, "scene.params.texture_scale": 2.0})
    assert s.events[1].iteration == 140 and s.events[0] == spec.events[0]
    assert s.scene.params == {"texture_scale": 2.0} and s.scene.overrides()["texture_scale"] == 2.0
    with pytest.raises(RunFileError, match=r"field 'seed\.x': no such field \(seed is a value"):
        spec.with_fields({"seed.x": 1})
    with pytest.raises(RunFileError, match=r"field 'events\.7': no such field \(events is a list of 4 items\)"):
        spec.with_fields({"events.7.iteration": 1})


# ------------------------------------------------------------------------------ statistics
def test_correlation_ratio_and_permutation_p():
    y = np.array([1, 1, 1, 1, 0, 0, 0, 0], float)
    assert correlation_ratio(y, [0, 0, 0, 0, 1, 1, 1, 1]) == pytest.approx(1.0)
    assert correlation_ratio(y, [0, 1, 0, 1, 0, 1, 0, 1]) == pytest.approx(0.0)
    # by hand: the groups hold y = {1, 1, 0} and {1, 1, 0, 0, 0}: means 2/3 and 2/5; total sum of squares 8 * 0.25 = 2
    g = [0, 0, 1, 1, 1, 1, 0, 1]
    m0, m1 = (1 + 1 + 0) / 3, (1 + 1 + 0 + 0 + 0) / 5
    assert correlation_ratio(y, g) == pytest.approx((3 * (m0 - 0.5) ** 2 + 5 * (m1 - 0.5) ** 2) / 2.0)
    assert correlation_ratio(np.ones(5), [0, 1, 0, 1, 0]) == 0.0
    assert permutation_p(np.ones(5), [0, 1, 0, 1, 0]) == 1.0
    p_sep = permutation_p(np.r_[np.ones(8), np.zeros(8)], [0] * 8 + [1] * 8, n_perm=500, seed=1)
    assert p_sep < 0.01 and p_sep == permutation_p(np.r_[np.ones(8), np.zeros(8)], [0] * 8 + [1] * 8, n_perm=500, seed=1)
    assert permutation_p(y, [0, 1, 0, 1, 0, 1, 0, 1], n_perm=200) == 1.0


def test_a_prior_with_huge_integer_bounds_is_described_in_one_short_line():
    from twin.uncertainty import parse_prior

    text = parse_prior({"integer": [-10**300, 10**300]}, "uncertain.events.0.iteration").describe()
    assert len(text) < 80 and "\n" not in text
