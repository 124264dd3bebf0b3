"""dtrt_jax: DTRT human-intent estimation and DCGT role allocation in JAX/Flax, with an MJX pHRC simulator.

``dtrt_jax.load_predictor(checkpoint_dir)`` loads a trained trajectory model (see
``dtrt_jax.training.predictor``); everything else lives in the subpackages.
"""

__version__ = "0.1.0"


def load_predictor(directory, rate_hz=None, compute_dtype="float32"):
    """A trained checkpoint as a predictor of future positions; see ``dtrt_jax.training.predictor``."""
    from dtrt_jax.training.predictor import load_predictor as _load

    return _load(directory, rate_hz=rate_hz, compute_dtype=compute_dtype)
