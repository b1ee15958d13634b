"""Report files from a run folder: the paper-style table with paired changes, CSV, and the plots."""

import csv
import json

import pytest

from navsim.report.tables import (
    PLOT_DISTRIBUTIONS,
    PLOT_MEMORY,
    REPORT_CSV,
    REPORT_MD,
    point_styles,
    write_report,
)
from navsim.run.results import STATUS_ERROR, STATUS_OK, RunStore, episode_key


def _metrics(success, unsafe, rss_mb, path_m):
    return {
        "success": success,
        "oracle_success": True,
        "unsafe": unsafe,
        "collided": unsafe,
        "fell": False,
        "spl": 0.8 if success else 0.0,
        "ndtw": 0.5,
        "path_length_m": path_m,
        "distance_to_goal_m": 1.0,
        "collisions": int(unsafe),
        "invalid_actions": 0,
        "peak_rss_mb": rss_mb,
        "peak_gpu_mb": None,
    }


def _run(folder, navigator, outcomes):
    """outcomes: variant -> list of (success, unsafe) per episode; None is an error episode."""
    store = RunStore(folder)
    store.open({"navigator": navigator, "variants": list(outcomes)})
    for v, (variant, per_episode) in enumerate(outcomes.items()):
        for i, outcome in enumerate(per_episode):
            record = {"key": episode_key(variant, str(i)), "variant": variant, "episode_id": str(i)}
            if outcome is None:
                store.append({**record, "status": STATUS_ERROR, "error": {"message": "boom"}})
            else:
                metrics = _metrics(*outcome, rss_mb=1000.0 - 200.0 * v, path_m=5.0 + v)
                store.append({**record, "status": STATUS_OK, "result": {"metrics": metrics}})
    return folder


def _csv_rows(path):
    with open(path, newline="") as f:
        return {r["variant"]: r for r in csv.DictReader(f)}


