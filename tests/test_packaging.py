"""The installed packages are JAX only: none of their modules imports torch (the PyTorch
peer benchmarks live in peers/, outside them)."""

import os
import re
import tomllib

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
IMPORTS_TORCH = re.compile(r"^\s*(import torch|from torch[ .])", re.MULTILINE)


def _installed_packages() -> list[str]:
  with open(os.path.join(REPO, "pyproject.toml"), "rb") as f:
    include = tomllib.load(f)["tool"]["setuptools"]["packages"]["find"]["include"]
  return [pattern.rstrip("*") for pattern in include]


def test_no_installed_module_imports_torch():
  packages = _installed_packages()
  assert "peers" not in packages and "bench" in packages
  offenders = []
  for package in packages:
    for root, _, names in os.walk(os.path.join(REPO, package)):
      for name in names:
        if name.endswith(".py"):
          path = os.path.join(root, name)
          if IMPORTS_TORCH.search(open(path).read()):
            offenders.append(os.path.relpath(path, REPO))
  assert offenders == []
  # the scan finds what it looks for
  assert IMPORTS_TORCH.search(open(os.path.join(REPO, "peers", "act_lerobot.py")).read())
