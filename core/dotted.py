"""Dotted config keys (`scene.peg_size`): flattening nested mappings and refusing keys a
config lacks, with the valid keys listed."""

from typing import Any, Iterable, Mapping


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
  """{"a": {"b": 1}, "c": 2} -> {"a.b": 1, "c": 2}. Any mapping (dict, ConfigDict) is a
  branch; everything else is a leaf."""
  out = {}
  for key, value in tree.items():
    if hasattr(value, "items"):
      out.update(flatten(value, f"{prefix}{key}."))
    else:
      out[f"{prefix}{key}"] = value
  return out


def check_known(keys: Iterable[str], config: Mapping[str, Any]) -> None:
  """Raise ValueError for the first dotted key that is not a leaf of `config`, listing the
  valid keys under the deepest branch of `config` that its path reaches."""
  leaves = flatten(config)
  for key in keys:
    if key in leaves:
      continue
    path = key.split(".")
    node, depth = config, 0
    while depth < len(path) - 1 and hasattr(node, "items") and path[depth] in node \
        and hasattr(node[path[depth]], "items"):
      node, depth = node[path[depth]], depth + 1
    branch = ".".join(path[:depth])
    valid = sorted(flatten(node, branch + "." if branch else ""))
    where = f" under {branch}" if branch else ""
    raise ValueError(f"unknown config key {key!r}; valid keys{where}: {', '.join(valid)}")
