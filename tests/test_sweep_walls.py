"""`experiments/sweep_walls.py`: the sweep stage's walls and chunk lines read back, cold and warm by cache."""

import json

import pytest

from experiments import sweep_walls


def _stage(d, lines, logs):
    d.mkdir()
    (d / "sweep_walls.txt").write_text("\n".join(lines) + "\n")
    (d / "gpu.txt").write_text("name, memory.total [MiB]\nNVIDIA H200, 143771 MiB\n")
    for name, text in logs.items():
        (d / f"sweep_{name}.log").write_text(text)
    return d


def test_walls_chunks_and_cache_state_by_hand(tmp_path):
    a = _stage(tmp_path / "a", ["cold cache=c1 flags=- wall_s=109.8", "warm cache=c1 flags=- wall_s=68.4"],
               {"cold": "episodes 0-255 in 72.7 s -> x\nepisodes 256-511 in 7.3 s -> y\n",
                "warm": "episodes 0-255 in 31.7 s -> x\n"})  # fmt: skip
    b = _stage(tmp_path / "b", ["cold cache=c9 flags=at0 wall_s=1.0", "big cache=c2 flags=- wall_s=115.9"],
               {"big": "episodes 0-1023 in 99.5 s -> z\n"})  # fmt: skip
    out = tmp_path / "walls.json"
    rep = sweep_walls.run(sweep_walls.Config(misc=(a, b), out=out))
    assert json.loads(out.read_text()) == rep and rep["device"] == "NVIDIA H200, 143771 MiB"
    got = {r["name"]: (r["wall_s"], r["chunk"], r["chunk_s"], r["cache"].split()[0]) for r in rep["runs"]}
    # the second folder's "cold" is a repeated name: the first folder's run is kept
    assert got == {
        "cold": (109.8, 256, [72.7, 7.3], "cold"),
        "warm": (68.4, 256, [31.7], "warm"),
        "big": (115.9, 1024, [99.5], "cold"),
    }


def test_a_malformed_wall_line_names_the_file_and_line(tmp_path):
    d = _stage(tmp_path / "a", ["cold cache=c1 wall_s=1"], {})
    with pytest.raises(ValueError, match=r"sweep_walls.txt:1"):
        sweep_walls.run(sweep_walls.Config(misc=(d,), out=tmp_path / "o.json"))
