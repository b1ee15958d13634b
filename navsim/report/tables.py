"""`navsim report RUN [RUN ...]`: the paper's navigation table (SR, change in SR, unsafe rate and its
change, PL, DG, memory and its change) plus OS, SPL, nDTW, collisions per episode, falls and invalid
actions, with 95% intervals; changes are paired differences against the first row on the episodes both
have. Markdown + CSV, and PNG plots (matplotlib, Agg).

Runs of an RxR dataset (records that carry a language) are reported as RxR's users report them: nDTW and
SDTW lead the table, and a second table breaks SR, SPL, nDTW and SDTW down by language.

Two memories: "model MB" is the navigator model's bytes as the compression toolkit accounts them (2:4
weights packed, corrections included; read from the run's variant cards, so known for model navigators
with compressed variants), the paper's memory; "memory MB" is the measured peak: GPU memory where the
navigator used a GPU, otherwise the worker's peak RSS (which includes the simulator, identical across rows
of one machine, and on the CPU the masked dense weights that stand in for the 2:4 kernels).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from navsim.engine import fidelity, metrics  # noqa: E402
from navsim.engine.embodiment import WALKING  # noqa: E402
from navsim.report import locomotion_gap, topdown  # noqa: E402
from navsim.run.results import STATUS_OK, RunStore, load_fidelity, load_run, split_by_status  # noqa: E402
from navsim.run.sources import DatasetSpec, load_episodes, load_scene  # noqa: E402
from navsim.run.variants import VARIANTS_DIR, is_dense  # noqa: E402
from scenes.rxr import language_counts  # noqa: E402

REPORT_MD = "report.md"
REPORT_CSV = "report.csv"
GAP_CSV = "locomotion_gap.csv"
PLOT_DISTRIBUTIONS = "trajectory_quality.png"
PLOT_MEMORY = "success_vs_memory.png"
PLOT_FIDELITY = "fidelity_vs_memory.png"
_MARKERS = "osD^v"
#: (column, metric, kind, scale): kind "rate" shows a percentage, "mean" a plain mean
_COLUMNS = (
    ("SR %", "success", "rate", 100.0),
    ("unsafe %", "unsafe", "rate", 100.0),
    ("PL m", "path_length_m", "mean", 1.0),
    ("DG m", "distance_to_goal_m", "mean", 1.0),
    ("memory MB", "memory_mb", "mean", 1.0),
    ("OS %", "oracle_success", "rate", 100.0),
    ("SPL %", "spl", "mean", 100.0),
    ("nDTW %", "ndtw", "mean", 100.0),
    ("collisions/ep", "collisions", "mean", 1.0),
    ("falls %", "fell", "rate", 100.0),
    ("invalid/ep", "invalid_actions", "mean", 1.0),
)
_SDTW = ("SDTW %", "sdtw", "mean", 100.0)
_BY_METRIC = {c[1]: c for c in (*_COLUMNS, _SDTW)}
#: RxR's headline metrics, the first columns of an RxR run's table
_RXR_LEAD = ("ndtw", "sdtw")
#: the metrics of the by-language table
_LANGUAGE_METRICS = ("success", "spl", "ndtw", "sdtw")
#: the instruction tokens navigators cut to fit their context: the sum over a row's queries, and per query
_DROPPED = "instruction_tokens_dropped"
_DROPPED_COLUMNS = ("cut tokens", "cut/query")
#: fidelity to dense, (column, metric, scale): action fidelity (teacher-forced on dense's queries, cluster
#: bootstrap over episodes), then trajectory fidelity (closed loop, against dense's walked path)
_ACTION_COLUMNS = (
    ("agree %", fidelity.QUERY_AGREE, 100.0),
    ("kind agree %", fidelity.QUERY_KIND_AGREE, 100.0),
    ("KL mnat", fidelity.QUERY_KL, 1000.0),
    ("replay invalid %", fidelity.QUERY_INVALID, 100.0),
)
_TRAJECTORY_COLUMNS = (
    ("DTW dev m", fidelity.DEVIATION_M, 1.0),
    ("nDTW→dense %", fidelity.NDTW_TO_DENSE, 100.0),
)
#: the paired change of the deviation against dense's own (a second dense run with another seed)
_FLOOR_DELTA = ("Δdev vs floor m", fidelity.DEVIATION_M)
#: a run with a latency: the thinking time applied, pooled over the variant's queries, (column, metric)
_LATENCY_COLUMNS = (
    ("latency p50 ms", "latency_applied_p50_s"),
    ("latency p90 ms", "latency_applied_p90_s"),
)
#: the paired changes shown, as in the paper's table
_DELTAS = (("ΔSR", "success", 100.0), ("Δunsafe", "unsafe", 100.0), ("Δmemory MB", "memory_mb", 1.0))


@dataclass(frozen=True)
class Row:
    label: str
    episodes: int
    errors: int
    per_episode: dict[str, dict[str, float]]  # episode id -> metric -> value
    model_mb: float | None = None  # the navigator model's accounted bytes (None: not a compressed model)
    variant: str = "dense"
    results: dict[str, dict] | None = None  # episode id -> its stored result (JSON), for the episode maps
    languages: dict[str, str] | None = None  # episode id -> its RxR language, errors included (None: R2R)
    queries: dict[str, list[dict]] | None = None  # episode id -> its replayed queries' fidelity records
    deviation: dict[str, dict[str, float]] | None = None  # episode id -> trajectory fidelity to dense
    floor: dict[str, dict[str, float]] | None = None  # episode id -> dense's own (second seed) deviation
    latencies_s: tuple[float, ...] = ()  # the thinking time applied to each query (a run with a latency)
    navigator: str = ""
    embodiment: str = WALKING  # how the run carried out commands (navsim.engine.embodiment)


@dataclass(frozen=True)
class ReportFiles:
    markdown: Path
    csv: Path
    plots: tuple[Path, ...]
    maps: tuple[Path, ...] = ()


def _memory_mb(m: dict) -> float:
    gpu = m.get("peak_gpu_mb")
    return float(gpu) if gpu is not None else float(m["peak_rss_mb"])


def model_mb_by_variant(run: Path) -> dict[str, float]:
    """Model bytes per variant from the run's variant cards; the dense model's from any card's baseline."""
    out: dict[str, float] = {}
    for card_path in sorted((run / VARIANTS_DIR).glob("*.json")):
        card = json.loads(card_path.read_text())
        memory = card.get("memory") or {}
        if "total_bytes" in memory:
            out[card["variant"]] = memory["total_bytes"] / 1e6
            out.setdefault("dense", memory["dense_total_bytes"] / 1e6)
    return out


