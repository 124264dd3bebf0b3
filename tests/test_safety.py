"""Safe under concurrency, signals, full disks and a broken compilation cache (issue 32): real processes
racing on one output, signals sent to real processes, a full disk through a file-size limit.

The commands run as ``python -c WRAPPER <dtrt argv>``: `WRAPPER` can hold a command at the first call of a
named function (``DTRT_TEST_PAUSE``; it writes ``DTRT_TEST_READY`` and waits for ``DTRT_TEST_GO``), so a
race is not left to timing: the first writer is held after its checks, in the middle of its work, while the
second one runs.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from dtrt_jax import cli, reproduce
from dtrt_jax import config as C
from dtrt_jax.data import traj100k
from dtrt_jax.training import checkpoint

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "checkpoints" / "dtrt_traj100k"

WRAPPER = r"""
import importlib, os, signal, sys, time
from pathlib import Path

# run as a terminal's foreground command does: a background job of a non-interactive shell (how CI may start
# pytest) begins with SIGINT ignored, and the CLI rightly leaves an ignored signal ignored
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

if os.environ.get("DTRT_TEST_FSIZE"):  # a full disk: writes past this many bytes fail (EFBIG, no SIGXFSZ)
    import resource
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    limit = int(os.environ["DTRT_TEST_FSIZE"])
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

pause = os.environ.get("DTRT_TEST_PAUSE")
if pause:
    module, name = pause.rsplit(":", 1)
    owner = importlib.import_module(module)
    original = getattr(owner, name)
    ready, go = Path(os.environ["DTRT_TEST_READY"]), Path(os.environ["DTRT_TEST_GO"])

    def paused(*args, **kwargs):
        if not ready.exists():
            ready.write_text(str(os.getpid()))
            while not go.exists():
                time.sleep(0.05)
        return original(*args, **kwargs)

    setattr(owner, name, paused)

if os.environ.get("DTRT_TEST_SIGINT_IN_SAVE"):  # SIGINT while orbax's background save runs
    import orbax.checkpoint as ocp
    save = ocp.StandardCheckpointer.save
    def save_then_signal(self, *args, **kwargs):
        out = save(self, *args, **kwargs)
        os.kill(os.getpid(), signal.SIGINT)
        return out
    ocp.StandardCheckpointer.save = save_then_signal

if os.environ.get("DTRT_TEST_CACHE_READ_ONLY"):  # read the shared cache, never write to it
    import jax
    from dtrt_jax import fileio
    enable = fileio.enable_compilation_cache
    def read_only(*args, **kwargs):
        out = enable(*args, **kwargs)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1e9)
        return out
    fileio.enable_compilation_cache = read_only

if os.environ.get("DTRT_TEST_REPRODUCE"):  # `dtrt reproduce` of one slow stage in a scratch checkout
    from dtrt_jax import reproduce
    from tests.test_safety import SlowStage
    root = Path(os.environ["DTRT_TEST_REPRODUCE"])
    reproduce.ROOT = root
    reproduce.stages = lambda quick: [reproduce.Stage("slow", SlowStage(str(root)), ("results/slow.md",))]

