"""models/vttb.py, vttb_baselines.py and vttb_registry.py: one mixture per step from every
registered model, the cross-attention block's shapes and masks, time made causal (frame
t + 1 cannot move prediction t), padded frames invisible and out of the loss, ablations
that ignore the dropped modality, one jitted Adam run lowering the loss, and bad configs
and batches refused by name.

Sizes are tiny so that CPU compiles stay short; shapes come from jax.eval_shape (no
compile), the forward passes and losses that need numbers are one compiled program shared
through a module-scoped fixture, and the training steps (slow) are another."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from models import gmm, transformer, vttb
from models import vttb_registry as registry

B, T, A, K = 2, 3, 2, 3   # batch, history, action dim, modes


def tiny_config():
  c = vttb.default_config()
  c.action_dim, c.history = A, T
  c.dim, c.heads, c.layers, c.cross_layers, c.ffn_dim = 16, 2, 1, 1, 32
  c.patch_grid = (2, 3)
  c.backbone.width, c.backbone.stage_sizes, c.backbone.group_size = 8, (1,), 4
  c.head.hidden_sizes, c.head.num_modes = (32,), K
  c.rnn.hidden, c.rnn.layers = 16, 2
  return c


def key(seed):
  # RBG keys compile far faster on CPU than threefry, for the same semantics here
  return jax.random.key(seed, impl="unsafe_rbg")


@pytest.fixture(scope="module")
def batch():
  rng = np.random.default_rng(0)
  return {"depth": rng.random((B, T, 16, 20, 1), dtype=np.float32),
          "tactile": 2 * rng.random((B, T, 12, 16, 1), dtype=np.float32) - 1,
          "proprio": rng.normal(size=(B, T, 7)).astype(np.float32),
          "actions": np.tanh(rng.normal(size=(B, T, A))).astype(np.float32),
          # sequence 1 starts one frame before its episode, as the live policy pads
          "step_is_pad": np.array([[False, False, False], [True, False, False]]),
          "contact": rng.integers(0, 2, (B, T)).astype(np.float32)}


def changed(batch, b, t, keys=("depth", "tactile", "proprio")):
  """The batch with noise added to frame t of sequence b in `keys` (noise, not a constant:
  the norms would remove a constant shift)."""
  rng = np.random.default_rng(10 * b + t)
  out = dict(batch)
  for k in keys:
    x = np.array(batch[k])
    x[b, t] += rng.normal(0.0, 0.5, x[b, t].shape).astype(x.dtype)
    out[k] = x
  return out


def stacked(*batches):
  """Batches stacked on a new leading axis, to run them through one vmapped program."""
  return jax.tree.map(lambda *x: np.stack(x), *batches)


@pytest.mark.parametrize("name", list(registry.MODELS))
def test_every_model_predicts_one_mixture_per_step(name, batch):
  config = tiny_config()
  model = registry.make_policy_model(name, config)
  params = jax.eval_shape(model.init, key(0), batch)
  out = jax.eval_shape(model.apply, params, batch)
  chex.assert_shape(out.logits, (B, T, K))
  chex.assert_shape([out.means, out.stds], (B, T, K, A))
  assert {x.dtype for x in jax.tree.leaves(params)} == {np.dtype("float32")}
  loss, metrics = jax.eval_shape(
      lambda p: registry.policy_loss(p, batch, key(1), name, config), params)
  assert loss.shape == () and all(m.shape == () for m in metrics.values())
  action = jax.eval_shape(lambda p: registry.policy_action(p, batch, key(2), name, config,
                                                           sample=True), params)
  chex.assert_shape(action, (B, A))


def test_ablations_build_only_their_modality(batch):
  config = tiny_config()
  tokens = lambda name: set(jax.eval_shape(registry.make_policy_model(name, config).init,
                                           key(0), batch)["step_tokens"])
  assert {"depth_tokens", "tactile_tokens"} <= tokens("vttb")
  assert "tactile_tokens" not in tokens("no_tactile") and "depth_tokens" in tokens("no_tactile")
  assert "depth_tokens" not in tokens("no_depth") and "tactile_tokens" in tokens("no_depth")
  no_depth = {k: v for k, v in batch.items() if k != "depth"}
  jax.eval_shape(registry.make_policy_model("no_depth", config).init, key(0), no_depth)


def test_bf16_compute_keeps_float32_params_and_outputs(batch):
  config = tiny_config()
  config.compute_dtype = "bfloat16"
  model = registry.make_policy_model("vttb", config)
  params = jax.eval_shape(model.init, key(0), batch)
  assert {x.dtype for x in jax.tree.leaves(params)} == {np.dtype("float32")}
  out = jax.eval_shape(model.apply, params, batch)
  assert {x.dtype for x in out} == {np.dtype("float32")}


def test_bc_vtt_has_contact_and_alignment_terms(batch):
  config = tiny_config()
  params = jax.eval_shape(registry.make_policy_model("bc_vtt", config).init, key(0), batch)
  _, metrics = jax.eval_shape(
      lambda p: registry.policy_loss(p, batch, key(1), "bc_vtt", config), params)
  assert {"contact_bce", "alignment_bce", "nll"} <= set(metrics)


def test_cross_encoder_shapes_and_masks():
  """Queries [B, Q, D] attend a source [B, K, D]: the output is [B, Q, D], and a blocked
  or padded source token moves no query that may not see it."""
  rng = np.random.default_rng(1)
  x = rng.normal(size=(2, 4, 8)).astype(np.float32)
  source = jnp.asarray(rng.normal(size=(2, 5, 8)), jnp.float32)
  pad = np.zeros((2, 5), bool)
  pad[1, 4] = True
  blocked = np.zeros((1, 4, 5), bool)
  blocked[0, :2, 3] = True          # queries 0 and 1 may not see source token 3
  module = transformer.CrossEncoder(2, 2, 16, dropout=0.0)

  @jax.jit
  def run(k):
    params = module.init(k, x, source, pad, blocked)
    apply = lambda s: module.apply(params, x, s, pad, blocked, mutable=["intermediates"])
    out, state = apply(source)
    noise = jax.random.normal(k, source.shape[:1] + source.shape[2:])
    moved3 = apply(source.at[:, 3].add(noise))[0]
    moved4 = apply(source.at[:, 4].add(noise))[0]
    return out, state["intermediates"], moved3, moved4

  out, intermediates, moved3, moved4 = jax.device_get(run(key(0)))
  chex.assert_shape([out, moved3, moved4], (2, 4, 8))
  weights = intermediates["layer0"]["cross_attention"]["attention_weights"][0]
  chex.assert_shape(weights, (2, 2, 4, 5))
  assert np.all(weights[:, :, :2, 3] == 0.0) and np.all(weights[1, :, :, 4] == 0.0)
  np.testing.assert_allclose(moved3[:, :2], out[:, :2], atol=1e-6)
  assert not np.allclose(moved3[:, 2:], out[:, 2:], atol=1e-3)
  np.testing.assert_allclose(moved4[1], out[1], atol=1e-6)        # padded in sequence 1
  assert not np.allclose(moved4[0], out[0], atol=1e-3)


def test_adaptive_pooling_bins_like_pytorch():
  """Bin i of n over a size-m axis averages floor(i m / n) .. ceil((i + 1) m / n) - 1, so
  a 4 x 7 feature map (a 120 x 212 depth image) gives the 5 x 6 patch grid."""
  x = np.random.default_rng(2).normal(size=(1, 4, 7, 3)).astype(np.float32)
  got = np.asarray(vttb.adaptive_average_pool(x, (5, 6)))
  bins = lambda i, m, n: slice(i * m // n, -(-(i + 1) * m // n))
  want = np.array([[x[0, bins(r, 4, 5), bins(c, 7, 6)].mean(axis=(0, 1)) for c in range(6)]
                   for r in range(5)])
  chex.assert_shape(got, (1, 5, 6, 3))
  np.testing.assert_allclose(got[0], want, rtol=1e-5, atol=1e-6)
  np.testing.assert_array_equal(vttb.adaptive_pool_matrix(4, 4), np.eye(4))


@pytest.fixture(scope="module")
def runs(batch):
  """VTTB's mixtures under perturbed inputs, its losses under perturbed actions, and the
  ablations' mixtures under perturbed modalities: one compiled program."""
  config = tiny_config()
  model, no_depth, no_tactile = (registry.make_module(n, config)
                                 for n in ("vttb", "no_depth", "no_tactile"))
  names = ("base", "frame1", "frame0", "padded_frame")
  inputs = stacked(batch, changed(batch, 0, 1), changed(batch, 0, 0), changed(batch, 1, 0))
  action_names = ("base", "padded_action", "valid_action")
  actions = np.stack([batch["actions"]] * 3)
  actions[1, 1, 0] = actions[2, 1, 1] = -0.9
  ablation_names = ("base", "depth", "tactile")
  ablation_inputs = stacked(batch, changed(batch, 0, 0, ("depth",)),
                            changed(batch, 0, 0, ("tactile",)))

  @jax.jit
  def run(k):
    init = lambda m: m.init({"params": k, "dropout": k}, batch)["params"]
    many = lambda m, p, inputs: jax.vmap(lambda b: m.apply({"params": p}, b)[0])(inputs)
    params = init(model)
    losses = jax.vmap(lambda a: registry.policy_loss(
        params, {**batch, "actions": a}, k, "vttb", config, deterministic=True)[0])(actions)
    ablations = {name: many(m, init(m), ablation_inputs)
                 for name, m in (("no_depth", no_depth), ("no_tactile", no_tactile))}
    return many(model, params, inputs), losses, ablations

  out, losses, ablations = jax.device_get(run(key(0)))
  pick = lambda mixture, i: gmm.GMM(*(x[i] for x in mixture))
  return ({n: pick(out, i) for i, n in enumerate(names)},
          {n: losses[i] for i, n in enumerate(action_names)},
          {name: {n: pick(m, i) for i, n in enumerate(ablation_names)}
           for name, m in ablations.items()})


