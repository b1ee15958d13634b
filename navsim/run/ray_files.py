"""Files a Ray task needs, carried through Ray's object store, for clusters whose nodes share no disk.

The driver packs what its tasks read (a user dataset's episode file and scene folder, the variants'
cached weights and cards, an `hf:` navigator's checkpoint up to `SHIP_LIMIT_BYTES`) into one object;
each node writes it once into its own temporary folder (named by the content's digest) and the task
reads it there. A task writes its recording and its video locally and returns their bytes, which the
driver stores in the run folder: only the driver writes there.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

from navsim.run.sources import BUILTIN
from navsim.run.task import evaluate_task
from vla_bridge.specs import hf_path

#: the record key carrying a recording's bytes from a task back to the driver
RECORDING_KEY = "_recording_bytes"
VIDEO_KEY = "_video_bytes"
#: the files a task writes, as (record key, EpisodeTask field naming the file's path in the run folder)
_RETURNED = ((RECORDING_KEY, "recording_path"), (VIDEO_KEY, "video_path"))
NODE_DIR = "legnav_ray"
#: a larger `hf:` checkpoint is not shipped: every node must have it at the driver's path (a shared disk)
SHIP_LIMIT_BYTES = 2 << 30
HF_PREFIX = "hf:"

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Shipment:
    digest: str
    files: dict[str, bytes]  # path inside the node's folder -> content
    local: dict[str, str]  # the driver's path -> its path inside the node's folder


def _tree(root: Path, prefix: str) -> dict[str, bytes]:
    if root.is_file():
        return {prefix: root.read_bytes()}
    files = sorted(p for p in root.rglob("*") if p.is_file())
    return {f"{prefix}/{p.relative_to(root).as_posix()}": p.read_bytes() for p in files}


def _hf_checkpoint(navigator: str) -> str | None:
    """The local checkpoint folder an `hf:PATH` navigator loads, as the key `pack` and `localise` share."""
    path = hf_path(navigator)
    return str(path) if path is not None and path.is_dir() else None


def _shippable(folder: str) -> bool:
    size = sum(p.stat().st_size for p in Path(folder).rglob("*") if p.is_file())
    if size > SHIP_LIMIT_BYTES:
        log.warning(
            "%s: %.1f GiB is more than the %.0f GiB shipped through Ray's object store; every node must "
            "have this checkpoint at this path",
            folder, size / 2**30, SHIP_LIMIT_BYTES / 2**30,
        )  # fmt: skip
        return False
    return True


def pack(tasks) -> Shipment:
    """Every file the tasks read, under names that keep a scene folder's layout."""
    roots: dict[str, str] = {}
    checkpoints = {_hf_checkpoint(task.navigator) for task in tasks} - {None}
    for folder in sorted(checkpoints):
        if _shippable(folder):
            roots[folder] = f"navigator/{Path(folder).name}"
    for task in tasks:
        if task.dataset.name != BUILTIN:
            roots.setdefault(task.dataset.name, f"dataset/{Path(task.dataset.name).name}")
            if task.dataset.scenes_dir:
                roots.setdefault(task.dataset.scenes_dir, "scenes")
        if task.weights_path is not None:
            from vla_bridge.compress.io import card_path_for  # torch: only for runs with variants

            weights = Path(task.weights_path)
            roots.setdefault(str(weights), f"variants/{weights.name}")
            card = card_path_for(weights)
            roots.setdefault(str(card), f"variants/{card.name}")
    files: dict[str, bytes] = {}
    for path, name in roots.items():
        files.update(_tree(Path(path), name))
    digest = hashlib.sha256()
    for name in sorted(files):
        digest.update(name.encode() + b"\0" + hashlib.sha256(files[name]).digest())
    return Shipment(digest.hexdigest()[:16], files, roots)


def _materialise(shipment: Shipment) -> Path:
    """The shipment's folder on this node, written once (atomically: tasks on one node may race)."""
    root = Path(tempfile.gettempdir()) / NODE_DIR / shipment.digest
    if root.exists():
        return root
    root.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f"{shipment.digest}.", dir=root.parent))
    for name, content in shipment.files.items():
        target = staging / name
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(content)
    try:
        os.rename(staging, root)
    except OSError:  # another task of this node got there first
        shutil.rmtree(staging, ignore_errors=True)
    return root


def localise(task, shipment: Shipment, recording_dir: Path):
    """The task with its paths pointing into this node's copy, and its recording and video written
    locally."""
    root = _materialise(shipment)

    def here(path: str | None) -> str | None:
        return None if path is None else str(root / shipment.local[path]) if path in shipment.local else path

    dataset = replace(task.dataset, name=here(task.dataset.name), scenes_dir=here(task.dataset.scenes_dir))
    written = {
        name: None if getattr(task, name) is None else str(recording_dir / Path(getattr(task, name)).name)
        for _, name in _RETURNED
    }
    checkpoint = _hf_checkpoint(task.navigator)
    options = "".join(task.navigator.partition("?")[1:])  # the spec's ?K=V&..., kept
    navigator = HF_PREFIX + here(checkpoint) + options if checkpoint in shipment.local else task.navigator
    return replace(
        task,
        navigator=navigator,
        dataset=dataset,
        weights_path=here(task.weights_path),
        **written,
    )


def evaluate_shipped(task, shipment: Shipment) -> dict:
    """A Ray task: `task.evaluate_task` on this node's copy of the files; the recording and the video
    come back."""
    with tempfile.TemporaryDirectory(prefix="legnav_rec_") as recordings:
        record = evaluate_task(localise(task, shipment, Path(recordings)))
        for key, name in _RETURNED:
            if getattr(task, name) is not None:
                local = Path(recordings) / Path(getattr(task, name)).name
                if local.exists():
                    record[key] = local.read_bytes()
    return record


def store_recording(record: dict, task) -> dict:
    """On the driver: the returned recording and video written where the run keeps them; the record
    without them."""
    for key, name in _RETURNED:
        content = record.pop(key, None)
        if content is not None and getattr(task, name) is not None:
            path = Path(getattr(task, name))
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(content)
    return record
