"""Atomic file writes: a reader sees the old file or the whole new one, never a part."""

import contextlib
import json
import os
import tempfile
from typing import Any, Iterator


@contextlib.contextmanager
def atomic_path(path: str) -> Iterator[str]:
  """Yields a temporary path beside `path` to write to; on success it replaces `path`,
  on any exception (Ctrl-C included) it is removed and `path` is left as it was."""
  directory = os.path.dirname(os.path.abspath(path))
  os.makedirs(directory, exist_ok=True)
  fd, tmp = tempfile.mkstemp(prefix=os.path.basename(path) + ".", suffix=".tmp", dir=directory)
  os.close(fd)
  umask = os.umask(0)
  os.umask(umask)
  os.chmod(tmp, 0o666 & ~umask)   # as open() would create it, not mkstemp's 0600
  try:
    yield tmp
    os.replace(tmp, path)
  except BaseException:
    if os.path.exists(tmp):
      os.remove(tmp)
    raise


def write_text(path: str, text: str) -> None:
  with atomic_path(path) as tmp:
    with open(tmp, "w") as f:
      f.write(text)


def write_json(path: str, content: Any, **kwargs) -> None:
  """`content` as JSON (`kwargs` go to json.dump, e.g. indent=2, default=list)."""
  with atomic_path(path) as tmp:
    with open(tmp, "w") as f:
      json.dump(content, f, **kwargs)


def read_json(path: str) -> Any:
  with open(path) as f:
    return json.load(f)