def load_rows(runs: list[Path]) -> list[Row]:
    """One row per (run, variant); labelled by variant, prefixed by the navigator when runs differ in it
    and followed by the embodiment when they differ in that."""
    loaded = [(run, *load_run(run, ("navigator", "variants"))) for run in runs]
    navigators = {body["config"]["navigator"] for _, body, _ in loaded}
    embodiments = {_embodiment(body["config"]) for _, body, _ in loaded}
    rows = []
    for run, body, records in loaded:
        config = body["config"]
        model_mb = model_mb_by_variant(run)
        queries, deviations, floor = _fidelity_of(config["variants"], records, load_fidelity(run))
        for variant in config["variants"]:
            ok, errors = split_by_status(r for r in records if r["variant"] == variant)
            per_episode, results, latencies = {}, {}, []
            for r in sorted(ok, key=lambda r: str(r["episode_id"])):  # the resampling sees episode order
                m = dict(r["result"]["metrics"])
                m["memory_mb"] = _memory_mb(m)
                per_episode[r["episode_id"]] = m
                if "trajectory" in r["result"]:
                    results[r["episode_id"]] = r["result"]
                latencies += _applied_latencies(r["result"])
            label = f"{config['navigator']}:{variant}" if len(navigators) > 1 else variant
            label += f" [{_embodiment(config)}]" if len(embodiments) > 1 else ""
            mb = model_mb.get("dense" if is_dense(variant) else variant)
            languages = {r["episode_id"]: r["language"] for r in (*ok, *errors) if "language" in r}
            rows.append(
                Row(
                    label,
                    len(ok),
                    len(errors),
                    per_episode,
                    mb,
                    variant,
                    results,
                    languages=languages or None,
                    queries=queries.get(variant),
                    deviation=deviations.get(variant),
                    floor=floor,
                    latencies_s=tuple(latencies),
                    navigator=config["navigator"],
                    embodiment=_embodiment(config),
                )
            )
    return rows


def _embodiment(config: dict) -> str:
    """A run's embodiment: its run.json stores one only where it is not the default."""
    return config.get("loop", {}).get("embodiment", WALKING)


