"""Test report routes and the standard-result rule, on a real server and a real run."""

from __future__ import annotations

import io
import json
import time

import pytest
from pypdf import PdfReader

from tests.conftest import SHORT_ISO_RUN, Server
from tests.test_results_api import SCAR, run_to_end


def pdf_text(data: bytes) -> str:
    return "\n".join(p.extract_text() or "" for p in PdfReader(io.BytesIO(data)).pages)


def test_short_iso_run_is_not_a_standard_result_and_its_report_says_so(server: Server) -> None:
    spec = {
        **SHORT_ISO_RUN,
        "sample_label": "S-4711",
        "specimen_ball": "B-22",
        "specimen_disc": "D-9",
    }
    info = run_to_end(server, spec)
    run_id = info["run_id"]
    with server.op() as c:
        res = c.post(f"/api/runs/{run_id}/result", json=SCAR).json()
        assert res["standard_result"] is False and res["verdicts"] == []
        assert "did not conform" in res["reason"] or "incomplete" in res["reason"]
        assert res["entered_by"].startswith("operator")
        # a correction keeps the old value and who changed it
        again = c.post(f"/api/runs/{run_id}/result", json={**SCAR, "scar_x_um": 450}).json()
        assert again["mwsd_um"] == pytest.approx(430.0)
        assert [h["mwsd_um"] for h in again["history"]] == [pytest.approx(420.0)]
        assert again["history"][0]["replaced_by"] == again["entered_by"]
        stored = c.get(f"/api/runs/{run_id}").json()["result"]
        assert stored["standard_result"] is False and stored["history"]

        t0 = time.perf_counter()
        r = c.get(f"/api/runs/{run_id}/report.pdf")
        pdf_s = time.perf_counter() - t0
        assert r.status_code == 200 and r.headers["content-type"] == "application/pdf"
        text = pdf_text(r.content)
        for needle in (run_id, "S-4711", "B-22", "D-9", "operator", "430.0", "ISO 12156-1"):
            assert needle in text, needle
        assert "not a standard result" in text.lower()
        assert "passes EN 590" not in text and "fails EN 590" not in text
        page = c.get(f"/api/runs/{run_id}/report")
        assert page.status_code == 200 and "text/html" in page.headers["content-type"]
        assert run_id in page.text and "@page" in page.text
        assert "not a standard result" in page.text.lower()
        # the raw file's SHA-256, written at run end beside the raw file
        detail = c.get(f"/api/runs/{run_id}").json()
        sidecar = server.data_dir / (detail["raw_path"] + ".sha256")
        digest = sidecar.read_text().split()[0]
        assert len(digest) == 64 and digest in text.replace("\n", "")
        assert c.get("/api/runs/nope/report.pdf").status_code == 404
    with server.client(server.viewer) as v:
        assert v.get(f"/api/runs/{run_id}/report.pdf").status_code == 200
    with server.client() as anon:
        assert anon.get(f"/api/runs/{run_id}/report.pdf").status_code == 401
    print(f"report_pdf_s={pdf_s:.3f}", json.dumps(len(r.content)))


def test_custom_run_result_has_no_verdicts(server: Server) -> None:
    plain = run_to_end(server, {"frequency_hz": 30, "amplitude_um": 200, "duration_s": 1})
    with server.op() as c:
        res = c.post(f"/api/runs/{plain['run_id']}/result", json=SCAR).json()
    assert res["standard_result"] is False and res["verdicts"] == []
    assert "no method" in res["reason"]
