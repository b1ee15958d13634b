"""Top-down episode maps for a report: what happened in an episode, not only how often. The floor plan is
the scene's navigation grid; over it the reference path, the goal circle and each row's trajectory in its
own colour, with the points where the navigator was queried, its stop, collisions and fall marked.

`select_episodes` picks the episodes worth a picture from the rows' successes alone (a pure function);
`write_maps` loads the scenes and draws them beside the report."""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from navsim.engine.trace import END_STOP, EpisodeResult  # noqa: E402
from navsim.run.results import file_stem  # noqa: E402

log = logging.getLogger(__name__)

MAPS_DIR = "maps"
CAPTION_PRUNED_FAILS = "dense succeeds, 2:4 fails"
CAPTION_RECOVERED = "2:4 fails, a correction recovers it"
CAPTION_NOTHING_HELPS = "2:4 fails, no correction recovers it"
CAPTION_SUCCESS = "a success"
CAPTION_FAILURE = "a failure"
_MARGIN_M = 0.5


@dataclass(frozen=True)
class RowKinds:
    """Which report rows are the baseline, the pruned ones without a correction, and the corrected ones."""

    baseline: str
    pruned: tuple[str, ...] = ()
    corrected: tuple[str, ...] = ()


@dataclass(frozen=True)
class Selection:
    caption: str
    episode_id: str


def _first(ids: Sequence[str], taken: set[str]) -> str | None:
    fresh = [i for i in ids if i not in taken]
    return (fresh or list(ids) or [None])[0]


def select_episodes(success: Mapping[str, Mapping[str, bool]], kinds: RowKinds) -> list[Selection]:
    """At most one episode per caption, the first by id, preferring one not already shown. With pruned
    and corrected rows: dense succeeds and the first pruned row fails; of those, one a corrected row
    recovers and one none does. Without compressed rows: a success and a failure of the baseline."""
    base = success.get(kinds.baseline, {})
    chosen: list[Selection] = []

    def pick(caption: str, ids: list[str]) -> None:
        episode_id = _first(sorted(ids), {s.episode_id for s in chosen})
        if episode_id is not None:
            chosen.append(Selection(caption, episode_id))

    if not kinds.pruned:
        pick(CAPTION_SUCCESS, [e for e, ok in base.items() if ok])
        pick(CAPTION_FAILURE, [e for e, ok in base.items() if not ok])
        return chosen
    pruned = success[kinds.pruned[0]]
    broken = [e for e, ok in base.items() if ok and e in pruned and not pruned[e]]
    pick(CAPTION_PRUNED_FAILS, broken)
    if kinds.corrected:

        def recovered(e: str) -> bool:
            return any(success[c].get(e, False) for c in kinds.corrected)

        pick(CAPTION_RECOVERED, [e for e in broken if recovered(e)])
        pick(CAPTION_NOTHING_HELPS, [e for e in broken if not recovered(e)])
    return chosen


def _extent(grid) -> tuple[float, float, float, float]:
    h, w = grid.shape
    x0, y0 = grid.origin_xy - grid.resolution_m / 2
    return (x0, x0 + w * grid.resolution_m, y0, y0 + h * grid.resolution_m)


def query_points(result: EpisodeResult) -> np.ndarray:
    """Where the robot was at each navigator query (N x 2), interpolated in time along the stored
    trajectory: with a latency the robot goes on moving between these points and the answers' starts."""
    traj = np.asarray(result.trajectory, dtype=float).reshape(-1, 5)
    times = np.asarray([a.time_s for a in result.actions], dtype=float)
    if not len(traj) or not len(times):
        return np.empty((0, 2))
    return np.stack([np.interp(times, traj[:, 0], traj[:, 1]), np.interp(times, traj[:, 0], traj[:, 2])], 1)


