"""What a complete dataset directory holds, so that a partial or changed one is refused.

  generation.json  the plan, written first by `mjx_tactile.demos`: its arguments, the env's
                   declared per-step shapes, the command that makes the dataset and the one
                   that resumes it (or, from other writers, a `remedy` sentence)
  episode_*.hdf5   the episodes (mjx_tactile.datasets.episodes)
  metadata.json    the index: lengths, layouts, normalisation statistics
  manifest.json    written last, atomically: per episode file its length, its arrays'
                   shapes and dtypes, its size and sha256

A dataset is complete when `manifest.json` exists, lists every episode file of the
directory and every listed file still has its checksum. Every loader calls
`check_dataset` before it reads an episode; `validate_dataset` reports every problem of
a directory, one line each, naming the file and the key.
"""

import hashlib
import json
import os
from typing import Any

import h5py

from core.files import read_json, write_json
from mjx_tactile.datasets import episodes as episode_files

MANIFEST = "manifest.json"
PLAN = "generation.json"
INDEX = "metadata.json"
FORMAT = 1
TEMPORARY_SUFFIX = ".tmp"   # core.files.atomic_path's temporaries


class DatasetError(episode_files.EpisodeError):
  """A dataset directory that is incomplete, changed or unreadable; the message names the
  directory or file and the command that regenerates it."""


def sha256(path: str) -> str:
  digest = hashlib.sha256()
  with open(path, "rb") as f:
    for block in iter(lambda: f.read(1 << 20), b""):
      digest.update(block)
  return digest.hexdigest()


def array_shapes(path: str) -> dict[str, dict[str, Any]]:
  """{key: {"shape": [T, ...], "dtype": str}} of every array of an episode file."""
  out = {}
  with h5py.File(path, "r") as f:
    def visit(name, obj):
      if isinstance(obj, h5py.Dataset):
        out[name] = {"shape": list(obj.shape), "dtype": str(obj.dtype)}
    f.visititems(visit)
  return out


def read_plan(directory: str) -> dict | None:
  """The generation plan of `directory`, or None when it has none or it is unreadable."""
  obj, _ = read_object(os.path.join(directory, PLAN))
  return obj


def write_plan(directory: str, plan: dict) -> None:
  write_json(os.path.join(directory, PLAN), plan, indent=2)


def remedy(directory: str) -> str:
  """The command that completes or regenerates the dataset in `directory`."""
  plan = read_plan(directory) or {}
  manifest, _ = read_object(os.path.join(directory, MANIFEST))
  if isinstance(plan.get("remedy"), str):
    return plan["remedy"]
  if manifest is None and isinstance(plan.get("resume_command"), str):
    return f"resume it with: {plan['resume_command']}"
  command = plan.get("command") or (manifest or {}).get("command")
  if isinstance(command, str):
    return f"regenerate it with: {command} --overwrite"
  return (f"regenerate it with the command that made it, e.g. python -m mjx_tactile.demos "
          f"--out {directory} --overwrite ...")


def write_manifest(directory: str, files: list[str] | None = None,
                   shapes: dict[str, list[int]] | None = None,
                   required_attrs: tuple[str, ...] = episode_files.REQUIRED_ATTRS,
                   command: str | None = None) -> dict:
  """Check every episode file of `directory` (or `files`) and write `manifest.json` last,
  atomically; returns it. `shapes`: the env's declared per-step shape of each key, checked
  in every episode. Raises DatasetError listing every problem, writing nothing."""
  files = episode_files.episode_files(directory) if files is None else list(files)
  if not files:
    raise DatasetError(f"{directory}: no episode files (*.hdf5) to list in {MANIFEST}")
  problems = [p for path in files
              for p in episode_files.episode_problems(path, shapes, required_attrs)]
  if problems:
    raise DatasetError("; ".join(problems))
  episodes = []
  for path in files:
    arrays = array_shapes(path)
    episodes.append({"file": os.path.basename(path), "length": arrays["action"]["shape"][0],
                     "bytes": os.path.getsize(path), "sha256": sha256(path), "arrays": arrays})
  manifest = {"format": FORMAT, "num_episodes": len(episodes), "command": command,
              "shapes": shapes, "required_attrs": list(required_attrs), "episodes": episodes}
  write_json(os.path.join(directory, MANIFEST), manifest, indent=1)
  return manifest


