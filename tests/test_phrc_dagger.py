"""The iterative (DAgger) rounds' held-out guard (`phrc.dagger`): no held-out scene enters a round's
training set. Scenes are compared by seed and by content (obstacles and human, `dagger.scene_signature`),
from 20 ms episodes (a scene depends on its key only)."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from dtrt_jax import config as C
from dtrt_jax.data import recording_windows, recordings
from dtrt_jax.phrc import dagger
from dtrt_jax.phrc import record as rec_lib

SIM = C.SimConfig(duration=0.02)
RECIPE = C.DaggerRecipe(rounds=3, scenes=4, heldout=4, train_seed=3, train_first=10, heldout_seed=77, sim=SIM)


def scenes(seed: int, first: int, n: int) -> recordings.PHRCRecording:
    return rec_lib.record(SIM, 0, n, seed=seed, first_index=first, batch=4, trim_s=-1.0, backend="cpu")


@pytest.fixture(scope="module")
def held():
    h = dagger.heldout_scenes(RECIPE)
    return dagger.heldout_scenes_recording(RECIPE), h


@pytest.fixture(scope="module")
def rounds():
    return [scenes(*dagger.round_scenes(RECIPE, r)) for r in range(1, RECIPE.rounds + 1)]


def test_the_drivers_scenes_are_disjoint(held, rounds):
    """The rounds' training ranges: none of the held-out seed, no (seed, index) key shared with the held-out
    set or with another round; their episodes' scenes differ from every held-out scene and pass the guard."""
    held_rec, h = held
    ranges = [dagger.round_scenes(RECIPE, r) for r in range(1, RECIPE.rounds + 1)]
    dagger.check_scene_ranges(ranges, h)
    keys = [{(s.seed, s.first + i) for i in range(s.n)} for s in ranges]
    held_keys = {(h.seed, h.first + i) for i in range(h.n)}
    for a, b in itertools.combinations(keys + [held_keys], 2):
        assert not a & b
    train = recording_windows.concat(rounds)
    train_sig = {dagger.scene_signature(train, i) for i in range(train.n_episodes)}
    held_sig = {dagger.scene_signature(held_rec, i) for i in range(held_rec.n_episodes)}
    assert len(train_sig) == train.n_episodes and len(held_sig) == held_rec.n_episodes  # all distinct
    assert not train_sig & held_sig
    dagger.check_heldout(train, h.seed, held_rec)


def test_guard_refuses_a_held_out_seed_range():
    h = dagger.heldout_scenes(RECIPE)
    crafted = dagger.SceneRange(h.seed, 1000, 8)  # other indices, but the held-out seed
    with pytest.raises(dagger.HeldOutError, match="held-out seed 77"):
        dagger.check_scene_ranges([dagger.round_scenes(RECIPE, 1), crafted], h)
    with pytest.raises(C.ConfigError, match="heldout_seed"):
        dataclasses.replace(RECIPE, heldout_seed=RECIPE.train_seed).validate()


def test_guard_refuses_a_held_out_episode_in_the_training_set(held, rounds):
    """A training set with one held-out episode added is refused by its seed; with that episode's seed
    relabelled to the training seed (a crafted bypass), by its scene."""
    held_rec, h = held
    leak = recording_windows.select(held_rec, [2])
    train = recording_windows.concat([rounds[0], leak])
    with pytest.raises(dagger.HeldOutError, match="recorded with the held-out seed 77"):
        dagger.check_heldout(train, h.seed, held_rec)
    relabelled = dataclasses.replace(
        train, episodes={**train.episodes, "seed": np.full(train.n_episodes, RECIPE.train_seed, np.int64)}
    )
    dagger.check_heldout(relabelled, h.seed)  # the seed check alone is blind to it
    with pytest.raises(dagger.HeldOutError, match=f"training episode {train.n_episodes - 1} is the scene"):
        dagger.check_heldout(relabelled, h.seed, held_rec)


def test_run_dagger_refuses_a_base_set_with_held_out_scenes(tmp_path, held, rounds):
    """The driver checks its base set before recording or training anything."""
    held_rec, _ = held
    base = recording_windows.concat([rounds[1], recording_windows.select(held_rec, [0])])
    recordings.save(tmp_path / "base.npz", base)
    recipe = dataclasses.replace(RECIPE, base=tmp_path / "base.npz", out=tmp_path / "run")
    with pytest.raises(dagger.HeldOutError, match="held-out seed"):
        dagger.run_dagger(recipe, log=lambda m: None)
    assert not list((tmp_path / "run").glob("round_*"))


def test_round_table_labels_name_the_basis_of_their_keys():
    """A column labelled "total" holds the metric on the total force (`closed_loop.TOTAL` keys), the others
    the paper's f_r: the round table once showed u_r under "θ(total f_r)"."""
    from dtrt_jax.phrc import closed_loop, dagger

    for k, lab in dagger.FIELDS:
        assert ("total" in lab) == k.endswith(closed_loop.TOTAL), (k, lab)
        assert ("u_r" in lab) == (k in closed_loop.ASSIST), (k, lab)
