"""train.stage_timer: what a stage prints and records, as a block and as a decorator."""

import pytest

from train.stage_timer import stage


def test_stage_prints_and_records_its_seconds(capsys):
  timings = {}
  with stage("job", "load", timings, what="read 3 files"):
    pass
  lines = capsys.readouterr().out.splitlines()
  assert lines[0] == "[job] load: read 3 files ..."
  assert lines[1].startswith("[job] load: done in ") and lines[1].endswith(" s")
  assert list(timings) == ["load"] and timings["load"] >= 0.0

  @stage("job", "train")
  def train(x):
    return x + 1

  assert train(1) == 2 and train(2) == 3   # a fresh timer on every call
  out = capsys.readouterr().out.splitlines()
  assert out[0] == "[job] train ..." and len(out) == 4


def test_a_stage_that_raises_is_not_recorded(capsys):
  timings = {}
  with pytest.raises(KeyError):
    with stage("job", "broken", timings):
      raise KeyError("x")
  assert timings == {} and "done" not in capsys.readouterr().out
