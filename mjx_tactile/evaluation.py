"""Batched closed-loop evaluation of any policy in any env: one jitted program runs E
episodes (vmap) of a fixed length (lax.scan) and returns per-episode metrics, with
success rates summarised by Wilson intervals. Every job's evaluation goes through it.

An episode ends at its first `done`; the state is frozen from then on, so the metrics
count only the live steps. Shapes: E episodes, T steps.
"""

import math
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from core.trees import scan_batch, tree_where

# (policy params, observation) -> action
PolicyFn = Callable[[Any, jax.Array], jax.Array]


def make_evaluator(reset_fn: Callable, step_fn: Callable, policy_fn: Callable,
                   episode_length: int, ctrl_dt: float, peak: Sequence[str] = ("force",),
                   flags: Sequence[str] = ("safety_stop", "blowup"), record: int = 0,
                   record_fn: Callable | None = None, policy_init: Callable | None = None,
                   success_key: str = "success", jit: bool = True):
  """A jitted `(policy_params, reset_args, keys [E]) -> per-episode metrics [E]` (not jitted
  with `jit` False: for a caller that jits it inside its own program).

  `reset_fn(key, reset_args) -> State` starts an episode (`reset_args` is any pytree,
  shared by the episodes: per-episode gains, runtime randomization, ...); `step_fn(state,
  action) -> State`. The policy is `policy_fn(params, obs) -> action`, or, with
  `policy_init(params) -> policy state` (a pytree per episode: a history, ACT's chunks),
  `policy_fn(params, obs, policy state) -> (action, policy state)`.

  Metrics: `success` (the env's `metrics[success_key]` was ever > 0 while live) and
  `time_to_insert` (s to the first success, nan if never), the largest value of each
  `peak` metric, and whether each `flags` metric was ever > 0. With `record` > 0 it
  also returns `record_fn(state)` stacked over time [record, T, ...] and
  `record_fn(first state)` [record, ...] of the first `record` episodes.
  """
  if policy_init is None:
    stateful = lambda params, obs, policy_state: (policy_fn(params, obs), policy_state)
    start_policy = lambda params: ()
  else:
    stateful, start_policy = policy_fn, policy_init

  def run(params, reset_args, keys):
    first = jax.vmap(reset_fn, in_axes=(0, None))(keys, reset_args)

    def start(state):
      return ((state, start_policy(params)), jnp.zeros((), bool), jnp.full((), jnp.nan),
              {k: jnp.zeros(()) for k in peak}, {k: jnp.zeros((), bool) for k in flags})

    def body(carry):
      (state, policy_state), done, t_success, peaks, flagged = carry
      action, next_policy_state = stateful(params, state.obs, policy_state)
      nxt = step_fn(state, action)
      live = ~done
      step = state.info["step_count"] + 1
      success = live & (nxt.metrics[success_key] > 0)
      t_success = jnp.where(success & ~jnp.isfinite(t_success), step * ctrl_dt, t_success)
      peaks = {k: jnp.where(live, jnp.maximum(v, nxt.metrics[k]), v) for k, v in peaks.items()}
      flagged = {k: v | (live & (nxt.metrics[k] > 0)) for k, v in flagged.items()}
      done = done | (nxt.done > 0)
      keep = tree_where(done & ~live, (state, policy_state), (nxt, next_policy_state))
      return (keep, done, t_success, peaks, flagged), (record_fn(keep[0]) if record else None)

    (_, _, t_success, peaks, flagged), recorded = scan_batch(start, body, first,
                                                             episode_length)
    out = {"success": jnp.isfinite(t_success), "time_to_insert": t_success}
    out.update({f"peak_{k}": v for k, v in peaks.items()})
    out.update(flagged)
    if record:
      episodes = jax.tree.map(lambda x: jnp.swapaxes(x[:, :record], 0, 1), recorded)
      recorded_first = jax.tree.map(lambda x: x[:record], first)
      return out, (episodes, jax.vmap(record_fn)(recorded_first))
    return out

  return jax.jit(run) if jit else run