def _applied_latencies(result: dict) -> list[float]:
    """The thinking time applied to each of an episode's queries (none: a run without a latency)."""
    return [a["latency_applied_s"] for a in result.get("actions", ()) if "latency_applied_s" in a]


def _path_xy(result: dict) -> list:
    return [p[1:3] for p in result["trajectory"]]


def _fidelity_of(variants: list[str], records: list[dict], stage: list[dict]):
    """From a run's records and its fidelity stage's: variant -> episode id -> replayed queries, variant
    -> episode id -> trajectory fidelity to dense, and dense's floor (None without a dense variant)."""
    dense = next((v for v in variants if is_dense(v)), None)
    if dense is None:
        return {}, {}, None
    ok = [r for r in records if r["status"] == STATUS_OK and "trajectory" in r["result"]]
    dense_paths = {r["episode_id"]: _path_xy(r["result"]) for r in ok if r["variant"] == dense}
    deviations: dict[str, dict] = {}
    for r in sorted(ok, key=lambda r: str(r["episode_id"])):
        if r["variant"] != dense and r["episode_id"] in dense_paths:
            deviation = fidelity.trajectory_deviation(_path_xy(r["result"]), dense_paths[r["episode_id"]])
            deviations.setdefault(r["variant"], {})[r["episode_id"]] = deviation
    queries: dict[str, dict] = {}
    floor: dict[str, dict] = {}
    for r in sorted((r for r in stage if r["status"] == STATUS_OK), key=lambda r: str(r["episode_id"])):
        for variant, records_of in r.get("queries", {}).items():
            queries.setdefault(variant, {})[r["episode_id"]] = records_of
        if "result" in r and r["episode_id"] in dense_paths:
            floor[r["episode_id"]] = fidelity.trajectory_deviation(
                _path_xy(r["result"]), dense_paths[r["episode_id"]]
            )
    deviations[dense] = floor
    return queries, deviations, floor


def _fmt(e: metrics.Estimate, scale: float) -> str:
    if math.isnan(e.value):
        return "–"
    return f"{e.value * scale:.1f} [{e.low * scale:.1f}, {e.high * scale:.1f}]"


def _estimate(row: Row, metric: str, kind: str, seed: int) -> metrics.Estimate:
    values = [m[metric] for m in row.per_episode.values() if m.get(metric) is not None]
    return metrics.rate(values) if kind == "rate" else metrics.mean(values, seed)


def is_rxr(rows: list[Row]) -> bool:
    """The runs are of an RxR dataset: their records carry languages."""
    return any(row.languages for row in rows)


def dropped_tokens(row: Row) -> tuple[int, float]:
    """The instruction tokens the row's navigator cut over all its queries, and their mean per query
    (NaN without queries); records written before the count existed count none."""
    total = sum(int(m.get(_DROPPED, 0)) for m in row.per_episode.values())
    queries = sum(int(m.get("actions", 0)) for m in row.per_episode.values())
    return total, total / queries if queries else math.nan


def shows_dropped(rows: list[Row]) -> bool:
    """The table has the cut-token columns: an RxR run's (long instructions) always, any other's where a
    navigator cut something."""
    return is_rxr(rows) or any(dropped_tokens(row)[0] for row in rows)


_NO_ESTIMATE = metrics.Estimate(math.nan, math.nan, math.nan, 0)


def fidelity_estimates(row: Row, seed: int) -> dict[str, metrics.Estimate]:
    """The row's fidelity to dense: ACTION_METRICS over its replayed queries, the trajectory metrics'
    means over episodes, and the paired difference of its deviation against dense's floor."""
    out = dict.fromkeys([c[1] for c in _ACTION_COLUMNS + _TRAJECTORY_COLUMNS] + ["delta_floor"], _NO_ESTIMATE)
    if row.queries:
        out.update(fidelity.action_fidelity([row.queries[e] for e in sorted(row.queries)], seed))
    if row.deviation:
        for _, metric, _ in _TRAJECTORY_COLUMNS:
            out[metric] = metrics.mean([d[metric] for d in row.deviation.values()], seed)
        if row.floor:
            mine = {e: d[fidelity.DEVIATION_M] for e, d in row.deviation.items()}
            base = {e: d[fidelity.DEVIATION_M] for e, d in row.floor.items()}
            out["delta_floor"] = metrics.paired_difference(mine, base, seed)
    return out


