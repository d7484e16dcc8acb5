"""pbdlab train bottle on demonstrations collected through the real rig: Table 4.2, the
report, the model folder, and the errors a user meets."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from services.trainer.bottle import load_bottle_model
from tests.conftest import TrainedMosaic, call_cli, last_line

PHASE_II = (2, 3, 4)
TABLE_4_2 = [
    {"b4c3_1"},
    {"b2c3_1", "b3c1_1", "b3c2_1", "b3c3_1", "b3c4_1"} | {f"b4c3_{k}" for k in PHASE_II},
    {f"b1c3_{k}" for k in (1, *PHASE_II)}
    | {f"{s}_{k}" for s in ("b2c3", "b3c1", "b3c2", "b3c3", "b3c4") for k in PHASE_II},
]


def _report(t: TrainedMosaic) -> dict:
    return json.loads((t.model / "report" / "report.json").read_text())


def test_clusters_have_the_membership_of_table_4_2(trained_mosaic: TrainedMosaic) -> None:
    report = _report(trained_mosaic)
    assert [set(c) for c in report["clusters"]] == TABLE_4_2
    # every trial of every cycle went with its repeats (the labels above hide the trials)
    assert report["split_labels"] == []
    assert [len(m) for m in report["members"]] == [3, 24, 57]
    assert "3 clusters" in trained_mosaic.train_stdout


def test_threshold_is_derived_from_same_setup_same_cycle_repeats(
        trained_mosaic: TrainedMosaic) -> None:
    report = _report(trained_mosaic)
    th = report["threshold_derivation"]
    assert report["threshold"] == pytest.approx(th["largest_within_group"] * 1.10)
    model = load_bottle_model(trained_mosaic.model)
    dist = np.asarray(_arrays(trained_mosaic)["dtw.distance"])
    labels = [str(x) for x in _arrays(trained_mosaic)["dtw.labels"]]
    same = [(i, j) for i in range(len(labels)) for j in range(i + 1, len(labels))
            if labels[i].split("/")[0] == labels[j].split("/")[0]]
    assert max(dist[i, j] for i, j in same) == pytest.approx(th["largest_within_group"])
    assert model.controller.names_ == ("cluster1", "cluster2", "cluster3")


def _arrays(t: TrainedMosaic) -> dict[str, np.ndarray]:
    with np.load(t.model / "arrays.npz", allow_pickle=False) as z:
        return dict(z)


def test_report_has_table_heatmap_and_bic_curves(trained_mosaic: TrainedMosaic) -> None:
    report_dir = trained_mosaic.model / "report"
    table = (report_dir / "table_4_2.md").read_text()
    assert "| b4 | I |  |  | (b4c3) Cluster 1 |  |" in table
    assert "| b1 | II |  |  | (b1c3) Cluster 3 |  |" in table
    for name in ("heatmap.png", "bic.png"):
        assert (report_dir / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    modules = _report(trained_mosaic)["modules"]
    for m in modules.values():
        sel = m["forward_selection"]
        assert m["forward_components"] == sel["bic_choice"]
        assert np.argmin(sel["bic"]) == sel["candidates"].index(sel["bic_choice"])
        assert sel["folds"] == 0 and "cv_best" not in sel  # trained with --no-cv


def test_the_report_keeps_the_cv_curves_when_cross_validated(
        trained_mosaic: TrainedMosaic) -> None:
    from learning.mosaic import fit_module
    from services.trainer.bottle import _selection_json
    from services.trainer.bottle_dataset import load_cycles

    data = load_cycles(trained_mosaic.aligned, setups=("b1c3", "b2c3"))
    cycles = [c.data for c in data.cycles if c.setup == "b1c3"][:6]  # six cycles: five folds
    with_cv = fit_module(cycles, name="b1", candidates=(1, 2, 3))
    bic_only = fit_module(cycles, name="b1", candidates=(1, 2, 3), cross_validate=False)
    sel = _selection_json(with_cv)["forward_selection"]
    assert sel["folds"] >= 3 and len(sel["cv_mean_loglik"]) == 3
    assert isinstance(sel["cv_agrees"], bool) and sel["cv_best"] in (1, 2, 3)
    # the same models either way: the CV is only reported
    assert bic_only.forward.n_components == with_cv.forward.n_components
    np.testing.assert_array_equal(bic_only.inverse.means_, with_cv.inverse.means_)


def test_manifest_names_every_recording_with_its_sha256(trained_mosaic: TrainedMosaic) -> None:
    import hashlib

    manifest = json.loads((trained_mosaic.model / "manifest.json").read_text())
    assert manifest["kind"] == "bottle" and manifest["version"] == 1
    assert len(manifest["trained_on"]) == 21
    first = manifest["trained_on"][0]
    data = (trained_mosaic.aligned / first["file"]).read_bytes()
    assert first["sha256"] == hashlib.sha256(data).hexdigest()


def _train(dataset: Path, out: Path) -> tuple[int, str]:
    """``pbdlab train bottle`` on a dataset it must refuse before fitting anything."""
    res = call_cli("train", "bottle", str(dataset), "--out", str(out), "--jobs", "1")
    return res.returncode, last_line(res.stderr)


def test_a_folder_without_aligned_files_is_refused(trained_mosaic: TrainedMosaic,
                                                   tmp_path: Path) -> None:
    code, line = _train(tmp_path, tmp_path / "m")
    assert code == 2 and "no *.aligned.mcap files" in line
    code, line = _train(trained_mosaic.raw, tmp_path / "m")
    assert code == 2 and "run pbdlab align on it first" in line


def test_segments_of_one_setup_only_are_refused(trained_mosaic: TrainedMosaic,
                                                tmp_path: Path) -> None:
    for f in trained_mosaic.aligned.glob("b3c2_t*.aligned.mcap"):
        shutil.copy(f, tmp_path)
    code, line = _train(tmp_path, tmp_path / "m")
    assert code == 2 and "segments of 1 setup(s) only (b3c2)" in line
    assert not (tmp_path / "m").exists()


def test_a_long_nan_gap_in_a_cycle_is_refused_naming_file_cycle_and_signal(
        trained_mosaic: TrainedMosaic, tmp_path: Path) -> None:
    from recorder.align import align
    from recorder.aligned_io import write_aligned
    from recorder.reading import read_recording

    for f in trained_mosaic.aligned.glob("b1c3_t*.aligned.mcap"):
        shutil.copy(f, tmp_path)
    rec = read_recording(trained_mosaic.raw / "b2c3_t1.raw.mcap")
    aligned = align(rec)
    seg = aligned.segments[1]
    hole = (aligned.t_s > seg.start_s + 0.3) & (aligned.t_s < seg.start_s + 0.8)
    aligned.derived["torque_nm"][hole] = np.nan
    write_aligned(tmp_path / "b2c3_t1.aligned.mcap", aligned, rig=rec.rig,
                  source_metadata=rec.metadata)
    code, line = _train(tmp_path, tmp_path / "m")
    assert code == 2
    assert "b2c3_t1.aligned.mcap cycle b2c3_2 torque: NaN gap of 0.5" in line


def test_a_short_dropout_at_a_cycle_edge_is_trimmed_and_an_inner_one_bridged(
        trained_mosaic: TrainedMosaic, tmp_path: Path) -> None:
    from recorder.align import align
    from recorder.aligned_io import write_aligned
    from recorder.reading import read_recording
    from services.trainer.bottle_dataset import load_cycles

    shutil.copy(trained_mosaic.aligned / "b1c3_t1.aligned.mcap", tmp_path)
    rec = read_recording(trained_mosaic.raw / "b2c3_t1.raw.mcap")
    aligned = align(rec)
    seg = aligned.segments[0]
    start = int(np.searchsorted(aligned.t_s, seg.start_s))
    intact = load_cycles(trained_mosaic.aligned, setups=("b1c3", "b2c3"))
    want = next(c for c in intact.cycles if c.session_id == "b2c3_t1" and c.cycle == 1)
    aligned.derived["cap_angle_rad"][start:start + 3] = np.nan  # 30 ms at the cycle's start
    aligned.derived["grip_force_n"][start + 50:start + 54] = np.nan  # 40 ms inside it
    write_aligned(tmp_path / "b2c3_t1.aligned.mcap", aligned, rig=rec.rig,
                  source_metadata=rec.metadata)
    got = next(c for c in load_cycles(tmp_path).cycles if c.label == "b2c3_1")
    assert len(got.data) == len(want.data) - 3 and got.start_s > want.start_s
    assert got.bridged_ticks == 4 and np.isfinite(got.data).all()
    assert got.data[0, 0] == 0.0  # s is the displacement from the first tick kept