def _mark_events(ax, result: EpisodeResult, xy: np.ndarray, colour) -> None:
    queries = query_points(result)
    ax.plot(queries[:, 0], queries[:, 1], ".", color=colour, ms=5, mec="black", mew=0.5)
    if result.end_reason == END_STOP:
        ax.plot(*xy[-1], "s", color=colour, ms=7, mec="black")
    for c in result.collisions:
        ax.plot(c.position[0], c.position[1], "x", color=colour, ms=7, mew=2)
    if result.fall is not None:
        times = np.asarray([p[0] for p in result.trajectory])
        at = xy[int(np.argmin(np.abs(times - result.fall.time_s)))]
        ax.plot(*at, "*", color="red", ms=14, mec="black")


def draw_map(grid, episode, results: Mapping[str, EpisodeResult], path: Path, title: str) -> Path:
    """One episode's map: free floor light, obstacles dark; dots are queries, squares stops, crosses
    collisions, red stars falls. The view holds the whole grid and whatever left it."""
    fig, ax = plt.subplots(figsize=(7.5, 6))
    ax.imshow(
        np.where(grid.walkable, 0.95, 0.35),
        origin="lower",
        extent=_extent(grid),
        cmap="gray",
        vmin=0,
        vmax=1,
        interpolation="nearest",
    )
    reference = np.asarray(episode.reference_path, dtype=float)[:, :2]
    ax.plot(reference[:, 0], reference[:, 1], "--", color="black", lw=2, label="reference path")
    goal = np.asarray(episode.goal.position, dtype=float)[:2]
    ax.add_patch(plt.Circle(goal, episode.goal.radius_m, fill=False, ls=":", lw=2, color="green"))
    ax.plot(*reference[0], "^", color="black", ms=10, label="start")
    points = [reference, goal[None]]
    colours = plt.get_cmap("tab10" if len(results) <= 10 else "tab20")
    for i, (label, result) in enumerate(results.items()):
        xy = np.asarray([p[1:3] for p in result.trajectory], dtype=float)
        colour = colours(i % colours.N)
        verdict = "success" if result.metrics.get("success") else "fail"
        ax.plot(xy[:, 0], xy[:, 1], color=colour, lw=2.5 if i == 0 else 1.5, label=f"{label} ({verdict})")
        _mark_events(ax, result, xy, colour)
        points.append(xy)
    x0, x1, y0, y1 = _extent(grid)
    everything = np.concatenate([*points, [[x0, y0], [x1, y1]]])
    low, high = everything.min(0) - _MARGIN_M, everything.max(0) + _MARGIN_M
    ax.set_xlim(low[0], high[0])
    ax.set_ylim(low[1], high[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize="medium")
    ax.legend(fontsize="x-small", loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_maps(
    success: Mapping[str, Mapping[str, bool]],
    results: Mapping[str, Mapping[str, dict]],
    kinds: RowKinds,
    load_episode,
    out: Path,
) -> list[tuple[Selection, Path]]:
    """Draw the selected episodes into `out`/maps from the rows' stored results (`EpisodeResult` JSON, read
    only for the episodes drawn). `load_episode(episode_id)` gives (grid, episode); an episode whose scene
    cannot be loaded is logged and left out, the rest of the report stands."""
    written = []
    for selection in select_episodes(success, kinds):
        shown = {
            row: EpisodeResult.from_json(rs[selection.episode_id])
            for row, rs in results.items()
            if selection.episode_id in rs
        }
        if not shown:
            continue
        try:
            grid, episode = load_episode(selection.episode_id)
        except Exception as exc:  # noqa: BLE001 - a missing scene costs its map, not the report
            log.warning("no map for episode %s: %s", selection.episode_id, exc)
            continue
        (out / MAPS_DIR).mkdir(parents=True, exist_ok=True)
        path = out / MAPS_DIR / f"episode_{file_stem(selection.episode_id)}.png"
        title = f"episode {selection.episode_id} ({episode.scene_id}): {selection.caption}"
        written.append((selection, draw_map(grid, episode, shown, path, title)))
    return written