def _fidelity_cells(est: dict[str, metrics.Estimate]) -> tuple[list[str], dict]:
    cells = [_fmt(est[metric], scale) for _, metric, scale in _ACTION_COLUMNS + _TRAJECTORY_COLUMNS]
    cells.append(_fmt(est["delta_floor"], 1.0))
    values = {}
    for name, e in est.items():
        key = {"delta_floor": "delta_dtw_deviation_m_vs_floor"}.get(name, name)
        values.update({key: e.value, f"{key}_low": e.low, f"{key}_high": e.high, f"{key}_n": e.n})
    return cells, values


@dataclass(frozen=True)
class _ColumnGroup:
    """Columns a table shows only for some runs (latencies, cut tokens): their headers, and a row's cells
    and CSV values."""

    header: tuple[str, ...]
    cells: Callable[[Row], tuple[list[str], dict]]


@dataclass(frozen=True)
class _Layout:
    lead: list[tuple]  # RxR's leading columns (nDTW, SDTW)
    tail: list[tuple]  # _COLUMNS after the memory column, less the lead
    groups: list[_ColumnGroup]

    @property
    def columns(self) -> list[tuple]:
        return [*_COLUMNS, *(c for c in self.lead if c not in _COLUMNS)]


def _layout(rows: list[Row]) -> _Layout:
    lead = [_BY_METRIC[m] for m in _RXR_LEAD] if is_rxr(rows) else []
    groups = []
    if any(row.latencies_s for row in rows):
        groups.append(_ColumnGroup(tuple(c[0] for c in _LATENCY_COLUMNS), _latency_cells))
    if shows_dropped(rows):
        groups.append(_ColumnGroup(_DROPPED_COLUMNS, _dropped_cells))
    return _Layout(lead, [c for c in _COLUMNS[5:] if c not in lead], groups)


def _header(layout: _Layout) -> list[str]:
    header = ["variant", "episodes", "errors"] + [c[0] for c in layout.lead]
    header += [c[0] for c in _COLUMNS[:2]] + [_DELTAS[0][0], _DELTAS[1][0]] + [c[0] for c in _COLUMNS[2:5]]
    header += [_DELTAS[2][0], "model MB", "Δmodel MB"]
    header += [c[0] for c in _ACTION_COLUMNS + _TRAJECTORY_COLUMNS] + [_FLOOR_DELTA[0]]
    header += [c[0] for c in layout.tail]
    return header + [name for group in layout.groups for name in group.header]


def table(rows: list[Row], seed: int = 0) -> tuple[list[str], list[list[str]], list[dict]]:
    """Header, formatted cells and machine-readable values (for the CSV) of the report table; an RxR
    run's starts with nDTW and SDTW."""
    layout = _layout(rows)
    cells, values = [], []
    for row in rows:
        line, value = _row(row, rows[0], layout, seed)
        cells.append(line)
        values.append(value)
    return _header(layout), cells, values


def _row(row: Row, base: Row, layout: _Layout, seed: int) -> tuple[list[str], dict]:
    """One row's cells, in `_header`'s order, and its CSV values; deltas are paired against `base`."""
    est = {c[1]: _estimate(row, c[1], c[2], seed) for c in layout.columns}
    deltas = {}
    for name, metric, _scale in _DELTAS:
        a = {k: float(m[metric]) for k, m in row.per_episode.items()}
        b = {k: float(m[metric]) for k, m in base.per_episode.items()}
        deltas[name] = metrics.paired_difference(a, b, seed)
    scale = {c[1]: c[3] for c in layout.columns}
    line = [row.label, str(row.episodes), str(row.errors)] + [_fmt(est[c[1]], c[3]) for c in layout.lead]
    line += [_fmt(est["success"], 100.0), _fmt(est["unsafe"], 100.0)]
    line += [_fmt(deltas["ΔSR"], 100.0), _fmt(deltas["Δunsafe"], 100.0)]
    line += [_fmt(est[m], scale[m]) for m in ("path_length_m", "distance_to_goal_m", "memory_mb")]
    line += [_fmt(deltas["Δmemory MB"], 1.0)]
    model_delta = None if row.model_mb is None or base.model_mb is None else row.model_mb - base.model_mb
    line += ["–" if row.model_mb is None else f"{row.model_mb:.1f}"]
    line += ["–" if model_delta is None else f"{model_delta:+.1f}"]
    fidelity_cells, fidelity_values = _fidelity_cells(fidelity_estimates(row, seed))
    line += fidelity_cells
    line += [_fmt(est[c[1]], c[3]) for c in layout.tail]
    value = {"variant": row.label, "episodes": row.episodes, "errors": row.errors}
    value.update(model_mb=row.model_mb, delta_model_mb=model_delta)
    value.update(_estimate_values(est))
    for name, metric, _scale in _DELTAS:
        d = deltas[name]
        value.update(
            {f"delta_{metric}": d.value, f"delta_{metric}_low": d.low, f"delta_{metric}_high": d.high}
        )
        value[f"delta_{metric}_pairs"] = d.n
    value.update(fidelity_values)
    for group in layout.groups:
        group_cells, group_values = group.cells(row)
        line += group_cells
        value.update(group_values)
    return line, value


