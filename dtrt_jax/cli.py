"""`dtrt <command>`: the command-line shell. Thin: each command parses a config, calls library functions,
and prints or writes files. Heavy imports stay inside ``run`` so that ``dtrt --help`` is instant.

Every command is a frozen dataclass (tyro turns its fields into flags) with a ``run`` method. Groups
(``dtrt data ...``) are dataclasses holding a union of their subcommands.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from pathlib import Path
from typing import Annotated, Union

import tyro

from dtrt_jax import config as C

Positional = tyro.conf.Positional


def _console():
    from rich.console import Console

    return Console()


def _fail(msg: str) -> None:
    _console().print(f"[bold red]error:[/] {msg}")
    raise SystemExit(2)


# --------------------------------------------------------------------------------------------------------
# dtrt data ...
# --------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class DataImportTraj100k:
    """Import the original Traj100k file (a pickle named .json) through a restricted unpickler."""

    file: Positional[Path]
    out: Path = Path("data/traj100k.npz")
    min_length: int | None = None
    """drop trajectories shorter than this many samples (default: the shortest the protocol can window)"""

    def run(self) -> None:
        from dtrt_jax.data import traj100k, windows

        min_len = self.min_length if self.min_length is not None else windows.min_length(C.WindowConfig())
        ts, dropped = traj100k.read_traj100k_pickle(self.file, min_length=min_len)
        traj100k.save(self.out, ts)
        con = _console()
        if dropped:
            con.print(f"dropped {dropped} trajectories shorter than {min_len} samples")
        con.print(f"wrote {self.out}: {ts.n} trajectories, {ts.ee_pos.shape[0]} samples at {ts.frequency} Hz")


@dataclasses.dataclass(frozen=True)
class DataGenerateTraj100k:
    """Generate a Traj100k-style set (batched JAX, kinematic end-effector with a noisy servo)."""

    gen: Annotated[C.Traj100kGeneratorConfig, tyro.conf.arg(name="")] = C.Traj100kGeneratorConfig()
    out: Path = Path("data/traj100k_generated.npz")

    def run(self) -> None:
        from dtrt_jax.data import traj100k
        from dtrt_jax.fileio import enable_compilation_cache

        enable_compilation_cache()
        ts = traj100k.generate(self.gen, progress=_progress_callback("generating"))
        traj100k.save(self.out, ts)
        _console().print(f"wrote {self.out}: {ts.n} trajectories, {ts.ee_pos.shape[0]} samples")


@dataclasses.dataclass(frozen=True)
class DataStats:
    """Trajectory statistics and reference-predictor ADE/FDE (mm) on the test windows."""

    file: Positional[Path]
    json: Path | None = None
    """also write the statistics as JSON here"""
    window: Annotated[C.WindowConfig, tyro.conf.arg(name="")] = C.WindowConfig()

    def run(self) -> None:
        from dtrt_jax.data import traj100k
        from dtrt_jax.training import evaluate

        ts = traj100k.load(self.file)
        report = evaluate.data_report(ts, self.window)
        _console().print(evaluate.format_data_report(report, title=str(self.file)))
        if self.json is not None:
            import json

            from dtrt_jax.fileio import write_text

            write_text(self.json, json.dumps(report, indent=2))
            _console().print(f"wrote {self.json}")


DataCommands = Union[  # noqa: UP007 (tyro needs a runtime Union of Annotated types)
    Annotated[DataImportTraj100k, tyro.conf.subcommand("import-traj100k")],
    Annotated[DataGenerateTraj100k, tyro.conf.subcommand("generate-traj100k")],
    Annotated[DataStats, tyro.conf.subcommand("stats")],
]


@dataclasses.dataclass(frozen=True)
class Data:
    """Data sets: import, generate, inspect."""

    cmd: tyro.conf.OmitSubcommandPrefixes[DataCommands]

    def run(self) -> None:
        self.cmd.run()


# --------------------------------------------------------------------------------------------------------
# dtrt demo
# --------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Demo:
    """Quick end-to-end demo on built-in defaults (CPU, a few minutes): writes results/demo/."""

    out: Path = Path("results/demo")
    n: int = 3000
    """trajectories in the demo's generated set"""
    seed: int = 0

    def run(self) -> None:
        from dtrt_jax import demo

        demo.run_demo(out=self.out, n=self.n, seed=self.seed, console=_console())


# --------------------------------------------------------------------------------------------------------
# shared helpers
# --------------------------------------------------------------------------------------------------------


def _progress_callback(label: str):
    """A ``progress(done, total)`` callback drawing a rich progress bar (closed when done == total)."""
    from rich.progress import Progress

    state: dict = {}

    def progress(done: int, total: int) -> None:
        if "bar" not in state:
            state["bar"] = Progress(transient=False)
            state["bar"].start()
            state["task"] = state["bar"].add_task(label, total=total)
        state["bar"].update(state["task"], completed=done, total=total)
        if done >= total:
            state["bar"].stop()
            state.clear()

    return progress


Commands = Union[  # noqa: UP007 (tyro needs a runtime Union of Annotated types)
    Annotated[Demo, tyro.conf.subcommand("demo")],
    Annotated[Data, tyro.conf.subcommand("data")],
]


def main(argv: list[str] | None = None) -> None:
    cmd = tyro.cli(Commands, args=argv if argv is not None else sys.argv[1:], prog="dtrt")
    try:
        cmd.run()
    except (ValueError, FileNotFoundError) as e:
        # Library code raises these with messages naming the file, field and value; a traceback would bury
        # them. DTRT_DEBUG=1 shows it anyway.
        if os.environ.get("DTRT_DEBUG"):
            raise
        _fail(str(e))


if __name__ == "__main__":
    main()
