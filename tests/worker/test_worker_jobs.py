"""Real Celery workers run stage chains: success with every artifact, failures with a reason, cancel, skip."""

import json
import re
import struct
import time
from pathlib import Path

import trimesh
from fiveaxis_parts import sampled_cloud, xyz_bytes
from worker_harness import SLOW_SLICE, Harness, in_stage, stage_finished_counts, status_counts

from pentaslice import pipeline
from pentaslice.gcode_reader import read_gcode
from pentaslice.geometry.types import Mesh
from pentaslice.pipeline import slice_model
from pentaslice.stages.load import ModelSource
from pentaslice_contracts import Settings, apply_overrides, load_profile
from pentaslice_contracts.jobs import FIVE_AXIS_STAGES, PLANAR_STAGES, JobRecord, JobStatus


def nan_stl() -> bytes:
    """A binary STL of one triangle whose vertices are NaN."""
    nan = float("nan")
    triangle = struct.pack("<12fH", 0, 0, 1, nan, nan, nan, 1, 0, 0, 0, 1, 0, 0)
    return b"\0" * 80 + struct.pack("<I", 1) + triangle


def test_five_axis_point_cloud_job_runs_every_stage_and_matches_the_in_process_pipeline(
    harness: Harness, worker_process, models_dir: Path
) -> None:
    """A scan of y_shape.stl (100k noisy points, no normals) through the five-axis chain of stage tasks."""
    worker_process()
    loaded = trimesh.load(models_dir / "y_shape.stl")
    points, _ = sampled_cloud(Mesh(loaded.vertices, loaded.faces), 100_000, noise_mm=0.05, seed=1)
    data = xyz_bytes(points)
    settings = {"gcode.print_speed_mm_s": 40}
    job_id = harness.submit(data, "scan.xyz", settings=settings, printer="five-axis-ac", mode="five-axis")
    record = harness.wait_finished(job_id, timeout_s=240)
    assert record.status is JobStatus.SUCCEEDED, record.error
    assert set(record.stage_seconds) == set(FIVE_AXIS_STAGES)
    assert record.report is not None and len(record.report["components"]) == 3
    assert record.report["baseline"]["savings"]["material_vs_supports_ratio"] < 1.0
    gcode = harness.artifacts.get_bytes(record.artifacts["gcode"]).decode()
    expected = slice_model(
        [ModelSource("scan.xyz", data)],
        apply_overrides(Settings(), settings),
        load_profile("five-axis-ac"),
        mode="five-axis",
    )
    assert gcode == expected.gcode.text
    started = [e.stage for e in harness.events(job_id) if e.type == "stage" and e.message == "started"]
    assert started == list(FIVE_AXIS_STAGES)


def test_planar_job_runs_every_stage_and_matches_the_in_process_pipeline(
    harness: Harness, worker_process, models_dir: Path
) -> None:
    worker_process()
    overrides = {"slice.layer_height_mm": 0.25}
    job_id = harness.submit(models_dir / "pi_3mm.stl", settings=overrides)
    record = harness.wait_finished(job_id, timeout_s=60)
    assert record.status is JobStatus.SUCCEEDED, record.error
    assert record.progress == 1.0 and record.error is None and record.finished_at is not None
    outputs = {name for stage in pipeline.PLANAR_STAGES for name in stage.outputs}
    assert set(record.artifacts) == {*outputs, "report"}
    assert all(harness.artifacts.exists(key) for key in record.artifacts.values())
    assert set(record.stage_seconds) == set(PLANAR_STAGES)
    assert record.report is not None
    assert json.loads(harness.artifacts.get_bytes(record.artifacts["report"])) == record.report

    gcode = harness.artifacts.get_bytes(record.artifacts["gcode"]).decode()
    moves = read_gcode(gcode)
    assert moves.layer_count == record.report["layers"] > 10
    assert int(moves.extruding.sum()) > 1000
    source = ModelSource("pi_3mm.stl", (models_dir / "pi_3mm.stl").read_bytes())
    expected = slice_model([source], apply_overrides(Settings(), overrides), load_profile("generic-3axis"))
    assert gcode == expected.gcode.text
    assert record.report["layers"] == expected.report["layers"]
    assert record.report["print_time_s"] == expected.report["print_time_s"]

    events = harness.events(job_id)
    assert [e.status for e in events if e.type == "status"] == [JobStatus.RUNNING, JobStatus.SUCCEEDED]
    started = [e.stage for e in events if e.type == "stage" and e.message == "started"]
    assert started == list(PLANAR_STAGES)
    assert stage_finished_counts(events) == dict.fromkeys(PLANAR_STAGES, 1)
    progress = [e.progress for e in events]
    assert progress == sorted(progress) and progress[-1] == 1.0


