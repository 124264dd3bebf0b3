"""Episodes and sweeps sharded over devices: the same ``jit(batch_map(rollout))`` as `sim.runner.make_runner`, with
the episode axis split over a `dtrt_jax.parallel` mesh (axis "data") and the shared controller params
replicated. Episodes are independent, so the compiled program has no collectives: each device runs its
slice, and the outcome of episode i is that of the unsharded batch (same key, same program per episode).

Batch sizes: the functions here need the episode count to be a multiple of the device count (a clear
error otherwise); ``parallel.run_padded(run, ...)`` accepts any count by repeating the last episode up to
the next multiple and dropping the extra results.

    mesh = parallel.make_mesh()                       # every GPU (of every host after initialize_distributed)
    sim = episode.make_simulator(cfg, controller)
    run = sharded.batched(sim, mesh)
    ep = run(keys, params, case, with_human)          # keys (B,), B % n_devices == 0
    ep = parallel.run_padded(run, keys, params, case, with_human)   # any B
    sweep = sharded.sweep(sim, mesh)                  # params batched too: (B, ...) leaves, e.g. gains
"""

from __future__ import annotations

from collections.abc import Callable

from jax.sharding import Mesh

from dtrt_jax import parallel
from dtrt_jax.sim.episode import Simulator


def batched(sim: Simulator, mesh: Mesh) -> Callable:
    """``run(keys (B,), params (shared), case (B,), with_human (B,)) -> Episode (B, ...)``, split over
    ``mesh`` (outputs stay split; ``parallel.gather`` or ``np.asarray`` brings them to the host)."""
    return parallel.sharded_jit(
        parallel.batch_map(sim.rollout, in_axes=(0, None, 0, 0)), mesh, (0, None, 0, 0)
    )


def sweep(sim: Simulator, mesh: Mesh) -> Callable:
    """``run(keys (B,), params (B, ...), case (B,), with_human (B,)) -> Episode (B, ...)``: every episode
    with its own controller params (a sweep over gains, kappa_max, alpha, ...), split over ``mesh``."""
    return parallel.sharded_jit(parallel.batch_map(sim.rollout, in_axes=(0, 0, 0, 0)), mesh, (0, 0, 0, 0))
