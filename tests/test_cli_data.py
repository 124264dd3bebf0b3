"""The `dtrt data ...` and `dtrt demo` commands, end to end through the CLI entry point."""

import json
import pickle

import numpy as np
import pytest

from dtrt_jax import cli
from dtrt_jax.data import traj100k
from tests.test_traj100k import _original, _Payload


def test_import_stats_json(tmp_path, capsys):
    src = tmp_path / "traj100k.json"
    obj = _original(lengths=[10] + [60 + i for i in range(19)])
    src.write_bytes(pickle.dumps(obj, protocol=4))
    out = tmp_path / "t.npz"
    cli.main(["data", "import-traj100k", str(src), "--out", str(out)])
    text = capsys.readouterr().out
    assert "dropped 1 trajectories shorter than 39 samples" in text
    ts = traj100k.load(out)
    assert ts.n == 19 and ts.source == "traj100k"
    js = tmp_path / "stats.json"
    cli.main(["data", "stats", str(out), "--json", str(js)])
    report = json.loads(js.read_text())
    assert report["trajectories"]["n_trajectories"] == 19
    for name in ("constant_velocity", "linear_least_squares"):
        assert np.isfinite(report["reference_predictors"][name]["ade_mm"])
    assert "constant_velocity" in capsys.readouterr().out


def test_import_refuses_malicious_file(tmp_path, capsys):
    marker = tmp_path / "pwned"
    obj = _original(n=2)
    obj["joint_pos_log"][0] = _Payload(marker)
    src = tmp_path / "evil.json"
    src.write_bytes(pickle.dumps(obj, protocol=4))
    out = tmp_path / "t.npz"
    with pytest.raises(SystemExit) as e:
        cli.main(["data", "import-traj100k", str(src), "--out", str(out)])
    assert e.value.code == 2
    msg = capsys.readouterr().out
    assert "refusing to load" in msg and "system" in msg
    assert not marker.exists() and not out.exists()


def test_generate_and_demo(tmp_path):
    out = tmp_path / "g.npz"
    cli.main(["data", "generate-traj100k", "--n", "50", "--chunk", "64", "--seed", "3", "--out", str(out)])
    ts = traj100k.load(out)
    assert ts.n == 50 and json.loads(ts.config)["seed"] == 3
    demo = tmp_path / "demo"
    cli.main(["demo", "--out", str(demo), "--n", "200", "--phrc-scenes", "1", "--phrc-duration", "2"])
    report = json.loads((demo / "stats.json").read_text())
    assert report["trajectories"]["n_trajectories"] == 200
    assert (demo / "trajectories.png").stat().st_size > 10_000
    # the pHRC loop stage: DTRT (shipped checkpoints/dtrt_phrc) and impedance control on one 2 s avoid scene
    assert set(report["stage_times_s"]) >= {"generate_s", "stats_s", "model_s", "plot_s", "phrc_loop_s"}
    assert (demo / "phrc_loop.png").stat().st_size > 10_000
    table = json.loads((demo / "phrc_metrics.json").read_text())
    assert table["meta"]["n"] == 1 and table["meta"]["duration"] == 2.0
    md = (demo / "phrc_metrics.md").read_text()
    for name, label in (("impedance", "Impedance control"), ("dtrt", "DTRT")):
        agg = table["results"][name]["aggregate"]
        per = report["phrc_loop"]["per_episode"][name]
        # the human guides from ~0.35 s on: every metric but time to goal is defined in 2 s
        for k in ("theta_deg", "i_asst", "mu_pct", "w", "w_pos", "n_collisions", "success", "min_clearance"):
            assert agg[k]["n"] == 1 and np.isfinite(agg[k]["mean"]), (name, k, agg[k])
        assert 0.0 <= agg["theta_deg"]["mean"] <= 180.0 and 0.0 <= agg["mu_pct"]["mean"] <= 100.0
        assert agg["success"]["mean"] == 0.0  # the task takes ~7 s: not reached in 2 s
        np.testing.assert_allclose(agg["w"]["mean"], per["w"][0])
        np.testing.assert_allclose(agg["min_clearance"]["mean"], 100.0 * per["min_clearance"][0])  # m -> cm
        row = next(ln for ln in md.splitlines() if ln.startswith(f"| {label} | 1 |"))
        cells = [c.strip() for c in row.strip("|").split("|")][2:]
        assert float(cells[0]) == pytest.approx(agg["theta_deg"]["mean"], abs=0.006)
