"""`dtrt reproduce`: stage order and configurations, a failing stage does not stop the others, a stage runs
in a fresh process with its output in its log, the index page links and times."""

import dataclasses
import sys

import pytest

from dtrt_jax import reproduce


def test_stage_lists():
    quick = reproduce.stages(True)
    full = reproduce.stages(False)
    assert [s.name for s in quick] == [
        "table1",
        "phrc_record",
        "table2",
        "phrc_metrics",
        "phrc_ablation",
        "phrc_final",
        "sweep",
        "differentiable_alpha",
        "cotransport",
        "drawing",
    ]
    assert [s.name for s in full][:3] == ["table1", "phrc_record", "phrc_train"]
    assert {s.name for s in quick} <= {s.name for s in full}
    for s in quick + full:  # every target resolves to a function of the checkout, every config runs
        if s.target is not None:
            module, attr = s.target.split(":")
            mod = __import__(module, fromlist=[attr])
            # an experiment's run takes its own Config; the library recipes' stages are reproduce's
            assert callable(getattr(mod, attr))
            assert type(s.config).__module__ == module or mod is reproduce
        else:
            assert callable(s.config.run)
    by = {s.name: s for s in quick}
    assert by["drawing"].config.checkpoint is not None and full[-1].config.checkpoint is None
    assert by["phrc_metrics"].config.backend == "cpu" and len(by["phrc_metrics"].config.dtrt_dir) == 3


def test_runs_every_stage_and_writes_the_index(tmp_path):
    calls = []

    def runner(stage, log):
        calls.append(stage.name)
        log.write_text(f"ran {stage.name}\n")
        return 3 if stage.name == "sweep" else 0

    recs = reproduce.reproduce(
        True, only=("table2", "sweep", "drawing"), progress=lambda *a: None, runner=runner, results=tmp_path
    )
    assert [r["name"] for r in recs] == ["table2", "sweep", "drawing"]
    status = {r["name"]: r["status"] for r in recs}
    assert status["sweep"] == "failed (exit 3)" and status["drawing"] == "ok"
    # table2 runs only where its recording exists (a clean clone has none until phrc_record has run)
    assert calls == [r["name"] for r in recs if not r["status"].startswith("skipped")]
    page = (tmp_path / "index.md").read_text()
    assert "| sweep |" in page and "failed (exit 3)" in page and "[log](logs/sweep.log)" in page
    assert (tmp_path / "logs" / "drawing.log").read_text().startswith("ran ")
    with pytest.raises(ValueError, match="unknown stage"):
        reproduce.reproduce(True, only=("nope",), progress=lambda *a: None, runner=runner, results=tmp_path)


@dataclasses.dataclass(frozen=True)
class _Job:
    """A picklable stage config: prints, optionally fails."""

    fail: bool = False

    def run(self):
        import os

        print(f"child pid {os.getpid()}")
        sys.stderr.write("to stderr\n")
        if self.fail:
            raise RuntimeError("boom")


def test_a_stage_runs_in_a_fresh_process_with_its_output_logged(tmp_path):
    import os

    ok = reproduce.run_stage(reproduce.Stage("ok", _Job(), ()), tmp_path)
    text = (tmp_path / "ok.log").read_text()
    assert ok["status"] == "ok" and "to stderr" in text and f"child pid {os.getpid()}" not in text
    bad = reproduce.run_stage(reproduce.Stage("bad", _Job(fail=True), ()), tmp_path)
    assert bad["status"] == "failed (exit 1)" and "RuntimeError: boom" in (tmp_path / "bad.log").read_text()


def test_missing_inputs_skip_the_stage(tmp_path):
    st = reproduce.Stage("x", _Job(), (), needs=("no/such/file",))
    r = reproduce.run_stage(st, tmp_path, runner=lambda *a, **k: 0)
    assert r["status"] == "skipped: missing no/such/file" and r["log"] is None


def test_kept_outputs_skip_a_keep_existing_stage(tmp_path):
    st = reproduce.Stage("x", _Job(), ("pyproject.toml",), keep_existing=True)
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
