"""RxR text through the evaluation service: Hindi, Telugu and a 4,000-character instruction of a guide
file reach the navigator in the service's worker byte for byte, and the records carry their languages."""

from __future__ import annotations

import gzip
import json

import pytest

from tests.rxr_fixtures import HINDI, TELUGU, received, rxr_records
from tests.service_helpers import NO_MODELS, Service

pytestmark = pytest.mark.slow

LONG = ("ఎడమవైపు తిరిగి వరండా గుండా ముందుకు నడవండి " * 100)[:4000]  # Telugu, 4,000 characters


def test_hindi_telugu_and_a_long_instruction_reach_the_navigator_byte_for_byte(tmp_path):
    records = rxr_records(4)
    records[3]["instruction"].update(instruction_text=LONG, language="te-IN")
    root = tmp_path / "RxR_VLNCE_v0"
    guide = root / "val_unseen" / "val_unseen_guide.json.gz"
    guide.parent.mkdir(parents=True)
    # the body has no convention field: the file names its own, as the files navsim writes do
    doc = {"coordinate_convention": "habitat", "episodes": records}
    guide.write_bytes(gzip.compress(json.dumps(doc, ensure_ascii=False).encode("utf-8")))
    seen = tmp_path / "seen.txt"
    navigator = f"py:tests.rxr_fixtures:recorder?path={seen}"
    args = ("--dataset-root", str(root), "--plugin", navigator)
    service = Service(tmp_path / "runs", *NO_MODELS, *args).start()
    try:
        with service.client() as c:
            body = {"navigator": navigator, "dataset": str(guide), "languages": ["hi-IN", "te-IN"]}
            answer = c.post("/runs", json={**body, "max_steps": 5, "rerun": "off"})
            assert answer.status_code == 201, answer.text
            final = service.wait_for(answer.json()["id"], lambda r: r["state"] in ("done", "failed"))
            assert final["state"] == "done", final["error"]
            episodes = c.get(f"/runs/{final['id']}/episodes").json()["episodes"]
    finally:
        service.stop()
    assert sorted(received(seen)) == sorted([HINDI, TELUGU, LONG])
    assert sorted(e["language"] for e in episodes) == ["hi-IN", "te-IN", "te-IN"]
