"""`twin plan-desired --top N`: the N best q*, best first, the first being the q* of --top 1, printed
as a run file's q* prior."""

import numpy as np
import yaml
from click.testing import CliRunner

from twin.apps.plan_desired import find_desired_configuration, find_desired_configurations
from twin.cli import cli

RUN = ("experiment: p\nscene: {name: lab, seed: 0}\nplant: {kind: arm}\n"
       "displacement: {t_m: [0.03, 0, 0.02], thetau_deg: [0, 0, 3]}\n")


def test_top_n_is_ordered_and_starts_with_the_best():
    kw = dict(seed=1, n_samples=12, tube_m=0.0, tube_deg=0.0)
    best = find_desired_configuration("lab", [0.03, 0, 0.02], [0, 0, 3], **kw)
    top = find_desired_configurations("lab", [0.03, 0, 0.02], [0, 0, 3], top=4, **kw)
    assert best is not None and 2 <= len(top) <= 4
    assert np.array_equal(top[0]["q_star_rad"], best["q_star_rad"])
    scores = [t["score"] for t in top]
    assert scores == sorted(scores, reverse=True)
    assert len({tuple(np.round(t["q_star_rad"], 6)) for t in top}) == len(top)


def test_top_n_prints_a_prior_the_run_file_accepts(tmp_path):
    from twin.runfile import parse_run

    f = tmp_path / "p.yaml"
    f.write_text(RUN)
    res = CliRunner().invoke(cli, ["plan-desired", str(f), "--samples", "12", "--seed", "1", "--tube", "0",
                                   "--tube-deg", "0", "--top", "3"])
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    first = next(ln for ln in lines if ln.startswith("desired_joints_deg:"))
    snippet = "\n".join(lines[lines.index("uncertain:"):])
    prior = yaml.safe_load(snippet)["uncertain"]["plant.desired_joints_deg"]["choice"]
    assert yaml.safe_load(first)["desired_joints_deg"] == prior[0] and len(prior) >= 2
    doc = yaml.safe_load(RUN)
    doc["uncertain"] = {"plant.desired_joints_deg": {"choice": prior}}
    spec = parse_run(doc, "p.yaml")
    assert spec.uncertain.get("plant.desired_joints_deg").prior.args[0] == prior[0]
