"""qcar_jax.steady."""
