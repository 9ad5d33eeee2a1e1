"""qcar_jax.transient."""