def temporary_files(directory: str) -> list[str]:
  """Temporaries of interrupted atomic writes (a SIGKILL leaves them) in `directory`."""
  if not os.path.isdir(directory):
    return []
  return sorted(os.path.join(directory, f) for f in os.listdir(directory)
                if f.endswith(TEMPORARY_SUFFIX))


def manifest_problems(directory: str, verify: list[str] | None = None) -> list[str]:
  """Every way in which `directory` differs from its manifest: no or an unreadable manifest,
  listed files missing, episode files it does not list, sizes or checksums changed (of the
  files in `verify`, default all listed). Empty: complete."""
  path = os.path.join(directory, MANIFEST)
  if not os.path.isdir(directory):
    return [f"{directory}: no such dataset directory"]
  if not os.path.exists(path):
    return [f"{path}: missing, so the dataset is incomplete (interrupted, or written before "
            "manifests)"]
  manifest, problem = read_object(path)
  if problem:
    return [problem]
  entries, problems = _entries(manifest, path)
  if problems:
    return problems
  names = {os.path.basename(p) for p in episode_files.episode_files(directory)}
  verify_names = None if verify is None else {os.path.basename(p) for p in verify}
  for name in sorted(set(verify_names or ()) - set(entries)):
    problems.append(f"{os.path.join(directory, name)}: not listed in {path}")
  for name in sorted(names - set(entries)):
    problems.append(f"{os.path.join(directory, name)}: an episode file {path} does not list "
                    "(left by an interrupted --append, or added by hand)")
  for name, entry in entries.items():
    file = os.path.join(directory, name)
    if name not in names:
      problems.append(f"{file}: listed in {path} but missing")
    elif verify_names is None or name in verify_names:
      if os.path.getsize(file) != entry["bytes"]:
        problems.append(f"{file}: {os.path.getsize(file)} bytes, the manifest says "
                        f"{entry['bytes']}: changed since it was written")
      elif sha256(file) != entry["sha256"]:
        problems.append(f"{file}: sha256 differs from the manifest's: changed since it was "
                        "written")
  return problems


def check_dataset(directory: str, files: list[str] | None = None) -> list[str]:
  """The episode files of the complete dataset in `directory`, in manifest order; call it
  before spending compute on them. With `files` (a subset to read), only those are
  checksummed. Raises DatasetError naming each problem and the command that fixes it."""
  problems = manifest_problems(directory, verify=files)
  if problems:
    shown = problems[:5] + ([f"... and {len(problems) - 5} more"] if len(problems) > 5 else [])
    raise DatasetError(f"{directory}: not a complete dataset: " + "; ".join(shown)
                       + f". Check it with: python -m mjx_tactile.demos --validate {directory}; "
                       + remedy(directory))
  manifest = read_json(os.path.join(directory, MANIFEST))
  return [os.path.join(directory, e["file"]) for e in manifest["episodes"]]


def check_files(files: list[str]) -> None:
  """`check_dataset` for a list of episode files, per directory (a loader given files)."""
  by_directory: dict[str, list[str]] = {}
  for path in files:
    by_directory.setdefault(os.path.dirname(os.path.abspath(path)), []).append(path)
  for directory, group in by_directory.items():
    check_dataset(directory, group)


def validate_dataset(directory: str) -> list[str]:
  """Every problem of the dataset in `directory`, one line each naming the file and the key
  (empty: valid). It reads everything and never raises on what it reads."""
  if not os.path.isdir(directory):
    return [f"{directory}: no such dataset directory"]
  files = episode_files.episode_files(directory)
  problems = [] if files else [f"{directory}: no episode files (*.hdf5)"]
  problems += manifest_problems(directory) if files else []
  manifest, _ = read_object(os.path.join(directory, MANIFEST))
  plan = read_plan(directory)
  declared = manifest if isinstance(manifest, dict) else plan if isinstance(plan, dict) else {}
  shapes = declared.get("shapes") if isinstance(declared.get("shapes"), dict) else None
  required = declared.get("required_attrs")
  required = tuple(required) if isinstance(required, list) else episode_files.REQUIRED_ATTRS
  listed, _ = _entries(manifest, MANIFEST) if isinstance(manifest, dict) else ({}, [])
  for path in files:
    length = listed.get(os.path.basename(path), {}).get("length")
    problems += episode_files.episode_problems(path, shapes, required, length)
  return problems + index_problems(directory, files)