def same(a: gmm.GMM, b: gmm.GMM, index=...) -> bool:
  return all(np.allclose(x[index], y[index], atol=1e-6) for x, y in zip(a, b))


@pytest.mark.slow   # the `runs` program compiles in ~16 s on CPU
def test_prediction_t_sees_frames_up_to_t_only(runs):
  out = runs[0]
  assert same(out["frame1"], out["base"], (0, 0))          # a later frame: unchanged
  assert not same(out["frame1"], out["base"], (0, 1))      # its own frame: changed
  assert not same(out["frame1"], out["base"], (0, 2))
  assert not same(out["frame0"], out["base"], (0, 0))
  assert same(out["frame1"], out["base"], 1)               # other sequences: unchanged


@pytest.mark.slow   # the `runs` program compiles in ~16 s on CPU
def test_padded_frames_are_invisible_and_out_of_the_loss(runs):
  out, losses = runs[0], runs[1]
  assert same(out["padded_frame"], out["base"], (1, slice(1, None)))
  assert losses["padded_action"] == losses["base"]
  assert losses["valid_action"] != losses["base"]


@pytest.mark.slow   # the backward pass through two ResNets compiles in ~20-40 s on CPU
def test_adam_steps_lower_the_loss(batch):
  """8 jitted Adam steps (dropout on) on a fixed batch lower VTTB's deterministic loss."""
  config = tiny_config()
  model = registry.make_policy_model("vttb", config)
  optimizer = optax.adam(3e-3)
  loss = lambda p, k, det: registry.policy_loss(p, batch, k, "vttb", config, det)[0]

  @jax.jit
  def train(params, k):
    def step(carry, k):
      p, opt_state = carry
      updates, opt_state = optimizer.update(jax.grad(loss)(p, k, False), opt_state, p)
      return (optax.apply_updates(p, updates), opt_state), None

    (trained, _), _ = jax.lax.scan(step, (params, optimizer.init(params)),
                                   jax.random.split(k, 8))
    return loss(params, k, True), loss(trained, k, True)

  before, after = jax.device_get(train(model.init(key(0), batch), key(1)))
  assert np.isfinite(after) and after < before - 0.1