def _latency_cells(row: Row) -> tuple[list[str], dict]:
    percentiles = metrics.latency_percentiles(row.latencies_s)
    return [_ms(percentiles[metric]) for _, metric in _LATENCY_COLUMNS], percentiles


def _ms(seconds: float) -> str:
    return "–" if math.isnan(seconds) else f"{seconds * 1e3:.0f}"


def _dropped_cells(row: Row) -> tuple[list[str], dict]:
    total, per_query = dropped_tokens(row)
    cells = [str(total), "–" if math.isnan(per_query) else f"{per_query:.1f}"]
    return cells, {f"{_DROPPED}_sum": total, f"{_DROPPED}_per_query": per_query}


def _estimate_values(est: dict[str, metrics.Estimate]) -> dict:
    out = {}
    for metric, e in est.items():
        out.update({metric: e.value, f"{metric}_low": e.low, f"{metric}_high": e.high})
    return out


def language_table(rows: list[Row], seed: int = 0) -> tuple[list[str], list[list[str]], list[dict]]:
    """One row per (variant, language) of an RxR run, in the variants' order and LANGUAGES': SR, SPL,
    nDTW and SDTW with their intervals. Empty for runs without languages."""
    columns = [_BY_METRIC[m] for m in _LANGUAGE_METRICS]
    header = ["variant", "language", "episodes", "errors"] + [c[0] for c in columns]
    cells, values = [], []
    for row in rows:
        languages = row.languages or {}
        for code in language_counts(languages.values()):
            ids = {e for e, c in languages.items() if c == code}
            part = Row(row.label, 0, 0, {e: m for e, m in row.per_episode.items() if e in ids})
            est = {c[1]: _estimate(part, c[1], c[2], seed) for c in columns}
            errors = len(ids) - len(part.per_episode)
            cells.append(
                [row.label, code, str(len(part.per_episode)), str(errors)]
                + [_fmt(est[c[1]], c[3]) for c in columns]
            )
            value = {"variant": row.label, "language": code, "episodes": len(part.per_episode)}
            values.append({**value, "errors": errors, **_estimate_values(est)})
    return header, cells, values


def row_kinds(rows: list[Row]) -> topdown.RowKinds:
    """The first row is the baseline; pruned rows without a correction (whole-model ones first) and
    corrected rows, read from their variant specs."""
    from vla_bridge.compress import parse_variant
    from vla_bridge.compress.spec import SelectionConfig

    pruned, corrected = [], []
    for row in rows[1:]:
        config = parse_variant(row.variant)
        if config.prune is not None:
            target = corrected if config.correction is not None else pruned
            target.append((config.selection != SelectionConfig(), row.label))
    return topdown.RowKinds(
        rows[0].label,
        tuple(label for _, label in sorted(pruned, key=lambda p: p[0])),
        tuple(label for _, label in corrected),
    )


def episode_loader(run: Path, config: dict):
    """(grid, episode) by episode id, from the dataset of the run's configuration, for the maps."""
    dataset = config.get("dataset")

    def load(episode_id: str):
        if dataset is None:
            raise ValueError(f"{run}: run.json names no dataset")
        spec = DatasetSpec(**dataset)
        episode = next((e for e in load_episodes(spec) if e.episode_id == episode_id), None)
        if episode is None:
            raise ValueError(f"episode {episode_id} is not in {spec}")
        return load_scene(spec, episode.scene_id).grid, episode

    return load


