"""Open exports of mjx_tactile.datasets.lerobot with the real lerobot, as its users do.

Run with the Python of a venv that has lerobot (0.4.4) and no mjx_tactile, on two exports:

  python -m venv /tmp/lerobot-venv
  /tmp/lerobot-venv/bin/pip install torch==2.9.1 torchvision==0.24.1 lerobot==0.4.4
  python -m mjx_tactile.demos --validate data/peg --lerobot /tmp/peg_lerobot   # project env
  HF_HUB_OFFLINE=1 /tmp/lerobot-venv/bin/python tools/lerobot_check.py \
      /tmp/peg_lerobot /tmp/other_lerobot --work /tmp/lerobot_check

It opens each export offline, indexes it, reads ds[0]["task"], reads every frame
with delta_timestamps (ACT's action chunk), aggregates the two exports, deletes an
episode, and trains ACT for 2 steps on CPU with `lerobot-train`; one line per check, and
exit status 1 when any failed. It also says whether meta/episodes' mjx_tactile/attrs column
(the episode files' attributes, which import_dataset restores) is in every row after
aggregate_datasets (a failure if not) and after delete_episodes (reported: lerobot 0.4.4's
delete_episodes rebuilds the rows from its own columns).
"""

import argparse
import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
import time
import traceback
from pathlib import Path


def _check(name: str, function) -> bool:
  start = time.time()
  try:
    detail = function()
  except Exception:
    print(f"FAIL {name}\n{traceback.format_exc()}")
    return False
  print(f"ok   {name} ({time.time() - start:.1f} s){': ' + detail if detail else ''}")
  return True


