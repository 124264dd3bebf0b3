"""`dtrt reproduce`: stage order, a failing stage does not stop the others, the index page links and times
(a fake runner stands in for the experiment processes)."""

import dataclasses
import sys

import pytest

from dtrt_jax import reproduce


def test_stage_lists():
    quick = [s.name for s in reproduce.stages(True)]
    full = [s.name for s in reproduce.stages(False)]
    assert quick == [
        "table1",
        "phrc_record",
        "table2",
        "phrc_metrics",
        "sweep",
        "differentiable_alpha",
        "cotransport",
        "drawing",
    ]
    assert full[:3] == ["table1", "phrc_record", "phrc_train"] and set(quick) <= set(full)
    for s in reproduce.stages(True):  # every script a stage runs is in the checkout
        script = next((a for a in s.argv if a.endswith(".py")), None)
        assert script is None or (reproduce.ROOT / script).is_file(), script
    assert (
        "--checkpoint" in reproduce.stages(True)[-1].argv
        and "--checkpoint" not in reproduce.stages(False)[-1].argv
    )


def test_runs_every_stage_and_writes_the_index(tmp_path):
    calls = []

    def runner(argv, cwd, stdout, stderr):
        calls.append(argv)
        stdout.write(f"ran {argv}\n")
        return 3 if "experiments/sweep_kappa_alpha.py" in argv else 0

    recs = reproduce.reproduce(
        True, only=("table2", "sweep", "drawing"), progress=lambda *a: None, runner=runner, results=tmp_path
    )
    assert [r["name"] for r in recs] == ["table2", "sweep", "drawing"]
    status = {r["name"]: r["status"] for r in recs}
    assert status["sweep"] == "failed (exit 3)" and status["drawing"] == "ok"
    assert all(c[0] == sys.executable for c in calls)
    page = (tmp_path / "index.md").read_text()
    assert "| sweep |" in page and "failed (exit 3)" in page and "[log](logs/sweep.log)" in page
    assert (tmp_path / "logs" / "drawing.log").read_text().startswith("ran ")
    with pytest.raises(ValueError, match="unknown stage"):
        reproduce.reproduce(True, only=("nope",), progress=lambda *a: None, runner=runner, results=tmp_path)


def test_missing_inputs_skip_the_stage(tmp_path, monkeypatch):
    st = reproduce.Stage("x", ("-c", "pass"), (), needs=("no/such/file",))
    r = reproduce.run_stage(st, tmp_path, runner=lambda *a, **k: 0)
    assert r["status"] == "skipped: missing no/such/file" and r["log"] is None


def test_kept_outputs_skip_a_keep_existing_stage(tmp_path):
    st = reproduce.Stage("x", ("-c", "pass"), ("pyproject.toml",), keep_existing=True)
    assert reproduce.run_stage(st, tmp_path, runner=lambda *a, **k: 1)["status"].startswith("kept")
    st = dataclasses.replace(st, keep_existing=False)
    assert reproduce.run_stage(st, tmp_path, runner=lambda *a, **k: 1)["status"] == "failed (exit 1)"


def test_the_index_links_the_kept_gpu_runs(tmp_path):
    (tmp_path / "gpu" / "sweep_chunks").mkdir(parents=True)
    (tmp_path / "gpu" / "gpu.txt").write_text("name, memory.total [MiB]\nNVIDIA H100 80GB HBM3, 81559 MiB\n")
    for f in ("sweep_kappa_alpha.md", "fig5_phrc.png", "sweep_chunks/x.md", "sweep.log"):
        (tmp_path / "gpu" / f).write_text("")
    lines = reproduce.gpu_section(tmp_path)
    assert "NVIDIA H100 80GB HBM3" in lines[-1]
    assert "[sweep_kappa_alpha.md](gpu/sweep_kappa_alpha.md)" in lines[-1] and "fig5_phrc.png" in lines[-1]
    assert "x.md" not in lines[-1] and "sweep.log" not in lines[-1]
    assert reproduce.gpu_section(tmp_path / "none") == []
