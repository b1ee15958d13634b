"""What a run checks before it creates or touches its folder: the dataset loads and has episodes to run,
every scene they need resolves and reads, the navigator spec and the variants parse, a Ray cluster's
address answers and takes this machine's token, the output folder can be
written. A refused start leaves nothing behind, so the corrected command into the same folder runs."""

from __future__ import annotations

import logging
import os
import socket
from pathlib import Path

from navsim.run.navigator_server import OFF
from navsim.run.ray_auth import check_ray_token
from navsim.run.sources import BUILTIN, DatasetSpec, load_episodes, load_scene
from scenes.episode import Episode
from scenes.errors import Fix, InputError
from scenes.rxr import select_languages
from scenes.vlnce import RejectionGroup, group_rejections

log = logging.getLogger(__name__)

#: reasons for rejected records listed before a run starts, a line each (the rest are counted): the
#: missing scenes of a real split (R2R VLN-CE val_unseen has 11) fit
LISTED_REJECTIONS = 20
#: how long a Ray cluster's head may take to accept a connection before the run is refused
RAY_CONNECT_TIMEOUT_S = 5.0


def check_start(spec) -> list[Episode]:
    """Every check of a run's start (an `EvalSpec`); the episodes it will run. Raises InputError."""
    episodes = chosen_episodes(spec.dataset, spec.episodes, spec.episode_ids, spec.languages)
    check_scenes(spec.dataset, episodes)
    check_navigator(spec.navigator, spec.variants, served=spec.navigator_server != OFF)
    check_ray_address(spec.ray_address)
    check_writable(Path(spec.out))
    return episodes


def check_ray_address(address: str | None) -> None:
    """HOST:PORT of a cluster's head (or auto: Ray looks for one on this machine), answering and taking
    this machine's token: refused in seconds, not as Ray's traceback or after its minutes of retries."""
    if address is None:
        return
    if address == "auto":
        check_ray_token(address)
        return
    if address.startswith("ray://"):
        raise InputError(
            f"Ray address {address!r}: Ray Client (ray://) is not supported; give the head's HOST:PORT "
            "(its GCS port, 6379 unless ray start --head was given --port) from a machine that reaches it"
        )
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise InputError(
            f"Ray address {address!r}: expected HOST:PORT of the cluster's head (e.g. 10.0.0.5:6379) or auto"
        )
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=RAY_CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        raise InputError(
            f"no Ray cluster answers at {address} ({exc.strerror or exc}): is its head started "
            "(ray start --head), and is this its address?"
        ) from exc
    check_ray_token(address)


def chosen_episodes(
    dataset: DatasetSpec, first_n: int | None, ids: tuple[str, ...], languages: tuple[str, ...] = ()
) -> list[Episode]:
    """The episodes a run will use (of `languages` only, when given); rejected records are logged, one
    line per reason (every episode of a missing scene on one; the first LISTED_REJECTIONS, the rest
    counted); none loadable, or none in a language asked for, is an error."""
    from navsim.run.sources import dataset as load

    loaded = load(dataset)
    episodes = load_episodes(dataset)
    groups = group_rejections(loaded.rejected)
    _log_rejections(groups, dataset)
    if not episodes:
        first = f"; first: {groups[0]}" if groups else ""
        reasons = f" for {len(groups)} reasons, listed above" if len(groups) > 1 else ""
        raise InputError(f"{dataset}: no loadable episode ({len(loaded.rejected)} rejected{reasons}){first}")
    if ids:
        index = {e.episode_id: e for e in episodes}
        missing = [i for i in ids if i not in index]
        if missing:
            raise InputError(f"{dataset}: no episode(s) {', '.join(missing)} (field 'episode_id')")
        return [index[i] for i in ids]
    episodes = select_languages(episodes, languages, str(dataset))
    if first_n is not None and first_n > len(episodes):
        log.warning("%s has %d loadable episodes: running all, not %d", dataset, len(episodes), first_n)
    return episodes if first_n is None else episodes[:first_n]


def _log_rejections(groups: list[RejectionGroup], dataset: DatasetSpec) -> None:
    for group in groups[:LISTED_REJECTIONS]:
        log.warning("left out: %s", group)
    if len(groups) > LISTED_REJECTIONS:
        more = sum(len(g.episode_ids) for g in groups[LISTED_REJECTIONS:])
        others = len(groups) - LISTED_REJECTIONS
        log.warning("left out: %d more records of %s, for %d more reasons", more, dataset, others)


def check_scenes(dataset: DatasetSpec, episodes: list[Episode]) -> None:
    """Read every mesh scene the episodes need (converted once, then cached for the workers). Built-in
    apartment ids were checked when the episodes loaded and are built from their seeds."""
    if dataset.name == BUILTIN or dataset.scenes_dir is None:
        return
    first_of: dict[str, str] = {}
    for e in episodes:
        first_of.setdefault(e.scene_id, e.episode_id)
    for scene_id, episode_id in first_of.items():
        try:
            load_scene(dataset, scene_id)
        except InputError as exc:
            raise InputError(f"scene {scene_id!r} of episode {episode_id}: {exc.message}", exc.fix) from exc


def check_navigator(navigator: str, variants: tuple[str, ...], *, served: bool = False) -> None:
    """The navigator spec parses (navigators are built and closed; the reference and hf: models are checked
    without loading their weights: options, processor, model class), every compressed variant has a model
    to compress and selects some of its linears, and a navigator to be served (one navigator server per
    variant) needs no privileged state."""
    from navsim.run.variants import check_selections, is_dense, model_of
    from vla_bridge import make_navigator
    from vla_bridge.specs import check_model_spec

    compressed = [v for v in variants if not is_dense(v)]
    skeleton = check_model_spec(navigator)
    if skeleton is not None:
        check_selections(skeleton, compressed)
        return
    built = make_navigator(navigator)
    try:
        privileged = built.needs_privileged
        if compressed:
            check_selections(model_of(built, navigator)[0], compressed)
    except InputError:
        raise
    except ValueError as exc:  # no model to compress
        raise InputError(f"variant {compressed[0]!r}: {exc}") from exc
    finally:
        built.close()
    if served and privileged:
        raise InputError(
            f"navigator {navigator!r} reads the simulator's privileged state, so it cannot be served",
            Fix("navigator_server", (OFF,)),
        )


def check_writable(out: Path) -> None:
    """The run folder exists as a writable folder, or can be made in the nearest existing parent."""
    existing = out
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise InputError(f"{out}: cannot be a run folder: {existing} is a file")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise InputError(f"{out}: cannot be a run folder: {existing} is not writable")
