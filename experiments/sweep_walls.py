"""The κ/α sweep's walls with a cold and a warm compilation cache, from `gpu_session.sh`'s sweep stage.

The stage appends one line per run to ``<misc>/sweep_walls.txt`` (``<name> cache=<c> flags=<f> wall_s=<s>``)
and keeps each run's log ``<misc>/sweep_<name>.log``, whose chunk lines read ``episodes a-b in T s -> ...``.
This writes, for every run of the given folders (a run named twice is taken from the first folder): the
whole command's wall, each chunk's time and size, the cache folder and whether a run of that folder came
before it (warm) or not (cold).

    python experiments/sweep_walls.py --misc /tmp/misc --out $OUT/sweep_gpu_cache.json
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import tyro

from dtrt_jax import config as C
from dtrt_jax.fileio import write_text

WALL = re.compile(r"^(\S+) cache=(\S+) flags=(\S+) wall_s=([0-9.]+)$")
CHUNK = re.compile(r"episodes (\d+)-(\d+) in ([0-9.]+) s ->")


@dataclasses.dataclass(frozen=True)
class Config(C.Checked):
    misc: tuple[Path, ...]
    """the stage's folders (``sweep_walls.txt`` and the logs), in the order the runs happened"""
    out: Path
    device: str = ""
    """the card, e.g. the first line of ``gpu.txt`` (default: read from ``<misc>/gpu.txt``)"""


def runs_of(misc: Path, seen_caches: set[str]) -> list[dict]:
    """The runs of one stage folder; ``seen_caches`` (updated) holds the cache folders used before."""
    walls = misc / "sweep_walls.txt"
    if not walls.is_file():
        raise FileNotFoundError(f"{walls}: no sweep walls (run gpu_session.sh's sweep stage first)")
    out = []
    for i, line in enumerate(walls.read_text().splitlines(), 1):
        m = WALL.match(line.strip())
        if m is None:
            raise ValueError(f"{walls}:{i}: expected '<name> cache=<c> flags=<f> wall_s=<s>', got {line!r}")
        name, cache, flags, wall = m.groups()
        log = misc / f"sweep_{name}.log"
        chunks = (
            [(int(a), int(b), float(t)) for a, b, t in CHUNK.findall(log.read_text())]
            if log.is_file()
            else []
        )
        out.append({
            "name": name, "cache_dir": f"/tmp/cache_{cache}", "xla_flags": flags, "wall_s": float(wall),
            "chunk": chunks[0][1] - chunks[0][0] + 1 if chunks else None, "chunk_s": [t for _, _, t in chunks],
            "cache": "warm (a run with this cache folder before it)" if cache in seen_caches else "cold (a new cache folder)",
        })  # fmt: skip
        seen_caches.add(cache)
    return out


def run(cfg: Config) -> dict:
    runs, names, seen = [], set(), set()
    for misc in cfg.misc:
        for r in runs_of(misc, seen):
            if r["name"] not in names:
                names.add(r["name"])
                runs.append(r)
    device = cfg.device or (cfg.misc[0] / "gpu.txt").read_text().strip().splitlines()[-1]
    report = {
        "what": "kappa/alpha sweep with DTRT in the loop, 1024 scenes x 15 settings x 10 s (MJX), wall of the whole "
        "process (python start, imports, compile or cache load, run, tables) and each chunk's time, with JAX's "
        "persistent compilation cache cold and warm",
        "how": "experiments/gpu_session.sh's sweep stage (SWEEP_RUNS, SWEEP_CHUNK); experiments/sweep_walls.py",
        "device": device,
        "runs": runs,
    }
    write_text(cfg.out, json.dumps(report, indent=1) + "\n")
    return report


if __name__ == "__main__":
    run(tyro.cli(Config))