def _signature(args) -> tuple:
  leaves, tree = jax.tree.flatten(args)
  return tree, tuple((tuple(np.shape(x) if not hasattr(x, "shape") else x.shape),
                      np.dtype(x.dtype if hasattr(x, "dtype") else np.result_type(x)),
                      bool(getattr(x, "weak_type", False))) for x in leaves)


def precompiled(jitted, *example):
  """`jitted` compiled ahead of time for arguments like `example` (arrays or
  jax.ShapeDtypeStruct), as a callable: arguments of that signature (tree, shapes,
  dtypes, weak types) run the compiled program, any others go to `jitted` (which compiles
  for them). Compiling releases the GIL, so a thread can do it while another trains."""
  compiled = jitted.lower(*example).compile()
  signature = _signature(example)

  def call(*args):
    return compiled(*args) if _signature(args) == signature else jitted(*args)
  return call


def evaluate(evaluator, params, reset_args, keys, batch: int) -> dict:
  """`evaluator` over `keys` [E] in batches of min(`batch`, E); per-episode metrics
  concatenated as NumPy arrays [E]. `keys` may be a pytree of [E, ...] leaves (a key and
  per-episode reset values, as the reset function reads them). One compile: a short last
  batch is filled with the first episodes again and its extra episodes dropped (a smaller
  shape would compile anew, ~60 s for the peg evaluator on a GPU)."""
  num = len(jax.tree.leaves(keys)[0])
  batch = max(1, min(batch, num))
  padded = num + -num % batch
  keys = jax.tree.map(lambda x: x[np.arange(padded) % num], keys)
  outs = [jax.device_get(evaluator(params, reset_args,
                                   jax.tree.map(lambda x, i=i: x[i:i + batch], keys)))
          for i in range(0, padded, batch)]
  return {k: np.concatenate([o[k] for o in outs])[:num] for k in outs[0]}


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
  """95% Wilson score interval of a rate of `successes` in `n`."""
  if n == 0:
    return float("nan"), float("nan")
  p = successes / n
  centre = (p + z * z / (2 * n)) / (1 + z * z / n)
  half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
  # the bounds contain p exactly (at 0 or n successes rounding leaves them 1e-19 off)
  return min(centre - half, p), max(centre + half, p)


def summarise(out: dict) -> dict:
  """Episode metrics [E] -> success rate with its 95% Wilson interval, mean time to
  insert over the successes, mean and max peak force, safety-stop and blow-up counts."""
  success = np.asarray(out["success"]).astype(bool)
  n, s = len(success), int(success.sum())
  lo, hi = wilson_interval(s, n)
  times = np.asarray(out["time_to_insert"])[success]
  peak = np.asarray(out["peak_force"])
  return {"episodes": n, "successes": s, "success_rate": s / n, "ci95": [lo, hi],
          "time_to_insert_mean": float(times.mean()) if s else float("nan"),
          "peak_force_mean": float(peak.mean()), "peak_force_max": float(peak.max()),
          "safety_stops": int(np.asarray(out["safety_stop"]).sum()),
          "blowups": int(np.asarray(out["blowup"]).sum())}


def scene_groups(conditions: list[tuple[str, dict]], runtime_keys: Sequence[str]
                 ) -> list[list[tuple[str, dict]]]:
  """(split, condition overrides) grouped by everything but their runtime randomization
  (`runtime_keys`, without the "randomization." prefix), in first-seen order: the
  conditions of one group build the same scene and share one compiled evaluator."""
  groups: dict = {}
  for split, condition in conditions:
    scene = tuple(sorted((k, v) for k, v in condition.items()
                         if k.removeprefix("randomization.") not in runtime_keys))
    groups.setdefault(scene, []).append((split, condition))
  return list(groups.values())