def index_problems(directory: str, files: list[str]) -> list[str]:
  """Problems of `metadata.json` against the episode files: shape, listed files, lengths."""
  path = os.path.join(directory, INDEX)
  if not os.path.exists(path):
    return [f"{path}: missing dataset index"]
  index, problem = read_object(path)
  if problem:
    return [problem]
  episodes = index.get("episodes")
  if not isinstance(episodes, list):
    return [f"{path}: key 'episodes' must be a list of {{file, length}}, got "
            f"{type(episodes).__name__}"]
  problems, listed = [], {}
  for i, entry in enumerate(episodes):
    if not (isinstance(entry, dict) and isinstance(entry.get("file"), str)
            and _is_count(entry.get("length"))):
      problems.append(f"{path}: episodes[{i}] must be {{'file': str, 'length': int}}, got "
                      f"{json.dumps(entry)[:80]}")
      continue
    listed[entry["file"]] = entry["length"]
  if index.get("num_episodes") != len(episodes):
    problems.append(f"{path}: num_episodes is {index.get('num_episodes')!r} but it lists "
                    f"{len(episodes)} episodes")
  names = {os.path.basename(p): p for p in files}
  for name in sorted(set(listed) - set(names)):
    problems.append(f"{path}: lists {name}, which is missing")
  for name in sorted(set(names) - set(listed)):
    problems.append(f"{path}: does not list {name}")
  for name in sorted(set(names) & set(listed)):
    steps = _steps(names[name])
    if steps is not None and steps != listed[name]:
      problems.append(f"{names[name]}: /action has {steps} steps but {path} says {listed[name]}")
  return problems


def _steps(path: str) -> int | None:
  try:
    with h5py.File(path, "r") as f:
      return int(f["action"].shape[0])
  except Exception:   # unreadable files are reported by episode_problems
    return None


def _is_count(value) -> bool:
  return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def read_object(path: str) -> tuple[dict | None, str | None]:
  """(the JSON object in `path`, None) or (None, a problem naming the file); never raises."""
  try:
    obj = read_json(path)
  except FileNotFoundError:
    return None, f"{path}: missing"
  except (OSError, UnicodeDecodeError, ValueError) as e:
    return None, f"{path}: not readable JSON ({e})"
  if not isinstance(obj, dict):
    return None, f"{path}: expected a JSON object, got a {type(obj).__name__}"
  return obj, None


def _entries(manifest: dict, path: str) -> tuple[dict[str, dict], list[str]]:
  """The manifest's episodes by file name, and the problems of their shape."""
  episodes = manifest.get("episodes")
  if not isinstance(episodes, list):
    return {}, [f"{path}: key 'episodes' must be a list, got {type(episodes).__name__}"]
  entries, problems = {}, []
  for i, e in enumerate(episodes):
    if not (isinstance(e, dict) and isinstance(e.get("file"), str) and _is_count(e.get("length"))
            and _is_count(e.get("bytes")) and isinstance(e.get("sha256"), str)):
      problems.append(f"{path}: episodes[{i}] must have file, length, bytes and sha256, got "
                      f"{json.dumps(e)[:80]}")
      continue
    entries[e["file"]] = e
  if manifest.get("num_episodes") != len(episodes):
    problems.append(f"{path}: num_episodes is {manifest.get('num_episodes')!r} but it lists "
                    f"{len(episodes)} episodes")
  return entries, problems


def dataset_directories(directory: str, make_command: str) -> list[str]:
  """`directory` itself if it holds episode files, else its subdirectories that do (a
  dataset of several recordings, one per scene setting), sorted; FileNotFoundError naming
  `make_command` where there is no such directory."""
  if not os.path.isdir(directory):
    raise FileNotFoundError(f"{directory}: no such dataset directory; make it with "
                            f"`{make_command}`")
  if any(f.endswith(".hdf5") for f in os.listdir(directory)):
    return [directory]
  return sorted(p for p in (os.path.join(directory, d) for d in os.listdir(directory))
                if os.path.isdir(p) and any(f.endswith(".hdf5") for f in os.listdir(p)))
