"""The final table's selection over several ablation reports and its goal check (`experiments/phrc_final.py`):
pure functions on hand-made reports, against what the rule (docs/selection-rule.md) says by hand."""

import dataclasses
import json

import pytest

from dtrt_jax import config as C
from dtrt_jax.phrc import selection
from dtrt_jax.training import checkpoint
from experiments import phrc_final as F


def agg(mu, theta=80.0, success=100.0, collided=0.0, w=2.0, i_asst=2.0, ci=0.5):
    vals = {
        "mu_pct": mu,
        "theta_deg": theta,
        "success": success,
        "collided": collided,
        "w": w,
        "i_asst": i_asst,
    }
    return {k: {"mean": v, "ci": ci, "n": 256} for k, v in vals.items()}


def row(name, human="dtrt", robot="dtrt", world="published", **a):
    variant = {"name": name, "label": name, "human": human, "robot": robot, "lookahead": 0, "kappa": "force",
               "velocity_gain": 1000.0, "world": world, "measured_state": False, "velocity_fade": 4.0,
               "energy_tank": False}  # fmt: skip
    return {"name": name, "label": name, "variant": variant, "aggregate": agg(**a)}


def branches(tmp_path, name, target=None):
    d = tmp_path / name
    (d / "human").mkdir(parents=True)
    meta = {
        "format": checkpoint.FORMAT,
        "version": checkpoint.VERSION,
        "data": {"target": target} if target else {},
    }
    (d / "human" / "meta.json").write_text(json.dumps(meta))
    return d


def report(d, rows, seed=selection.SELECTION_SEED, n=selection.SELECTION_SCENES):
    return {"meta": {"config": {"seed": seed, "n": n, "dtrt_dir": str(d)}}, "rows": rows}


def test_candidates_are_the_learned_rows_named_by_their_branches(tmp_path):
    d = branches(tmp_path, "shipped")
    rows = [
        row("fade4", mu=20.0),
        row("oracle", human="oracle", mu=90.0),
        row("ideal", world="ideal", mu=80.0),
    ]
    cands = F.candidates_of(report(d, rows), tmp_path / "r.json")
    assert [c.name for c in cands] == ["shipped/fade4"]
    assert not cands[0].privileged and cands[0].dtrt_dir == d
    assert cands[0].variant.velocity_fade == 4.0


def test_a_branch_trained_on_the_simulators_x_h_is_privileged(tmp_path):
    assert F.human_target(branches(tmp_path, "xh", "x_h")) == "x_h"
    assert F.human_target(branches(tmp_path, "eq", "eq13")) == "eq13"
    assert F.human_target(branches(tmp_path, "old")) == "arm"
    cands = F.candidates_of(report(tmp_path / "xh", [row("measured_kv0", mu=70.0)]), tmp_path / "r.json")
    assert cands[0].privileged


def test_a_report_on_other_scenes_or_not_a_report_is_refused(tmp_path):
    d = branches(tmp_path, "shipped")
    with pytest.raises(ValueError, match="seed 1000"):
        F.candidates_of(report(d, [row("fade4", mu=1.0)], seed=1000), tmp_path / "r.json")
    bad = tmp_path / "bad.json"
    bad.write_text('{"meta": {}}')
    with pytest.raises(ValueError, match="bad.json.*not an ablation report"):
        F.gather((bad,))
    missing, log = tmp_path / "none.json", []
    assert F.gather((missing,), log.append) == ([], [str(missing)]) and "not found" in log[0]


def test_choice_skips_privileged_and_failing_rows_and_falls_back(tmp_path):
    shipped, xh = branches(tmp_path, "shipped"), branches(tmp_path, "xh", "x_h")
    cands = F.candidates_of(
        report(shipped, [row("fade4", mu=20.0), row("measured_kv0", mu=43.0, success=18.0)]), tmp_path / "a"
    ) + F.candidates_of(report(xh, [row("fade4", mu=95.0)]), tmp_path / "b")
    sel, chosen, faithful = F.choose(cands, shipped)
    # by hand: xh/fade4 is privileged, shipped/measured_kv0 fails the success bar, shipped/fade4 remains
    assert chosen.name == "shipped/fade4" and faithful.name == "shipped/measured_kv0"
    assert "privileged" in sel.refused["xh/fade4"] and "success" in sel.refused["shipped/measured_kv0"]
    cands = [
        c._replace(aggregate=agg(mu=20.0, success=50.0)) if c.name == "shipped/fade4" else c for c in cands
    ]
    sel, chosen, _ = F.choose(cands, shipped)
    assert chosen.name == "shipped/measured_kv0" and "no candidate" in sel.reason
    with pytest.raises(ValueError, match="paper-faithful"):
        F.choose([c for c in cands if c.name != "shipped/measured_kv0"], shipped)


def test_goal_check_and_ranking_by_hand():
    a = agg(mu=62.0, theta=76.0, i_asst=1.4, w=3.5, success=99.0, collided=0.5)
    got = {k: met for k, _, _, _, met in F.goal_check(a)}
    assert got == {
        "theta_deg": True,
        "i_asst": False,
        "mu_pct": True,
        "w": True,
        "success": True,
        "collided": True,
    }
    nan = agg(mu=float("nan"))
    assert not dict((k, met) for k, _, _, _, met in F.goal_check(nan))["mu_pct"]
    other = agg(mu=70.0, theta=80.0, i_asst=1.0)
    assert F.ahead(a, other) == {"theta_deg": True, "i_asst": True, "mu_pct": False}


def test_scenarios_set_only_the_humans_full_time():
    base = C.SimConfig(duration=1.0)
    full, detour = F.scenario_sim("full_time", base), F.scenario_sim("detour", base)
    assert full.human.full_time and not detour.human.full_time
    assert (
        dataclasses.replace(full, human=base.human) == base == dataclasses.replace(detour, human=base.human)
    )
    assert dataclasses.replace(full.human, full_time=False) == base.human


def test_config_refuses_the_selection_seed_and_unknown_names():
    with pytest.raises(ValueError, match="seed"):
        F.Config(seed=selection.SELECTION_SEED)
    with pytest.raises(ValueError, match="scenarios"):
        F.Config(scenarios=("sometimes",))