from dtrt_jax import cli
cli.main(sys.argv[1:])
"""


def _env(**more) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "DTRT_JAX_CACHE": str(jax.config.jax_compilation_cache_dir)}
    env.pop("DTRT_JAX_DEBUG", None)
    env.pop("DTRT_DEBUG", None)
    return {**env, **{k: str(v) for k, v in more.items()}}


def _start(argv, env=None, **kwargs) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", WRAPPER, *map(str, argv)],
        env=env or _env(),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 300) -> None:
    t0 = time.monotonic()
    while not path.exists():
        if proc.poll() is not None:
            out, err = proc.communicate()
            raise AssertionError(f"exited {proc.returncode} before {path.name}:\n{out}\n{err[-3000:]}")
        assert time.monotonic() - t0 < timeout, f"no {path} after {timeout} s"
        time.sleep(0.05)


def _held(tmp_path: Path, function: str, **more) -> dict:
    """The environment that holds a command at the first call of ``function`` ("module:name")."""
    return _env(
        DTRT_TEST_PAUSE=function, DTRT_TEST_READY=tmp_path / "ready", DTRT_TEST_GO=tmp_path / "go", **more
    )


def _one_error_line(out: str) -> str:
    lines = out.strip().splitlines()
    assert len(lines) >= 1 and lines[-1].startswith("error: "), out
    return lines[-1]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    ts = traj100k.generate(dataclasses.replace(C.Traj100kGeneratorConfig(), n=120, chunk=128))
    return traj100k.save(tmp_path_factory.mktemp("data") / "tiny.npz", ts)


def _train_argv(data, out, *more):
    from tests.test_bad_inputs import _train_flags

    return ["train", "--data", data, "--out", out, *_train_flags(), *more]


# --------------------------------------------------------------------------------------------------------
# 1. two writers, one output
# --------------------------------------------------------------------------------------------------------


def test_two_writers_of_one_file_exactly_one_proceeds(tmp_path):
    """The first `generate-traj100k` is held just before it writes (its checks done: the file does not exist
    yet); a second one, another seed, onto the same --out is refused naming the path, and the file is the
    first one's."""
    out = tmp_path / "g.npz"
    _, err2 = _race(
        tmp_path, out, "dtrt_jax.data.traj100k:save",
        ["data", "generate-traj100k", "--n", "5", "--seed", "1", "--out", out],
        ["data", "generate-traj100k", "--n", "5", "--seed", "2", "--out", out],
    )  # fmt: skip
    assert "Traceback" not in err2
    assert json.loads(traj100k.load(out).config)["seed"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.npz", "go", "ready"]  # no lock, no temp left


def _race(tmp_path, out, hold: str, first_argv, second_argv):
    """Start ``first_argv`` held at ``hold`` (its checks done), run ``second_argv`` onto the same ``out``
    meanwhile, release the first; assert the first succeeds and the second is refused in one line naming
    ``out`` as another dtrt process's. Returns the second's (stdout, stderr)."""
    first = _start(first_argv, env=_held(tmp_path, hold))
    _wait_for(tmp_path / "ready", first)
    second = _start(second_argv)
    out2, err2 = second.communicate(timeout=300)
    (tmp_path / "go").touch()
    out1, err1 = first.communicate(timeout=300)
    assert first.returncode == 0, (out1, err1[-3000:])
    assert second.returncode == 2, (out2, err2[-3000:])
    line = _one_error_line(out2)
    assert str(out) in line and "another dtrt process" in line, line
    return out2, err2


@pytest.mark.parametrize(
    "more",  # --no-resume takes the same lock path (41 s under load): slow
    [pytest.param((), id="resume"), pytest.param(("--no-resume",), id="no-resume", marks=pytest.mark.slow)],
)
def test_two_trainings_into_one_run_folder_exactly_one_proceeds(more, data, tmp_path):
    """The first run is held at its first checkpoint save (meta.json and log records written, the entry
    listed); a second run into the same --out, resuming or not, is refused naming the folder and touches
    nothing; the first finishes with a log of each step once."""
    out = tmp_path / "run"
    hold = "dtrt_jax.training.checkpoint:_save_tree"
    _race(tmp_path, out, hold, _train_argv(data, out), _train_argv(data, out, *more))
    meta = checkpoint.read_meta(out)
    assert {p.name for p in out.iterdir()} == {
        "meta.json",
        "log.jsonl",
        meta["last"]["dir"],
        meta["best"]["dir"],
    }
    steps = [(r["kind"], r["step"]) for r in checkpoint.read_log(out)]
    assert len(steps) == len(set(steps)) and steps[-1][1] == meta["total_steps"]


# --------------------------------------------------------------------------------------------------------
# 2. one file under two spellings
# --------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("spelling", ["dotdot", "symlinked folder"])
def test_one_output_under_two_spellings_is_refused(spelling, tmp_path, capsys):
    ws = tmp_path / "work"
    ws.mkdir()
    hist = ws / "h.csv"
    np.savetxt(
        hist, np.linspace([0.3, 0.2, 0.1], [0.4, 0.2, 0.1], 10), delimiter=",", header="x,y,z", comments=""
    )
    (tmp_path / "link").symlink_to(ws)
    other = ws / ".." / "work" / "q.npz" if spelling == "dotdot" else tmp_path / "link" / "q.npz"
    before = sorted(p.name for p in ws.iterdir())
    argv = ["predict", "--checkpoint", SHIPPED, "--history", hist, "--out", ws / "q.npz", "--plot", other]
    with pytest.raises(SystemExit) as e:
        cli.main(list(map(str, argv)))
    line = _one_error_line(capsys.readouterr().out)
    assert e.value.code == 2 and "--plot" in line and "is also --out" in line, line
    assert sorted(p.name for p in ws.iterdir()) == before


# --------------------------------------------------------------------------------------------------------
# 3. signals
# --------------------------------------------------------------------------------------------------------


def test_sigterm_while_writing_removes_the_temp_file(tmp_path):
    """SIGTERM while `generate-traj100k` writes its hidden temp file: exit 143, one line, nothing left."""
    ws = tmp_path / "ws"
    ws.mkdir()
    proc = _start(
        ["data", "generate-traj100k", "--n", "5", "--out", ws / "big.npz"],
        env=_held(tmp_path, "numpy:savez"),
    )
    _wait_for(tmp_path / "ready", proc)
    assert any(p.name.startswith(".big.npz.") for p in ws.iterdir())  # precondition: the temp file is there
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, (out, err[-3000:])
    assert out.strip().splitlines()[-1].startswith("interrupted (SIGTERM"), out
    assert "Traceback" not in err
    assert list(ws.iterdir()) == []


def test_sigint_during_a_checkpoint_save_closes_orbax_cleanly(data, tmp_path):
    """SIGINT arriving while orbax's background save runs (the process signals itself right after
    ``save`` returns): the save ends first, then one "interrupted" line, exit 130, no orbax traceback, no
    temp folder; the run resumes."""
    out = tmp_path / "run"
    proc = _start(_train_argv(data, out), env=_env(DTRT_TEST_SIGINT_IN_SAVE=1))
    stdout, err = proc.communicate(timeout=300)
    assert proc.returncode == 128 + signal.SIGINT, (stdout, err[-3000:])
    assert "Traceback" not in err and "cannot schedule new futures" not in err, err[-3000:]
    assert stdout.strip().splitlines()[-1].startswith("interrupted (SIGINT"), stdout
    assert not list(out.glob("*orbax-checkpoint-tmp*"))
    checkpoint.check_run_dir(out)


@dataclasses.dataclass(frozen=True)
class SlowStage:
    """A reproduce stage that says it started (its pid), works 4 s, then writes its result."""

    root: str

    def run(self) -> None:
        root = Path(self.root)
        (root / "started").write_text(str(os.getpid()))
        time.sleep(4.0)
        (root / "results").mkdir(exist_ok=True)
        (root / "results" / "slow.md").write_text("written after the stop\n")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}/stat").exists() and Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_reproduce_passes_a_stop_signal_to_its_stage_and_waits(sig, tmp_path):
    """A stop signal sent to `dtrt reproduce` alone reaches its stage process, the parent waits for the
    stage to stop, and the stopped stage writes nothing."""
    root = tmp_path / "checkout"
    root.mkdir()
    proc = _start(["reproduce", "--only", "slow"], env=_env(DTRT_TEST_REPRODUCE=root))
    _wait_for(root / "started", proc, timeout=120)
    t0 = time.monotonic()
    stage = int((root / "started").read_text())
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig, (out, err[-3000:])
    assert not _alive(stage), "the stage runs on after its parent stopped"
    time.sleep(max(0.0, 5.0 - (time.monotonic() - t0)))  # past the moment the stage would have written
    assert not (root / "results" / "slow.md").exists()
    assert "Traceback" not in err, err[-3000:]


