"""Sharded kNN over 4 (forced CPU) devices equals the single-device knn. The device
count must be set before JAX starts, so the check runs in a fresh interpreter."""

import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.slow   # runs a 4-device subprocess

SCRIPT = textwrap.dedent("""
    import jax, jax.numpy as jnp, numpy as np
    assert jax.device_count() == 4, jax.devices()
    from models import retrieval, sharded_retrieval as sr
    mesh = jax.make_mesh((4,), ("data",))
    rng = np.random.default_rng(0)
    for m, q, d, k in [(1001, 37, 16, 5), (10, 6, 3, 5), (4096, 64, 256, 1)]:
        keys = rng.normal(size=(m, d)).astype(np.float32)
        queries = rng.normal(size=(q, d)).astype(np.float32)
        memory = sr.shard_keys(keys, mesh)
        assert len(memory.keys.sharding.device_set) == 4
        dist, idx = jax.jit(sr.sharded_knn, static_argnums=2)(jnp.asarray(queries), memory, k)
        ref_d, ref_i = retrieval.knn(jnp.asarray(queries), jnp.asarray(keys), k)
        np.testing.assert_array_equal(np.asarray(idx), np.asarray(ref_i))
        np.testing.assert_allclose(np.asarray(dist), np.asarray(ref_d), rtol=1e-6)
        brute = np.argsort(((queries[:, None] - keys[None]) ** 2).sum(-1), axis=1)[:, :k]
        np.testing.assert_array_equal(np.asarray(idx), brute)
    for bad, match in [((jnp.zeros((2, 7)), memory, 1), "queries must be"),
                       ((jnp.zeros((2, 256)), memory, 5000), "k must be")]:
        try:
            sr.sharded_knn(*bad)
        except ValueError as e:
            assert match in str(e), e
        else:
            raise AssertionError(match)
    print("OK")
""")


def test_sharded_knn_equals_single_device_knn_on_4_devices(cpu_devices_env):
  out = subprocess.run([sys.executable, "-c", SCRIPT], env=cpu_devices_env(4), capture_output=True,
                       text=True, timeout=300)
  if out.returncode != 0:
    pytest.fail(out.stdout[-3000:] + out.stderr[-3000:])
  assert out.stdout.strip().endswith("OK")
