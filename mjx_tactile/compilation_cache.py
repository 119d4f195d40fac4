"""JAX's persistent compilation cache for the CLIs: a second run loads the compiled MJX
programs instead of compiling them again (tens of seconds each on CPU and GPU)."""

import os

import jax

ENV_VAR = "MJX_TACTILE_JAX_CACHE"
DEFAULT_DIR = os.path.expanduser("~/.cache/mjx_tactile/jax")


def enable(min_compile_seconds: float = 5.0) -> str:
  """Caches every program that took at least `min_compile_seconds` to compile, in
  $MJX_TACTILE_JAX_CACHE (default ~/.cache/mjx_tactile/jax); returns the directory."""
  directory = os.environ.get(ENV_VAR, DEFAULT_DIR)
  jax.config.update("jax_compilation_cache_dir", directory)
  jax.config.update("jax_persistent_cache_min_compile_time_secs", min_compile_seconds)
  return directory