# --------------------------------------------------------------------------------------------------------
# 4. reproduce --only keeps the other stages' rows
# --------------------------------------------------------------------------------------------------------


def test_reproduce_only_updates_only_its_rows_of_the_index(tmp_path):
    def runner(stage, log):
        log.write_text(f"ran {stage.name}\n")
        return 0

    quiet = lambda *a: None  # noqa: E731
    reproduce.reproduce(True, only=("sweep", "drawing"), progress=quiet, runner=runner, results=tmp_path)
    reproduce.reproduce(True, only=("cotransport",), progress=quiet, runner=runner, results=tmp_path)
    rows = [
        line.split("|")[1].strip()
        for line in (tmp_path / "index.md").read_text().splitlines()
        if line.startswith("| ")
    ]
    assert rows[1:] == ["sweep", "cotransport", "drawing"], rows  # after the header row, in stage order
    reproduce.reproduce(True, only=("sweep",), progress=quiet, runner=lambda s, log: 4, results=tmp_path)
    page = (tmp_path / "index.md").read_text()
    assert "| sweep |" in page and "failed (exit 4)" in page and page.count("| sweep |") == 1
    assert "| drawing |" in page and "| cotransport |" in page


# --------------------------------------------------------------------------------------------------------
# 5. one error boundary
# --------------------------------------------------------------------------------------------------------


