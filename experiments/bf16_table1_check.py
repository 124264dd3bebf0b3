"""DTRT's bfloat16 predictions on Table I's protocol: the shipped Traj100k checkpoint evaluated on the same
test windows twice, the network in float32 and in bfloat16 (`models.transformer_cvae.make_model`'s
``compute_dtype_name``), most likely and best-of-20 ADE/FDE (mm) and their differences against the bound the
option must keep: |ΔADE| ≤ 0.1 mm (issue 31). Best-of-20 draws the same keys in both dtypes.

    python experiments/bf16_table1_check.py                       # data/traj100k_generated.npz (generated if missing)

Writes ``<results>/bf16_table1_check.md|json``.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import time
from pathlib import Path

import jax
import tyro

from dtrt_jax import config as C
from dtrt_jax.data import traj100k
from dtrt_jax.fileio import enable_compilation_cache, write_text
from dtrt_jax.training import evaluate

BOUND_MM = 0.1
"""the largest |ΔADE| (most likely and best-of-20) the bfloat16 option may cost against float32"""


@dataclasses.dataclass(frozen=True)
class Config(C.Checked):
    checkpoint: Path = Path("checkpoints/dtrt_traj100k")
    data: Path = Path("data/traj100k_generated.npz")
    """Table I's trajectory file (generated with the default generator when missing)"""
    generate_n: int = 100_000
    n_samples: int = 20
    results: Path = Path("results")
    cache: Path | None = None

    def check(self) -> None:
        C.require(self, ">=1", "generate_n", "n_samples")


def compare(fp32: dict, bf16: dict, n_samples: int) -> dict:
    """{metric: {float32, bfloat16, diff, within}} for ML and best-of-N ADE/FDE (mm); ``within`` for the
    ADEs against `BOUND_MM`."""
    out = {}
    for group in ("most_likely", f"best_of_{n_samples}"):
        for m in ("ade_mm", "fde_mm"):
            a, b = fp32[group][m], bf16[group][m]
            row = {"float32": a, "bfloat16": b, "diff": b - a}
            if m == "ade_mm":
                row["within"] = abs(b - a) <= BOUND_MM
            out[f"{group}.{m}"] = row
    return out


def run(cfg: Config) -> dict:
    enable_compilation_cache(cfg.cache)
    if not cfg.data.exists():
        t0 = time.perf_counter()
        traj100k.save(cfg.data, traj100k.generate(C.Traj100kGeneratorConfig(n=cfg.generate_n)))
        print(f"generated {cfg.data} ({cfg.generate_n} trajectories) in {time.perf_counter() - t0:.0f} s")
    ts = traj100k.load(cfg.data)
    res, secs = {}, {}
    for dt in ("float32", "bfloat16"):
        t0 = time.perf_counter()
        res[dt] = evaluate.evaluate_checkpoint(cfg.checkpoint, ts, cfg.n_samples, compute_dtype=dt)
        secs[dt] = time.perf_counter() - t0
        r = res[dt]
        print(
            f"{dt}: ML ADE/FDE {r['most_likely']['ade_mm']:.3f}/{r['most_likely']['fde_mm']:.3f} mm ({secs[dt]:.0f} s)"
        )
    cmp = compare(res["float32"], res["bfloat16"], cfg.n_samples)
    ok = all(v["within"] for v in cmp.values() if "within" in v)
    report = {
        "what": "DTRT's Table I ADE/FDE with the network in float32 and in bfloat16, the same test windows",
        "checkpoint": str(cfg.checkpoint),
        "data": str(cfg.data),
        "n_windows": res["float32"]["n_windows"],
        "bound_mm": BOUND_MM,
        "within_bound": ok,
        "metrics": cmp,
        "seconds": secs,
        "machine": {"device": str(jax.devices()[0]), "platform": platform.platform(), "jax": jax.__version__},
    }
    lines = [
        "# DTRT in bfloat16 on Table I's protocol",
        "",
        f"`{cfg.checkpoint}` on the test windows of `{cfg.data}` ({report['n_windows']} windows), the network in "
        f"float32 and in bfloat16 (`compute_dtype`), best-of-{cfg.n_samples} with the same keys; "
        f"{jax.devices()[0].device_kind}. Bound: |ΔADE| ≤ {BOUND_MM} mm.",
        "",
        "| metric | float32 [mm] | bfloat16 [mm] | Δ [mm] | within the bound |",
        "| --- | --- | --- | --- | --- |",
    ]
    for k, v in cmp.items():
        w = "" if "within" not in v else ("yes" if v["within"] else "**no**")
        lines.append(f"| {k} | {v['float32']:.4f} | {v['bfloat16']:.4f} | {v['diff']:+.4f} | {w} |")
    lines += ["", f"All ADEs within {BOUND_MM} mm: **{'yes' if ok else 'no'}**.", ""]
    write_text(cfg.results / "bf16_table1_check.json", json.dumps(report, indent=1))
    write_text(cfg.results / "bf16_table1_check.md", "\n".join(lines))
    print("\n".join(lines))
    return report


if __name__ == "__main__":
    run(tyro.cli(Config))
