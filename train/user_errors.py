"""How every job ends on a user's mistake or a Ctrl-C: one line, no traceback.

A bad config value, path or file (ValueError, OSError, which the library raises with the
field or file named) prints `[job] error: ...` and exits 2; `--debug` re-raises it with
its traceback. Ctrl-C prints what is kept and how to go on, and exits 130.
"""

import contextlib
import sys
from typing import Iterator

from absl import flags

_DEBUG = flags.DEFINE_bool("debug", False, "show the traceback of a user error")


@contextlib.contextmanager
def one_line_errors(job: str, kept: str) -> Iterator[None]:
  """Runs the block; `kept` says, on Ctrl-C, what stays and how to resume."""
  try:
    yield
  except KeyboardInterrupt:
    print(f"[{job}] interrupted: {kept}", file=sys.stderr)
    sys.exit(130)
  except (ValueError, OSError) as e:
    if _DEBUG.value:
      raise
    print(f"[{job}] error: {e} (--debug shows the traceback)", file=sys.stderr)
    sys.exit(2)
