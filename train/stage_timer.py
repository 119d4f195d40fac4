"""The stages of a job, announced and timed: "[job] name ..." on entry and "[job] name: done
in X s" on exit."""

import contextlib
import time
from typing import Iterator


@contextlib.contextmanager
def stage(job: str, name: str, timings: dict | None = None, *, what: str = "") -> Iterator[None]:
  """Times the block (or, as a decorator, each call) as stage `name` of `job`, recording
  its seconds in `timings[name]` when it finishes; `what` says what the stage does. A stage
  that raises is not recorded."""
  print(f"[{job}] {name}: {what} ..." if what else f"[{job}] {name} ...", flush=True)
  t0 = time.perf_counter()
  yield
  seconds = time.perf_counter() - t0
  if timings is not None:
    timings[name] = seconds
  print(f"[{job}] {name}: done in {seconds:.1f} s", flush=True)
