"""core: dotted config keys, atomic writes and tree_where against hand-computed cases."""

import json
import os
import stat

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from ml_collections import config_dict

from core import dotted, files
from core.numerics import safe_norm
from core.trees import tree_where


def test_flatten_and_check_known_name_the_key_and_the_valid_ones():
  cfg = config_dict.create(a=1, ppo=config_dict.create(num_envs=2, lr=3.0), seen=[{"x": 1}])
  assert dotted.flatten(cfg) == {"a": 1, "ppo.num_envs": 2, "ppo.lr": 3.0, "seen": [{"x": 1}]}
  assert dotted.flatten({"a": {"b": {"c": 1}}, "d": 2}) == {"a.b.c": 1, "d": 2}
  dotted.check_known(["ppo.lr", "a", "seen"], cfg)
  with pytest.raises(ValueError,
                     match=r"'ppo.num_env'; valid keys under ppo: ppo.lr, ppo.num_envs$"):
    dotted.check_known(["ppo.num_env"], cfg)
  with pytest.raises(ValueError, match=r"'bogus'; valid keys: a, ppo.lr, ppo.num_envs, seen$"):
    dotted.check_known(["bogus"], cfg)
  with pytest.raises(ValueError, match="'a.b'; valid keys: a, "):   # through a leaf
    dotted.check_known(["a.b"], cfg)


def test_atomic_write_replaces_whole_or_leaves_the_old_file(tmp_path):
  path = str(tmp_path / "sub" / "x.json")
  files.write_json(path, {"v": 1})
  assert files.read_json(path) == {"v": 1}
  with pytest.raises(RuntimeError):
    with files.atomic_path(path) as tmp:
      with open(tmp, "w") as f:
        f.write('{"v": 2')              # half a file, then a crash
      raise RuntimeError("killed")
  assert files.read_json(path) == {"v": 1}
  assert os.listdir(tmp_path / "sub") == ["x.json"]   # no temporary left behind
  files.write_text(path, json.dumps({"v": 3}))
  assert files.read_json(path) == {"v": 3}


def test_files_get_the_users_umask_not_mkstemps_0600(tmp_path):
  old = os.umask(0o022)
  try:
    files.write_text(str(tmp_path / "a.txt"), "x")
  finally:
    os.umask(old)
  assert stat.S_IMODE(os.stat(tmp_path / "a.txt").st_mode) == 0o644


def test_tree_where_broadcasts_the_batch_predicate_over_each_leaf():
  pred = jnp.array([True, False])
  a = {"x": jnp.ones((2, 3)), "y": jnp.array([1, 2])}
  b = {"x": jnp.zeros((2, 3)), "y": jnp.array([7, 8])}
  out = tree_where(pred, a, b)
  np.testing.assert_array_equal(out["x"], [[1, 1, 1], [0, 0, 0]])
  np.testing.assert_array_equal(out["y"], [1, 8])


def test_safe_norm_is_the_norm_with_a_finite_gradient_at_zero():
  np.testing.assert_allclose(safe_norm(jnp.array([3.0, 4.0])), 5.0, rtol=1e-6)
  grad = jax.grad(lambda x: safe_norm(x))(jnp.zeros(3))
  np.testing.assert_array_equal(grad, np.zeros(3))
