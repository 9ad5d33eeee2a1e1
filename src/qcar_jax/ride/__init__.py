"""qcar_jax.ride."""
