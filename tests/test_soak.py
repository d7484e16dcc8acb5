"""The soak's two parts, short: ``bench/soak.py`` runs each for ten minutes and prints the
latency and memory figures against their targets; here only what must hold however slow the
machine is. Two rigs at five times real speed (ten times the rig's rate, session after
session) into one ``pbdlab record``: nothing lost by sequence number, the recorder's status
line, exit summary and status queryable count what the file holds. ``pbdlab serve`` with
eight control sessions at 100 Hz, grasp batches and a training job: no error answer."""

from __future__ import annotations

from pathlib import Path

from bench.soak import http_soak, recorder_soak


def test_two_rigs_at_ten_times_the_rate_lose_nothing_and_the_counts_are_the_files(
        tmp_path: Path) -> None:
    r = recorder_soak(5.0, speed=5.0, rigs=2, out=tmp_path / "soak.mcap")
    f = r["file"]
    assert r["errors"] == [] and r["recorder_rc"] == 0, (r["errors"], r["recorder_tail"])
    assert {p for p in f["counts"] if p.endswith("/ft/wrench")} == {
        "pbd/soak0/ft/wrench", "pbd/soak1/ft/wrench"}  # both rigs played
    assert f["lost"] == {} and f["extra"] == {} and f["unexpected_topics"] == []
    assert f["messages"] == f["published"] and f["complete"]
    assert r["counts_equal"] == {"status_line": True, "summary": True, "queryable": True}, (
        r["status_line"], r["summary_total"], f["messages"])
    assert f["stats_expected"] == r["published"]  # every STOP's counts, summed


def test_the_service_under_sessions_grasp_batches_and_a_training_job_answers_no_error(
        tmp_path: Path) -> None:
    h = http_soak(3.0, quiet_s=1.0, root=tmp_path,
                  job_params={"n_components": 2, "cross_validate": False, "jobs": 1})
    assert h["service_alive"]
    assert h["errors"] == 0, h["failures"]
    assert h["job_errors"] == [], h["job_errors"]
    s = h["statuses"]
    assert s["open 201"] == s["close 200"] == 4 * 8  # warm-up, quiet, loaded, quiet again
    assert s["step 200"] > 0 and s["plan 200"] > 0 and s["jobs 202"] >= 1