@pytest.mark.slow   # the `runs` program compiles in ~16 s on CPU
def test_ablations_ignore_the_dropped_modality(runs):
  ablations = runs[2]
  assert same(ablations["no_depth"]["depth"], ablations["no_depth"]["base"])
  assert not same(ablations["no_depth"]["tactile"], ablations["no_depth"]["base"])
  assert same(ablations["no_tactile"]["tactile"], ablations["no_tactile"]["base"])
  assert not same(ablations["no_tactile"]["depth"], ablations["no_tactile"]["base"])


@pytest.mark.parametrize("edit, message", [
    (lambda c: setattr(c, "modalities", "rgb"), "modalities must be one of depth"),
    (lambda c: c.update(dim=30, heads=4), r"dim \(30\) must be divisible by heads \(4\)"),
    (lambda c: setattr(c, "patch_grid", (5,)), "patch_grid must be two positive integers"),
    (lambda c: setattr(c, "cross_layers", -1), "cross_layers must be an integer >= 0"),
    (lambda c: setattr(c.head, "min_std", 0.0), r"head.min_std must be in \(0, 1\)"),
    (lambda c: setattr(c.head, "num_modes", 0), "head.num_modes must be a positive integer"),
    (lambda c: setattr(c.backbone, "stage_sizes", ()), "backbone.stage_sizes must be"),
    (lambda c: setattr(c, "compute_dtype", "float16"), "compute_dtype must be one of"),
    (lambda c: setattr(c.rnn, "layers", 0), "rnn.layers must be a positive integer"),
    (lambda c: setattr(c, "history", 1), "vtt.alignment_weight > 0 needs history >= 2"),
    (lambda c: setattr(c, "dropout", 1.0), r"dropout must be in \[0, 1\)"),
    (lambda c: c.head.__setattr__("std", 1.0), "unknown config key 'head.std'"),
])
def test_bad_configs_are_refused_by_name(edit, message):
  config = tiny_config()
  edit(config)
  with pytest.raises(ValueError, match=message):
    registry.make_policy_model("vttb", config)


def test_unknown_models_and_bad_batches_are_refused(batch):
  with pytest.raises(ValueError, match="unknown model 'act'; valid models: vttb, no_tactile"):
    registry.make_policy_model("act", tiny_config())
  model = registry.make_policy_model("vttb", tiny_config())
  with pytest.raises(ValueError, match="batch lacks 'tactile'"):
    model.init(key(0), {k: v for k, v in batch.items() if k != "tactile"})
  with pytest.raises(ValueError, match="batch has T = 2 steps, history is 3"):
    model.init(key(0), {k: v[:, :2] for k, v in batch.items()})
  with pytest.raises(ValueError, match=r"actions must be \[B, T, action_dim=2\]"):
    model.init(key(0), {**batch, "actions": batch["actions"][..., :1]})