def test_training_onto_a_full_disk_is_one_last_error_line(data, tmp_path):
    """Training under a 60 kB file-size limit (``setrlimit(RLIMIT_FSIZE)`` with SIGXFSZ ignored, set by the
    child itself: a ``preexec_fn`` forks this multithreaded JAX process); orbax's first state entry has a
    100 kB file. The last line is the error, naming the cause; no traceback (orbax's background threads,
    asyncio's tasks); orbax's partial temp folder removed. The compilation cache is only read (a write would
    be cut short)."""
    out = tmp_path / "run"
    proc = _start(
        _train_argv(data, out),
        env=_env(DTRT_TEST_CACHE_READ_ONLY=1, DTRT_TEST_FSIZE=60_000),
    )
    stdout, err = proc.communicate(timeout=300)
    assert proc.returncode == 2, (stdout, err[-3000:])
    line = _one_error_line(stdout)
    assert "file too large" in line and str(out) in line, line
    assert "Traceback" not in err and "Event loop is closed" not in err, err[-3000:]
    assert not list(out.glob("*orbax-checkpoint-tmp*"))


@pytest.mark.parametrize(
    "error, words",
    [
        (MemoryError(), ["out of memory", "MemoryError"]),
        (
            ImportError("libfoo.so: failed to map segment", name="jaxlib"),
            ["cannot import jaxlib", "failed to map"],
        ),
        (RuntimeError("Event loop is closed"), ["RuntimeError", "Event loop is closed", "--debug"]),
    ],
    ids=["memory", "import", "event loop"],
)
def test_unexpected_errors_are_one_line_and_debug_shows_them(error, words, monkeypatch, capsys):
    from dtrt_jax.control import dcgt

    def boom(*args, **kwargs):
        raise error

    monkeypatch.setattr(dcgt, "feedback_gains", boom)
    monkeypatch.delenv("DTRT_JAX_DEBUG", raising=False)
    monkeypatch.delenv("DTRT_DEBUG", raising=False)
    with pytest.raises(SystemExit) as e:
        cli.main(["control", "gains"])
    out = capsys.readouterr().out
    assert e.value.code == 2 and len(out.strip().splitlines()) == 1, out
    assert all(w in out for w in words), (words, out)
    with pytest.raises(type(error)):
        cli.main(["control", "gains", "--debug"])
    monkeypatch.setenv("DTRT_JAX_DEBUG", "1")
    with pytest.raises(type(error)):
        cli.main(["control", "gains"])


# --------------------------------------------------------------------------------------------------------
# 7. the compilation cache is optional
# --------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("where", ["DTRT_JAX_CACHE is a file", "read-only home"])
def test_an_unusable_compilation_cache_is_one_warning(where, tmp_path):
    env = _env()
    if where == "DTRT_JAX_CACHE is a file":
        (tmp_path / "cachefile").write_text("not a folder")
        env["DTRT_JAX_CACHE"] = str(tmp_path / "cachefile")
    else:
        env.pop("DTRT_JAX_CACHE")
        env.pop("XDG_CACHE_HOME", None)
        env["HOME"] = "/sys"  # mounted read-only (and not writable even as root)
        assert subprocess.run(["mkdir", "/sys/.cache"], capture_output=True).returncode != 0  # precondition
    proc = _start(["data", "generate-traj100k", "--n", "5", "--out", tmp_path / "g.npz"], env=env)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, (out, err[-3000:])
    warnings = [line for line in err.splitlines() if "warning" in line.lower()]
    assert len(warnings) == 1 and "DTRT_JAX_CACHE" in warnings[0], err[-3000:]
    assert (tmp_path / "g.npz").is_file()


CACHED_PROGRAM = r"""
import sys, jax, jax.numpy as jnp
from dtrt_jax.fileio import enable_compilation_cache
enable_compilation_cache(sys.argv[1], min_compile_secs=0)
print(jax.jit(lambda x: jnp.sin(x) * 2 + 1)(jnp.arange(3.0)).sum())
"""


def test_a_damaged_cache_entry_warns_once_and_is_replaced(tmp_path):
    cache = tmp_path / "cache"

    def run():
        p = subprocess.run(
            [sys.executable, "-c", CACHED_PROGRAM, str(cache)], env=_env(), capture_output=True, text=True
        )
        assert p.returncode == 0, p.stderr[-3000:]
        return p.stderr

    run()
    entries = sorted(cache.glob("*-cache"))
    assert entries  # precondition: the program was stored
    for f in entries:
        f.write_bytes(b"garbage" * 10)
    second, third = run(), run()
    assert third == "", third  # not on every run: the entry was stored anew
    assert "damaged" in second and "DTRT_JAX_CACHE" in second, second  # noticed once, named
    assert sorted(cache.glob("*-cache")) == entries and all(
        f.read_bytes() != b"garbage" * 10 for f in entries
    )
