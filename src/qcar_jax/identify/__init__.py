"""qcar_jax.identify."""
