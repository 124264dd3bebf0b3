"""dtrt_jax: DTRT human-intent estimation and DCGT role allocation in JAX/Flax, with an MJX pHRC simulator."""

__version__ = "0.1.0"