def maps_markdown(maps: list[tuple[topdown.Selection, Path]], out: Path) -> list[str]:
    if not maps:
        return []
    lines = [
        "",
        "## Episode maps",
        "",
        "Floor plan from the scene's grid; dashed: the reference path; dotted circle: the goal; "
        "dots: where the navigator was queried; squares: stops; crosses: collisions; red stars: falls.",
        "",
    ]
    for selection, path in maps:
        lines += [
            f"**{selection.caption}** (episode {selection.episode_id})",
            "",
            f"![episode {selection.episode_id}]({path.relative_to(out).as_posix()})",
            "",
        ]
    return lines


def _markdown_table(header: list[str], cells: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return lines + ["| " + " | ".join(line) + " |" for line in cells]


def markdown(
    header: list[str],
    cells: list[list[str]],
    runs: list[Path],
    by_language: tuple | None = None,
    gaps: list[locomotion_gap.Gap] | None = None,
) -> str:
    """The report's text; `by_language` (language_table's header and cells) and `gaps` (walking against
    kinematic runs) add their sections."""
    lines = [
        "# Navigation results",
        "",
        "Runs: " + ", ".join(f"`{r}`" for r in runs),
        "",
        "Values with 95% intervals: Wilson for rates, seeded bootstrap for means. Δ columns are paired "
        "differences against the first row, on the episodes both rows finished. Error episodes are "
        "counted apart, never as successes or failures.",
        "",
        "Fidelity to dense: agree / kind agree / KL / replay invalid are measured on dense's own queries"
        " replayed to each variant (the same parsed action, the same kind of move, the mean KL "
        "divergence of the answer tokens' distributions from dense's in thousandths of a nat, answers "
        "that do not parse), intervals by bootstrap over episodes; DTW dev is the mean distance between "
        "DTW-aligned points of the variant's walked path and dense's, nDTW→dense the nDTW against "
        "dense's path, and Δdev vs floor the paired difference from dense's own deviation in a second "
        "run with another seed (the dense row's DTW dev).",
        *_latency_note(header),
        "",
        *_markdown_table(header, cells),
    ]
    if by_language and by_language[1]:
        lines += ["", "## By language", "", *_markdown_table(*by_language)]
    lines += _gap_section(gaps or [])
    return "\n".join(lines) + "\n"


def _gap_section(gaps: list[locomotion_gap.Gap]) -> list[str]:
    if not gaps:
        return []
    header = ["navigator", "variant", "pairs", *(c[0] for c in locomotion_gap.GAP_COLUMNS)]
    cells = [
        [g.navigator, g.variant, str(g.estimates["success"].n)]
        + [_fmt(g.estimates[metric], scale) for _, metric, scale in locomotion_gap.GAP_COLUMNS]
        for g in gaps
    ]
    return [
        "",
        "## Locomotion gap",
        "",
        "Per variant, the walking robot's SR, unsafe rate and DG minus the kinematic robot's (each action "
        "executed exactly, as the training world does), paired on the episodes both runs finished: the part "
        "of a variant's result that is the legs rather than the model.",
        "",
        *_markdown_table(header, cells),
    ]


def _latency_note(header: list[str]) -> list[str]:
    if _LATENCY_COLUMNS[0][0] not in header:
        return []
    return [
        "",
        "Latency p50 / p90: the simulated thinking time applied to the variant's queries (--latency), "
        "pooled over its episodes, in whole control steps.",
    ]


def plot_distributions(rows: list[Row], path: Path) -> Path:
    """Path length and distance-to-goal distributions per row (the paper's trajectory-quality figure):
    one horizontal box a row, in the table's order from the top, so that a study's long variant names stay
    readable however many rows it has."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 1.5 + 0.4 * len(rows)), sharey=True)
    for ax, (metric, title) in zip(
        axes,
        (("path_length_m", "path length (m)"), ("distance_to_goal_m", "distance to goal (m)")),
        strict=True,
    ):
        data = [[m[metric] for m in r.per_episode.values()] or [math.nan] for r in rows]
        ax.boxplot(data, tick_labels=[r.label for r in rows], showmeans=True, orientation="horizontal")
        ax.set_title(title)
    axes[0].invert_yaxis()  # shared: both panels list the rows top-down
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def point_styles(count: int) -> list[tuple[tuple[float, float, float], str]]:
    """A colour and a marker for each of `count` points, no two alike up to 50: the ten colours of
    `tab10`, then the same colours with the next marker, so that an eleventh variant does not look like
    the first."""
    colours = plt.get_cmap("tab10").colors
    return [(colours[i % len(colours)], _MARKERS[(i // len(colours)) % len(_MARKERS)]) for i in range(count)]


def _plot_against_memory(
    rows: list[Row], path: Path, *, seed: int, estimate: Callable[[Row], metrics.Estimate], ylabel: str,
    fit_top: bool,
) -> Path:  # fmt: skip
    """One point a variant: `estimate(row)`, a rate with its interval, in percent against memory (model
    bytes where known), the legend beside the axes, off the points. `fit_top`: the axis ends just above
    the highest interval, so that low rates stay apart; else it spans 0 to 100%."""
    fig, ax = plt.subplots(figsize=(8, 4))
    top = 0.0
    for r, (colour, marker) in zip(rows, point_styles(len(rows)), strict=True):
        e = estimate(r)
        if math.isnan(e.value):
            continue
        mem = r.model_mb if r.model_mb is not None else _estimate(r, "memory_mb", "mean", seed).value
        top = max(top, e.high * 100)
        ax.errorbar(
            [mem],
            [e.value * 100],
            yerr=[[max(0.0, e.value - e.low) * 100], [max(0.0, e.high - e.value) * 100]],
            fmt=marker,
            color=colour,
            capsize=4,
            label=r.label,
        )
    ax.set_xlabel("navigator memory (MB; model bytes where known)")
    ax.set_ylabel(ylabel)
    ax.set_ylim(-5, (min(100.0, top * 1.15) if fit_top else 100.0) + 5)  # a 0% row stays off the axis
    if ax.get_legend_handles_labels()[0]:  # no row finished an episode: an empty plot, no legend
        ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_success_vs_memory(rows: list[Row], path: Path, seed: int = 0) -> Path:
    """SR with its interval against memory, its axis fitted to the rates."""
    return _plot_against_memory(
        rows, path, seed=seed, estimate=lambda r: _estimate(r, "success", "rate", seed),
        ylabel="success rate (%)", fit_top=True,
    )  # fmt: skip


def plot_fidelity_vs_memory(rows: list[Row], path: Path, seed: int = 0) -> Path:
    """Exact action agreement with dense, with its interval, against model bytes: one point a variant."""
    return _plot_against_memory(
        rows, path, seed=seed, estimate=lambda r: fidelity_estimates(r, seed)[fidelity.QUERY_AGREE],
        ylabel="action agreement with dense (%)", fit_top=False,
    )  # fmt: skip


def _write_csv(path: Path, values: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(values[0]))
        writer.writeheader()
        writer.writerows(values)


def write_report(runs: list[str | Path], out: str | Path | None = None, seed: int = 0) -> ReportFiles:
    """Write report.md, report.csv and the plots into `out` (default: the first run's folder)."""
    runs = [Path(r) for r in runs]
    out = Path(out) if out is not None else runs[0]
    rows = load_rows(runs)  # before anything is created: a missing or damaged run writes nothing
    out.mkdir(parents=True, exist_ok=True)
    header, cells, values = table(rows, seed)
    language_header, language_cells, language_values = language_table(rows, seed)
    maps = []
    if rows:
        results = {row.label: row.results or {} for row in rows}
        success = {row.label: {e: bool(m["success"]) for e, m in row.per_episode.items()} for row in rows}
        load_episode = episode_loader(runs[0], RunStore(runs[0]).config())
        maps = topdown.write_maps(success, results, row_kinds(rows), load_episode, out)
    md = out / REPORT_MD
    by_language = (language_header, language_cells)
    gaps = locomotion_gap.gaps(rows, seed)
    md.write_text(markdown(header, cells, runs, by_language, gaps) + "\n".join(maps_markdown(maps, out)))
    if gaps:
        _write_csv(out / GAP_CSV, [locomotion_gap.gap_values(g) for g in gaps])
    csv_path = out / REPORT_CSV
    fieldnames = list(values[0]) if values else ["variant"]
    if language_values:  # the by-language rows follow the variants', their language in its own column
        fieldnames.insert(1, "language")
    with open(csv_path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fieldnames, restval="")
        writer.writeheader()
        writer.writerows([*values, *language_values])
    plots = (
        plot_distributions(rows, out / PLOT_DISTRIBUTIONS),
        plot_success_vs_memory(rows, out / PLOT_MEMORY, seed),
        plot_fidelity_vs_memory(rows, out / PLOT_FIDELITY, seed),
    )
    return ReportFiles(md, csv_path, plots, tuple(path for _, path in maps))
