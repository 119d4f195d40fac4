"""Imports run one way (shared/DESIGN.md, Layers): `models` and `mjx_tactile` are
siblings that import neither each other nor `tasks` or `train`; `core` imports none of
the project's packages; `tasks` joins the two and never imports `train`. The check reads
every import statement of every module, top level or inside a function, with `ast`."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PROJECT = ("core", "mjx_tactile", "models", "tasks", "train", "configs", "bench")
FORBIDDEN = {
    "core": {"mjx_tactile", "models", "tasks", "train", "configs", "bench"},
    "models": {"mjx_tactile", "tasks", "train", "configs", "bench"},
    "mjx_tactile": {"models", "tasks", "train", "configs", "bench"},
    "tasks": {"train", "configs", "bench"},
}


def imported_packages(path: pathlib.Path) -> set[str]:
  """Top-level project packages that the module at `path` imports anywhere."""
  tree = ast.parse(path.read_text(), filename=str(path))
  names = set()
  for node in ast.walk(tree):
    if isinstance(node, ast.Import):
      names |= {alias.name.split(".")[0] for alias in node.names}
    elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
      names.add(node.module.split(".")[0])
    elif isinstance(node, ast.Call) and getattr(node.func, "id", "") == "__import__" \
        and node.args and isinstance(node.args[0], ast.Constant):
      names.add(str(node.args[0].value).split(".")[0])
  return names & set(PROJECT)


def test_the_checker_sees_imports_inside_functions(tmp_path):
  module = tmp_path / "m.py"
  module.write_text("import numpy\n\ndef f():\n  from models import retrieval\n"
                    "  import train.ppo\n  return __import__('tasks.residual_insertion')\n")
  assert imported_packages(module) == {"models", "train", "tasks"}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_imports_point_down_only(package):
  offenders = []
  for path in sorted((ROOT / package).rglob("*.py")):
    bad = imported_packages(path) & FORBIDDEN[package]
    if bad:
      offenders.append(f"{path.relative_to(ROOT)} imports {sorted(bad)}")
  assert not offenders, "\n".join(offenders)