def test_report_table_has_paired_changes_against_the_first_variant(tmp_path):
    run = _run(tmp_path / "run", "reference", {
        "dense": [(True, False)] * 4,
        "wanda-2:4": [(True, False), (False, True), (False, True), (True, False), None],
    })  # fmt: skip
    files = write_report([run])
    assert files.markdown == run / REPORT_MD and files.csv == run / REPORT_CSV
    text = files.markdown.read_text()
    assert "| variant | episodes | errors | SR % | unsafe % | ΔSR | Δunsafe |" in text
    rows = _csv_rows(files.csv)
    wanda = rows["wanda-2:4"]
    assert (wanda["episodes"], wanda["errors"]) == ("4", "1")
    assert float(wanda["success"]) == pytest.approx(0.5)
    assert float(wanda["delta_success"]) == pytest.approx(-0.5) and wanda["delta_success_pairs"] == "4"
    assert float(wanda["delta_unsafe"]) == pytest.approx(0.5)
    assert float(wanda["delta_memory_mb"]) == pytest.approx(-200.0)
    assert float(rows["dense"]["delta_success"]) == 0.0
    assert float(wanda["success_low"]) < 0.5 < float(wanda["success_high"])
    for name in (PLOT_DISTRIBUTIONS, PLOT_MEMORY):
        assert (run / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_over_runs_of_different_navigators_labels_rows_by_navigator(tmp_path):
    oracle = _run(tmp_path / "oracle", "oracle", {"dense": [(True, False)] * 3})
    forward = _run(tmp_path / "forward", "forward", {"dense": [(False, True)] * 3})
    files = write_report([oracle, forward], tmp_path)
    rows = _csv_rows(files.csv)
    assert set(rows) == {"oracle:dense", "forward:dense"}
    assert float(rows["forward:dense"]["delta_success"]) == pytest.approx(-1.0)


def test_model_memory_comes_from_the_variant_cards(tmp_path):
    run = _run(
        tmp_path / "run", "reference", {"dense": [(True, False)] * 2, "wanda-2:4": [(False, True)] * 2}
    )
    cards = run / "variants"
    cards.mkdir()
    memory = {"total_bytes": 30_000_000, "dense_total_bytes": 52_000_000}
    (cards / "wanda-2_4.json").write_text(json.dumps({"variant": "wanda-2:4", "memory": memory}))
    rows = _csv_rows(write_report([run]).csv)
    assert float(rows["dense"]["model_mb"]) == pytest.approx(52.0)
    assert float(rows["wanda-2:4"]["model_mb"]) == pytest.approx(30.0)
    assert float(rows["wanda-2:4"]["delta_model_mb"]) == pytest.approx(-22.0)
    assert "| model MB | Δmodel MB |" in (run / REPORT_MD).read_text()


def test_model_memory_is_unknown_without_cards(tmp_path):
    rows = _csv_rows(write_report([_run(tmp_path / "run", "oracle", {"dense": [(True, False)]})]).csv)
    assert rows["dense"]["model_mb"] == ""


def test_every_point_of_a_large_study_has_its_own_style():
    styles = point_styles(25)
    assert len(set(styles)) == 25
    assert styles[10][0] == styles[0][0] and styles[10][1] != styles[0][1]


def _varied_run(folder):
    """Two variants, ten episodes each, path lengths that differ per episode (the bootstrap has work)."""
    store = RunStore(folder)
    store.open({"navigator": "reference", "variants": ["dense", "wanda-2:4"]})
    for v, variant in enumerate(("dense", "wanda-2:4")):
        for i in range(10):
            path_m = 1.0 + 0.37 * i * (v + 1)
            metrics = _metrics(i % 3 != v, i % 4 == 0, rss_mb=900.0 + 7.0 * i, path_m=path_m)
            record = {"key": episode_key(variant, f"ep{i}"), "variant": variant, "episode_id": f"ep{i}"}
            store.append({**record, "status": STATUS_OK, "result": {"metrics": metrics}})
    return folder


def test_shuffled_records_give_identical_summaries_and_reports(tmp_path):
    import random

    from navsim.run.results import load_run
    from navsim.run.runner import summarize

    run = _varied_run(tmp_path / "run")
    files = write_report([run])
    before = (files.markdown.read_text(), files.csv.read_text())
    records = load_run(run)[1]
    summary = summarize(records, ("dense", "wanda-2:4"), seed=0)
    lines = (run / "episodes.jsonl").read_text().splitlines(keepends=True)
    random.Random(7).shuffle(lines)
    (run / "episodes.jsonl").write_text("".join(lines))
    shuffled = load_run(run)[1]
    assert [r["key"] for r in shuffled] != [r["key"] for r in records]
    assert summarize(shuffled, ("dense", "wanda-2:4"), seed=0) == summary
    files = write_report([run])
    assert (files.markdown.read_text(), files.csv.read_text()) == before
    low, high = summary["wanda-2:4"]["path_length_m"]["low"], summary["wanda-2:4"]["path_length_m"]["high"]
    assert low < summary["wanda-2:4"]["path_length_m"]["value"] < high


def test_report_counts_each_episode_once_when_the_file_repeats_records(tmp_path):
    run = _run(tmp_path / "run", "oracle", {"dense": [(True, False), (False, False)]})
    episodes = run / "episodes.jsonl"
    episodes.write_text(episodes.read_text() * 2)  # as two writers into one folder would leave it
    rows = _csv_rows(write_report([run]).csv)
    assert rows["dense"]["episodes"] == "2"
    assert float(rows["dense"]["success"]) == pytest.approx(0.5)
    assert "| dense | 2 | 0 |" in (run / REPORT_MD).read_text()


def _rxr_run(folder):
    """Two variants over four episodes in two languages; dense succeeds on all, pruned on the English."""
    store = RunStore(folder)
    store.open({"navigator": "reference", "variants": ["dense", "wanda-2:4"]})
    languages = ["en-US", "hi-IN", "en-US", "hi-IN"]
    for variant in ("dense", "wanda-2:4"):
        for i, language in enumerate(languages):
            ok = variant == "dense" or language == "en-US"
            metrics = {**_metrics(ok, False, 900.0, 6.0), "ndtw": 0.9 if ok else 0.3}
            metrics["sdtw"] = metrics["ndtw"] if ok else 0.0
            store.append({
                "key": episode_key(variant, str(i)), "variant": variant, "episode_id": str(i),
                "language": language, "instruction_id": str(50 + i),
                "status": STATUS_OK, "result": {"metrics": metrics},
            })  # fmt: skip
    return folder


def test_an_rxr_run_leads_with_ndtw_and_sdtw_and_breaks_results_down_by_language(tmp_path):
    files = write_report([_rxr_run(tmp_path / "run")])
    text = files.markdown.read_text()
    assert "| variant | episodes | errors | nDTW % | SDTW % | SR % |" in text
    assert text.count("nDTW %") == 2  # the main table's lead, the by-language table; not repeated later
    assert "## By language" in text
    assert "| variant | language | episodes | errors | SR % | SPL % | nDTW % | SDTW % |" in text
    assert "| wanda-2:4 | hi-IN | 2 | 0 | 0.0 [" in text and "| wanda-2:4 | en-US | 2 | 0 | 100.0 [" in text
    with open(files.csv, newline="") as f:
        rows = list(csv.DictReader(f))
    by_language = {(r["variant"], r["language"]): r for r in rows}
    assert float(by_language[("wanda-2:4", "")]["sdtw"]) == pytest.approx(0.45)
    assert float(by_language[("wanda-2:4", "hi-IN")]["ndtw"]) == pytest.approx(0.3)
    assert float(by_language[("dense", "en-US")]["success"]) == 1.0


def test_the_instruction_tokens_cut_are_summed_per_variant_and_given_per_query(tmp_path):
    store = RunStore(tmp_path / "run")
    store.open({"navigator": "reference", "variants": ["dense", "wanda-2:4"]})
    cut = {"dense": [0, 0], "wanda-2:4": [90, 30]}  # over 10 and 20 queries
    for variant, per_episode in cut.items():
        for i, dropped in enumerate(per_episode):
            metrics = {**_metrics(True, False, 900.0, 6.0), "actions": 10 * (i + 1)}
            metrics["instruction_tokens_dropped"] = dropped
            store.append({
                "key": episode_key(variant, str(i)), "variant": variant, "episode_id": str(i),
                "status": STATUS_OK, "result": {"metrics": metrics},
            })  # fmt: skip
    files = write_report([tmp_path / "run"])
    text = files.markdown.read_text()
    assert "| cut tokens | cut/query |" in text
    assert text.count(" | 0 | 0.0 |") == 1 and " | 120 | 4.0 |" in text  # 120 tokens over 30 queries
    rows = _csv_rows(files.csv)
    assert int(rows["wanda-2:4"]["instruction_tokens_dropped_sum"]) == 120
    assert float(rows["wanda-2:4"]["instruction_tokens_dropped_per_query"]) == pytest.approx(4.0)


def test_an_rxr_run_always_shows_the_cut_tokens_and_an_r2r_run_without_cuts_never(tmp_path):
    assert "| cut tokens | cut/query |" in write_report([_rxr_run(tmp_path / "rxr")]).markdown.read_text()
    r2r = write_report([_run(tmp_path / "r2r", "reference", {"dense": [(True, False)] * 2})])
    assert "cut tokens" not in r2r.markdown.read_text()
    assert "instruction_tokens_dropped_sum" not in _csv_rows(r2r.csv)["dense"]


def test_an_r2r_run_has_no_language_table_and_no_language_column(tmp_path):
    run = _run(tmp_path / "run", "reference", {"dense": [(True, False)] * 2})
    files = write_report([run])
    assert "By language" not in files.markdown.read_text() and "SDTW" not in files.markdown.read_text()
    assert "language" not in _csv_rows(files.csv)["dense"]


def _fidelity_run(folder):
    """Dense and one variant on two episodes with straight-line trajectories, its replayed queries (3 of 4
    agree) and dense's floor run, which walks dense's path exactly."""
    from navsim.run.results import FIDELITY_FILE, RecordLog

    store = RunStore(folder)
    store.open({"navigator": "reference", "variants": ["dense", "wanda-2:4"]})
    offset = {"dense": 0.0, "wanda-2:4": 0.5}
    for variant in offset:
        for e in ("0", "1"):
            trajectory = [[0.2 * t, float(t), offset[variant], 0.3, 0.0] for t in range(9)]
            result = {"metrics": _metrics(False, False, 900.0, 8.0), "trajectory": trajectory}
            record = {
                "key": episode_key(variant, e),
                "variant": variant,
                "episode_id": e,
                "status": STATUS_OK,
            }
            store.append({**record, "result": result})
    stage = RecordLog(folder / FIDELITY_FILE)
    query = {"agree": True, "kind_agree": True, "invalid": False, "kl_nats": 0.002}
    for e, queries in (("0", [query, query]), ("1", [query, {**query, "agree": False, "kl_nats": 0.006}])):
        record = {"variant": "", "episode_id": e, "status": STATUS_OK}
        stage.append({**record, "key": f"replay/{e}", "queries": {"wanda-2:4": queries}})
        dense_path = [[0.2 * t, float(t), 0.0, 0.3, 0.0] for t in range(9)]
        stage.append({**record, "key": f"floor/{e}", "result": {"trajectory": dense_path}})
    return folder


def test_report_has_fidelity_to_dense_beside_the_navigation_columns(tmp_path):
    from navsim.report.tables import PLOT_FIDELITY

    files = write_report([_fidelity_run(tmp_path / "run")])
    rows = _csv_rows(files.csv)
    variant, dense = rows["wanda-2:4"], rows["dense"]
    assert float(variant["agree"]) == pytest.approx(0.75) and variant["agree_n"] == "2"
    assert float(variant["kl_nats"]) == pytest.approx(0.003)
    assert float(variant["dtw_deviation_m"]) == pytest.approx(0.5)  # parallel paths 0.5 m apart
    assert float(variant["delta_dtw_deviation_m_vs_floor"]) == pytest.approx(0.5)
    assert float(dense["dtw_deviation_m"]) == 0.0 and float(dense["ndtw_to_dense"]) == 1.0
    assert dense["agree"] == "nan"  # dense is not replayed to itself
    header = next(line for line in files.markdown.read_text().splitlines() if line.startswith("| variant"))
    assert header.index("model MB") < header.index("agree %") < header.index("Δdev vs floor m")
    assert [
        line.split(" | ")[0] for line in files.markdown.read_text().splitlines() if line.startswith("| ")
    ][1:] == ["| dense", "| wanda-2:4"]
    assert (tmp_path / "run" / PLOT_FIDELITY) in files.plots and (
        tmp_path / "run" / PLOT_FIDELITY
    ).stat().st_size
