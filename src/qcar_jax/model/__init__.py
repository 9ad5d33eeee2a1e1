"""qcar_jax.model."""