def test_a_bad_file_fails_with_the_reason_and_the_worker_serves_the_next_job(
    harness: Harness, worker_process, models_dir: Path
) -> None:
    worker_process()
    bad = harness.submit(nan_stl(), name="nan.stl")
    unknown_printer = harness.submit(models_dir / "y_shape.stl", printer="no-such-printer")
    good = harness.submit(models_dir / "y_shape.stl")
    failed = harness.wait_finished(bad, timeout_s=60)
    assert failed.status is JobStatus.FAILED
    assert failed.error is not None
    assert (failed.error.kind, failed.error.stage) == ("mesh", "ingest")
    assert "NaN" in failed.error.reason or "finite" in failed.error.reason, failed.error.reason
    events = harness.events(bad)
    assert events[-1].status is JobStatus.FAILED and events[-1].message == failed.error.reason
    lost_source = JobRecord(id="lost", owner="tester", source_name="gone.stl", source_key="f" * 64)
    harness.jobs.create(lost_source)
    harness.send("ingest", "lost")
    settings_failure = harness.wait_finished(unknown_printer, timeout_s=30)
    assert settings_failure.error is not None and settings_failure.error.kind == "settings"
    assert "no-such-printer" in settings_failure.error.reason
    internal = harness.wait_finished("lost", timeout_s=30)
    assert internal.error is not None and internal.error.kind == "internal"
    assert "sources artifact needed by the ingest stage is missing" in internal.error.reason
    assert harness.wait_finished(good, timeout_s=60).status is JobStatus.SUCCEEDED


def test_cancel_mid_stage_stops_the_job_within_two_seconds(harness: Harness, worker_process, models_dir: Path) -> None:
    worker_process()
    job_id = harness.submit(models_dir / "3DBenchy.stl", settings=SLOW_SLICE)
    harness.wait_event(job_id, in_stage("slice"), timeout_s=60)
    requested = time.monotonic()
    harness.jobs.request_cancel(job_id)
    record = harness.wait_finished(job_id, timeout_s=10)
    elapsed = time.monotonic() - requested
    assert record.status is JobStatus.CANCELED
    assert elapsed < 2.0, f"canceled {elapsed:.2f} s after the request"
    assert record.stage == "slice"
    assert "layers" not in record.artifacts  # the canceled stage stored nothing
    # a canceled job's remaining stages are never queued: a new job runs right away
    assert harness.wait_finished(harness.submit(models_dir / "y_shape.stl"), timeout_s=60).status is JobStatus.SUCCEEDED
    assert status_counts(harness.events(job_id), JobStatus.CANCELED) == 1


def test_a_redelivered_task_whose_outputs_exist_is_skipped(harness: Harness, worker_process, models_dir: Path) -> None:
    worker = worker_process()
    job_id = harness.submit(models_dir / "y_shape.stl")
    done = harness.wait_finished(job_id, timeout_s=60)
    assert done.status is JobStatus.SUCCEEDED
    # the state a crash leaves after the slice stage stored its outputs, before it was acknowledged
    harness.jobs.update(job_id, status=JobStatus.RUNNING, stage="slice", finished_at=None, report=None)
    harness.send("slice", job_id)
    again = harness.wait_finished(job_id, timeout_s=30)
    assert again.status is JobStatus.SUCCEEDED
    assert again.artifacts == done.artifacts
    assert stage_finished_counts(harness.events(job_id)) == dict.fromkeys(PLANAR_STAGES, 1)  # nothing re-ran
    assert again.stage_seconds == done.stage_seconds
    log = worker.log()
    for stage in PLANAR_STAGES[PLANAR_STAGES.index("slice") :]:
        assert f"{stage} outputs already stored, stage skipped" in log
    # a task for a job that is over does nothing at all
    harness.send("ingest", job_id)
    harness.send("gcode", job_id)
    deadline = time.monotonic() + 10
    while worker.log().count("nothing to do") < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert worker.log().count("nothing to do") == 2
    assert harness.record(job_id).updated_at == again.updated_at


def test_a_stage_past_the_soft_time_limit_fails_with_the_limit_in_the_reason(
    harness: Harness, worker_process, models_dir: Path
) -> None:
    # the pool checks limits once a second: the dragon's slice stage (about 3 s) is sure to pass 1 s
    worker = worker_process(env={"PENTASLICE_SOFT_TIME_LIMIT_S": "1", "PENTASLICE_TIME_LIMIT_S": "20"})
    job_id = harness.submit(models_dir / "dragon_res2.stl", settings=SLOW_SLICE)
    record = harness.wait_finished(job_id, timeout_s=60)
    assert record.status is JobStatus.FAILED and record.error is not None
    assert record.error.kind == "resources"
    limit = r"the (ingest|orient|support|slice|path) stage took longer than 1 s"
    assert re.fullmatch(limit, record.error.reason), record.error
    assert worker.process.poll() is None
    assert harness.wait_finished(harness.submit(models_dir / "y_shape.stl"), timeout_s=60).status is JobStatus.SUCCEEDED
