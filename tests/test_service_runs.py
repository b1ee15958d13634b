"""Runs through the service end to end, on a real loopback server with the oracle on the walking robot:
submit and finish, cancel mid-run, and a service killed mid-run that resumes without losing or repeating
an episode."""

from __future__ import annotations

import json

import pytest

from tests.service_helpers import NO_MODELS, Service

pytestmark = pytest.mark.slow


def _records(runs_dir, run_id) -> list[dict]:
    lines = (runs_dir / run_id / "episodes.jsonl").read_bytes().split(b"\n")
    assert lines[-1] == b"", "episodes.jsonl must end with a complete line"
    return [json.loads(line) for line in lines[:-1]]


def test_submit_poll_and_read_the_report(tmp_path):
    service = Service(tmp_path, *NO_MODELS).start()
    try:
        with service.client() as c:
            run_id = c.post("/runs", json={"navigator": "oracle", "episodes": 2, "rerun": "save"}).json()[
                "id"
            ]
            final = service.wait_for(run_id, lambda r: r["state"] in ("done", "failed"))
            assert final["state"] == "done", final["error"]
            assert final["planned"] == 2 and final["recorded"] == 2
            page = c.get(f"/runs/{run_id}/episodes", params={"limit": 1}).json()
            assert page["total"] == 2 and len(page["episodes"]) == 1
            assert "| dense" in c.get(f"/runs/{run_id}/report").text
            written = (tmp_path / run_id / "report.md").stat().st_mtime_ns
            assert c.get(f"/runs/{run_id}/report", params={"format": "csv"}).status_code == 200
            assert (tmp_path / run_id / "report.md").stat().st_mtime_ns == written, "the job's own report"
            assert c.get(f"/runs/{run_id}/report", params={"format": "json"}).json()["episodes"] == 2
            files = c.get(f"/runs/{run_id}/files").json()
            assert "report.md" in files and sum(f.endswith(".rrd") for f in files) == 2
            assert c.get(f"/runs/{run_id}/files/report.md").status_code == 200
    finally:
        service.stop()


def test_cancel_finishes_the_episode_in_flight_and_writes_nothing_half(tmp_path):
    service = Service(tmp_path, *NO_MODELS).start()
    try:
        with service.client() as c:
            run_id = c.post("/runs", json={"navigator": "oracle", "episodes": 40, "rerun": "off"}).json()[
                "id"
            ]
            service.wait_for(run_id, lambda r: r["recorded"] >= 1)
            assert "| dense" in c.get(f"/runs/{run_id}/report").text  # while it runs
            assert c.post(f"/runs/{run_id}/cancel").json()["state"] in ("cancelling", "cancelled")
            final = service.wait_for(run_id, lambda r: r["state"] not in ("running", "cancelling"))
            assert final["state"] == "cancelled"
            kept = tmp_path / ".reports" / run_id / "report.md"
            assert c.get(f"/runs/{run_id}/report").status_code == 200
            written = kept.stat().st_mtime_ns
            assert c.get(f"/runs/{run_id}/report").status_code == 200
            assert kept.stat().st_mtime_ns == written, "no new episode, no new report"
            assert not (tmp_path / run_id / "report.md").exists(), "the API never writes in the run folder"
        records = _records(tmp_path, run_id)
        assert 1 <= len(records) < 40
        assert len({r["key"] for r in records}) == len(records)
    finally:
        service.stop()


def test_a_killed_service_resumes_its_runs_without_losing_or_repeating_episodes(tmp_path):
    service = Service(tmp_path, *NO_MODELS).start()
    with service.client() as c:
        run_id = c.post("/runs", json={"navigator": "oracle", "episodes": 4, "rerun": "off"}).json()["id"]
    service.wait_for(run_id, lambda r: r["recorded"] >= 1)
    service.kill()
    before = {r["key"]: r for r in _records(tmp_path, run_id)}
    restarted = Service(tmp_path, *NO_MODELS).start()
    try:
        final = restarted.wait_for(run_id, lambda r: r["state"] in ("done", "failed"))
        assert final["state"] == "done", final["error"]
        records = _records(tmp_path, run_id)
        assert sorted(r["key"] for r in records) == sorted({r["key"] for r in records})
        assert len(records) == 4
        assert final["done"] == final["total"] == final["planned"] == final["recorded"] == 4
        after = {r["key"]: r for r in records}
        assert all(after[k] == v for k, v in before.items())
    finally:
        restarted.stop()


def test_a_job_whose_every_episode_failed_ends_failed_with_the_first_error(tmp_path):
    flag = tmp_path / "broken"
    flag.touch()
    spec = f"py:tests.plugin_navigator:broken_while_flagged?flag={flag}"
    service = Service(tmp_path / "runs", *NO_MODELS, "--plugin", spec).start()
    try:
        with service.client() as c:
            body = {"navigator": spec, "episodes": 2, "rerun": "off"}
            run_id = c.post("/runs", json=body).json()["id"]
        final = service.wait_for(run_id, lambda r: r["state"] in ("done", "failed"))
        assert final["state"] == "failed"
        error = final["error"]
        assert "every episode failed (2); first: dense/" in error and "NavigatorError" in error
        assert "\n" not in error
    finally:
        service.stop()


def test_more_episodes_than_the_split_has_are_clamped_and_the_status_says_so(tmp_path):
    service = Service(tmp_path, *NO_MODELS).start()
    try:
        with service.client() as c:
            body = {"navigator": "forward", "episodes": 5000, "rerun": "off"}
            run_id = c.post("/runs", json=body).json()["id"]
            running = service.wait_for(run_id, lambda r: r["planned"] is not None)
            c.delete(f"/runs/{run_id}")
        available = running["planned"]
        assert 0 < available < 5000 and running["total"] == available
        assert running["note"] == f"episodes: 5000 asked, the split has {available}: running all of them"
    finally:
        service.stop()