def main() -> int:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("exports", nargs=2, help="two LeRobot exports (same features)")
  parser.add_argument("--work", required=True, help="directory for the aggregated, edited "
                      "datasets and the training run (replaced)")
  parser.add_argument("--video-backend", default="pyav",
                      help="LeRobot's decoder (torchcodec needs FFmpeg's shared libraries)")
  args = parser.parse_args()
  os.environ.setdefault("HF_HUB_OFFLINE", "1")
  os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
  import lerobot
  from lerobot.datasets import aggregate, dataset_tools
  from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

  work = Path(args.work)
  shutil.rmtree(work, ignore_errors=True)
  work.mkdir(parents=True)
  a, b = (Path(p).resolve() for p in args.exports)
  print(f"lerobot {lerobot.__version__}, torch {importlib.metadata.version('torch')}, "
        f"python {sys.version.split()[0]}")
  results = []
  attrs_column = "mjx_tactile/attrs"   # mjx_tactile.datasets.lerobot.ATTRS_COLUMN

  def attrs_cells(meta) -> str:
    """How many of the dataset's meta/episodes rows have a JSON object in attrs_column."""
    if attrs_column not in meta.episodes.column_names:
      return f"no {attrs_column} column"
    cells = meta.episodes[attrs_column]
    parsed = [json.loads(c) for c in cells if isinstance(c, str)]
    ok = sum(isinstance(c, dict) for c in parsed)
    return f"{attrs_column} in {ok} of {len(cells)} rows"

  def open_and_index():
    meta = LeRobotDatasetMetadata("local/a", root=a)
    ds = LeRobotDataset("local/a", root=a, video_backend=args.video_backend)
    item = ds[len(ds) - 1]
    assert ds[0]["task"] == meta.tasks.index[0] and isinstance(ds[0]["task"], str), ds[0]["task"]
    assert meta.get_task_index(ds[0]["task"]) == 0
    shapes = {k: tuple(v.shape) for k, v in item.items() if hasattr(v, "shape")}
    return (f"{len(ds)} frames, {meta.total_episodes} episodes, camera keys {meta.camera_keys}, "
            f"task {ds[0]['task']!r}, item shapes {shapes}")

  def chunked_epoch():
    # every frame as a DataLoader would fetch it (its collation is torch's, not LeRobot's);
    # this file imports no torch: the project is JAX-only, torch is lerobot's own dependency
    fps = LeRobotDatasetMetadata("local/a", root=a).fps
    ds = LeRobotDataset("local/a", root=a, video_backend=args.video_backend,
                        delta_timestamps={"action": [i / fps for i in range(10)]})
    items = [ds[i] for i in range(len(ds))]
    shapes = {tuple(item["action"].shape) for item in items}
    assert shapes == {(10, items[0]["action"].shape[-1])}, shapes
    pads = int(sum(int(item["action_is_pad"].sum()) for item in items))
    return (f"{len(items)} frames, action {shapes.pop()}, "
            f"action_is_pad {tuple(items[0]['action_is_pad'].shape)} ({pads} padded)")

  def aggregate_two():
    aggregate.aggregate_datasets(["local/a", "local/b"], "local/ab", roots=[a, b],
                                 aggr_root=work / "ab")
    ds = LeRobotDataset("local/ab", root=work / "ab", video_backend=args.video_backend)
    n = [LeRobotDatasetMetadata(r, root=p).total_frames for r, p in (("a", a), ("b", b))]
    assert len(ds) == sum(n), (len(ds), n)
    item = ds[len(ds) - 1]
    assert item["task"] == ds.meta.tasks.index[0]
    sources = [LeRobotDatasetMetadata(r, root=p) for r, p in (("a", a), ("b", b))]
    if all(attrs_column in m.episodes.column_names for m in sources):   # ours: carried along
      want = [c for m in sources for c in m.episodes[attrs_column]]
      assert ds.meta.episodes[attrs_column] == want, attrs_cells(ds.meta)
    return (f"{ds.meta.total_episodes} episodes, {len(ds)} frames, stats keys "
            f"{len(ds.meta.stats)}, {attrs_cells(ds.meta)}")

  def delete_one():
    ds = LeRobotDataset("local/a", root=a, video_backend=args.video_backend)
    edited = dataset_tools.delete_episodes(ds, [0], output_dir=work / "a_without_0",
                                           repo_id="local/a_without_0")
    first = ds.meta.episodes[0]["length"]
    assert len(edited) == len(ds) - first, (len(edited), len(ds), first)
    # delete_episodes reopens its output with the default decoder (torchcodec); read it back
    # with the chosen one
    edited = LeRobotDataset("local/a_without_0", root=work / "a_without_0",
                            video_backend=args.video_backend)
    item = edited[len(edited) - 1]
    assert edited.meta.stats["observation.state"]["q99"].shape == (7,)
    assert item["episode_index"].item() == edited.meta.total_episodes - 1
    assert item["task"] == ds.meta.tasks.index[0]
    return (f"{edited.meta.total_episodes} episodes, {len(edited)} frames left, "
            f"{attrs_cells(edited.meta)}")

  def train_act():
    command = ["lerobot-train", "--policy.type=act", "--policy.device=cpu",
               "--policy.push_to_hub=false", "--policy.pretrained_backbone_weights=null",
               "--dataset.repo_id=local/ab", f"--dataset.root={work / 'ab'}",
               f"--dataset.video_backend={args.video_backend}", "--steps=2", "--batch_size=2",
               "--num_workers=0", "--save_checkpoint=false", "--wandb.enable=false",
               f"--output_dir={work / 'train'}"]
    bin_dir = Path(sys.executable).parent
    env = dict(os.environ, PATH=f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}")
    result = subprocess.run(command, capture_output=True, text=True, env=env, timeout=1200)
    log = (result.stdout + result.stderr).strip().splitlines()
    assert result.returncode == 0, "\n".join([" ".join(command)] + log[-40:])
    steps = [line for line in log if "step:" in line]
    return f"exit 0: {' '.join(command)}" + (f"; last log: {steps[-1].strip()}" if steps else "")

  for name, function in (("open offline, index, ds[0]['task']", open_and_index),
                         ("every frame with delta_timestamps", chunked_epoch),
                         ("aggregate_datasets over the two exports", aggregate_two),
                         ("delete_episodes([0])", delete_one),
                         ("lerobot-train --policy.type=act, 2 steps on CPU", train_act)):
    results.append(_check(name, function))
  print(f"{sum(results)} passed, {len(results) - sum(results)} failed")
  return 0 if all(results) else 1


if __name__ == "__main__":
  sys.exit(main())
