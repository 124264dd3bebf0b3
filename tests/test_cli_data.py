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
    cli.main(["demo", "--out", str(tmp_path / "demo"), "--n", "200"])
    report = json.loads((tmp_path / "demo" / "stats.json").read_text())
    assert report["trajectories"]["n_trajectories"] == 200
    assert (tmp_path / "demo" / "trajectories.png").stat().st_size > 10_000
