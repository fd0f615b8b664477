"""The slicing service on loopback: job overhead, end-to-end time, status polling, big uploads.

Starts ``pentaslice up`` on a free port with a temporary data dir, measures, stops it. Every loop
is bounded in count and time. Not a test and not run by CI; see benchmarks/README.md.

    .venv/bin/python benchmarks/bench_service.py
    .venv/bin/python benchmarks/bench_service.py --jobs 10 --poll-seconds 5 --upload-mb 50
"""

from __future__ import annotations

import argparse
import asyncio
import json
import re
import shutil
import signal
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import psutil
from bench_common import DEFAULT_MODELS, PENTASLICE, VENV_PYTHON, machine_info, write_results

READY_TIMEOUT_S = 150.0
JOB_TIMEOUT_S = 120.0


def up_command() -> list[str]:
    """``pentaslice up`` once the CLI discovers it, else the launcher module itself (the same code)."""
    if subprocess.run([str(PENTASLICE), "up", "--help"], capture_output=True, timeout=60).returncode == 0:
        return [str(PENTASLICE), "up"]
    return [str(VENV_PYTHON), "-m", "pentaslice_worker.up"]


class Stack:
    """``pentaslice up`` as a subprocess: URL, admin token and the API's pid once ready."""

    def __init__(self, tmp: Path, workers: int | None) -> None:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = int(s.getsockname()[1])
        self.url = f"http://127.0.0.1:{self.port}"
        self.out = tmp / "up.out"
        cmd = [*up_command(), "--port", str(self.port), "--data-dir", str(tmp / "data")]
        if workers:
            cmd += ["--workers", str(workers)]
        with self.out.open("wb") as out:
            self.proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                         start_new_session=True)
        deadline = time.monotonic() + READY_TIMEOUT_S
        while "ready at" not in (text := self.out.read_text(errors="replace")):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise SystemExit(f"pentaslice up did not get ready:\n{text}")
            time.sleep(0.2)
        found = re.search(r"admin token: (\S+) \(saved", text)
        if not found:
            self.stop()
            raise SystemExit(f"no admin token in the output:\n{text}")
        self.token = found.group(1)
        self.api_pid = next(p.pid for p in psutil.Process(self.proc.pid).children()
                            if "pentaslice_api" in " ".join(p.cmdline()))

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=90)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def cube_stl(size_mm: float = 10.0) -> bytes:
    """A closed cube as binary STL: 12 triangles, the smallest real job."""
    corners = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], dtype=np.float32) * size_mm
    faces = [(0, 2, 1), (1, 2, 3), (4, 5, 6), (5, 7, 6), (0, 1, 4), (1, 5, 4),
             (2, 6, 3), (3, 6, 7), (0, 4, 2), (2, 4, 6), (1, 3, 5), (3, 7, 5)]
    body = b"".join(struct.pack("<3f", 0, 0, 0) + corners[list(f)].tobytes() + b"\0\0" for f in faces)
    return b"pentaslice cube".ljust(80, b" ") + struct.pack("<I", len(faces)) + body


def big_stl(path: Path, megabytes: int) -> int:
    """A binary STL of about ``megabytes`` MB (a finely gridded sheet); returns its size in bytes."""
    count = (megabytes * 1_000_000 - 84) // 50
    record = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    columns = 2000
    with path.open("wb") as f:
        f.write(b"pentaslice upload benchmark".ljust(80, b" ") + struct.pack("<I", count))
        for start in range(0, count, 1 << 20):
            index = np.arange(start, min(count, start + (1 << 20)))
            quad, upper = index // 2, index % 2
            x, y = (quad % columns).astype(np.float32) * 0.1, (quad // columns).astype(np.float32) * 0.1
            chunk = np.zeros(len(index), dtype=record)
            chunk["normal"][:, 2] = 1.0
            chunk["v"][:, 0, 0], chunk["v"][:, 0, 1] = x + 0.1 * upper, y + 0.1 * upper
            chunk["v"][:, 1, 0], chunk["v"][:, 1, 1] = x + 0.1, y
            chunk["v"][:, 2, 0], chunk["v"][:, 2, 1] = x, y + 0.1
            f.write(chunk.tobytes())
    return path.stat().st_size


def _when(value: str | None) -> float | None:
    return datetime.fromisoformat(value).timestamp() if value else None


def submit(client: httpx.Client, name: str, data: bytes) -> str:
    reply = client.post("/v1/jobs", files={"file": (name, data, "application/octet-stream")})
    if reply.status_code != 201:
        raise SystemExit(f"upload refused: {reply.status_code} {reply.text[:300]}")
    return str(reply.json()["id"])


def wait_finished(client: httpx.Client, job_id: str, poll_s: float = 0.02) -> dict[str, Any]:
    deadline = time.monotonic() + JOB_TIMEOUT_S
    while time.monotonic() < deadline:
        job: dict[str, Any] = client.get(f"/v1/jobs/{job_id}").json()
        if job["status"] in ("succeeded", "failed", "canceled"):
            return job
        time.sleep(poll_s)
    raise SystemExit(f"job {job_id} not finished after {JOB_TIMEOUT_S} s")


def job_overhead(client: httpx.Client, jobs: int) -> dict[str, Any]:
    """(a) created_at -> started_at of small jobs, one at a time so nothing waits in the queue."""
    server_ms, client_ms = [], []
    for _ in range(jobs):
        job_id = submit(client, "cube.stl", cube_stl())
        accepted = time.time()
        job = wait_finished(client, job_id)
        created, started = _when(job["created_at"]), _when(job.get("started_at"))
        if job["status"] != "succeeded" or created is None or started is None:
            raise SystemExit(f"overhead job did not succeed or has no started_at: {job}")
        server_ms.append((started - created) * 1000)
        client_ms.append((started - accepted) * 1000)
    return {"jobs": jobs, "p50_ms": statistics.median(server_ms), "max_ms": max(server_ms),
            "client_201_to_start_p50_ms": statistics.median(client_ms), "created_to_started_ms": server_ms,
            "last_job": job_id}


def planar_vs_cli(client: httpx.Client, model: Path, runs: int, tmp: Path) -> dict[str, Any]:
    """(b) upload -> succeeded seen by the client, against ``pentaslice slice`` of the same file (whole process)."""
    service, server, cli, cli_stages = [], [], [], []
    data = model.read_bytes()
    for _ in range(runs):
        start = time.perf_counter()
        job = wait_finished(client, submit(client, model.name, data), poll_s=0.01)
        service.append(time.perf_counter() - start)
        if job["status"] != "succeeded":
            raise SystemExit(f"planar job failed: {job}")
        server.append((_when(job["finished_at"]) or 0.0) - (_when(job["created_at"]) or 0.0))
        start = time.perf_counter()
        subprocess.run([str(PENTASLICE), "slice", str(model), "-o", str(tmp / "cli.gcode"), "--report",
                        str(tmp / "cli.json"), "-q"], check=True)
        cli.append(time.perf_counter() - start)
        cli_stages.append(sum(json.loads((tmp / "cli.json").read_text()).get("stage_seconds", {}).values()))
    return {"model": model.name, "runs": runs, "service_s": service, "server_created_to_finished_s": server,
            "cli_s": cli, "cli_stage_seconds_sum": cli_stages,
            "ratio": statistics.median(service) / statistics.median(cli),
            "ratio_to_cli_stages": statistics.median(service) / statistics.median(cli_stages),
            "service_stage_seconds": (job.get("report") or {}).get("stage_seconds")}


def polling(url: str, token: str, job_id: str, seconds: int, connections: int, tmp: Path) -> dict[str, Any]:
    """(c) GET /v1/jobs/{id} on one API process: wrk when installed, else an asyncio client process."""
    target = f"{url}/v1/jobs/{job_id}"
    wrk = shutil.which("wrk")
    if wrk:
        script = tmp / "auth.lua"
        script.write_text(f'wrk.headers["Authorization"] = "Bearer {token}"\n')
        done = subprocess.run([wrk, "-t1", f"-c{connections}", f"-d{seconds}s", "--latency", "-s", str(script),
                               target], capture_output=True, text=True, timeout=seconds + 60)
        return {"tool": "wrk", "connections": connections, **_parse_wrk(done.stdout), "raw": done.stdout}
    done = subprocess.run([sys.executable, __file__, "--poll-client", target, token, str(seconds), str(connections)],
                          capture_output=True, text=True, timeout=seconds + 60)
    return {"tool": "httpx-asyncio", "connections": connections, **json.loads(done.stdout)}


def _parse_wrk(out: str) -> dict[str, Any]:
    scale = {"us": 0.001, "ms": 1.0, "s": 1000.0}

    def latency(pct: str) -> float | None:
        found = re.search(rf"^\s+{pct}%\s+([\d.]+)(us|ms|s)\s*$", out, re.M)
        return float(found.group(1)) * scale[found.group(2)] if found else None

    rps = re.search(r"Requests/sec:\s+([\d.]+)", out)
    errors = re.search(r"Non-2xx or 3xx responses:\s+(\d+)", out)
    return {"requests_per_s": float(rps.group(1)) if rps else None, "p50_ms": latency("50"),
            "p99_ms": latency("99"), "non_2xx": int(errors.group(1)) if errors else 0}


def poll_client(target: str, token: str, seconds: float, connections: int) -> None:
    """The fallback load generator, run in its own process so it does not share the GIL with anything."""
    async def one(client: httpx.AsyncClient, until: float, latencies: list[float], errors: list[int]) -> None:
        while time.perf_counter() < until:
            start = time.perf_counter()
            reply = await client.get(target)
            latencies.append((time.perf_counter() - start) * 1000)
            if reply.status_code != 200:
                errors.append(reply.status_code)

    async def run() -> None:
        latencies: list[float] = []
        errors: list[int] = []
        limits = httpx.Limits(max_connections=connections)
        async with httpx.AsyncClient(headers={"Authorization": f"Bearer {token}"}, limits=limits) as client:
            start = time.perf_counter()
            await asyncio.gather(*(one(client, start + seconds, latencies, errors) for _ in range(connections)))
            elapsed = time.perf_counter() - start
        q = statistics.quantiles(latencies, n=100)
        print(json.dumps({"requests_per_s": len(latencies) / elapsed, "p50_ms": q[49], "p99_ms": q[98],
                          "non_2xx": len(errors)}))

    asyncio.run(run())


def upload(url: str, token: str, path: Path, api_pid: int) -> dict[str, Any]:
    """(d) one big multipart upload with curl (a separate, fast client) while sampling the API's RSS."""
    status = Path(f"/proc/{api_pid}/status")
    Path(f"/proc/{api_pid}/clear_refs").write_text("5")  # reset VmHWM, so it is the peak of this upload
    baseline = _rss_kb(status, "VmRSS")
    samples: list[int] = []
    stop = threading.Event()

    def sample() -> None:
        while not stop.is_set():
            samples.append(_rss_kb(status, "VmRSS"))
            time.sleep(0.005)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    start = time.perf_counter()
    done = subprocess.run(["curl", "-sS", "-o", "-", "-w", "\n%{http_code}", "-H", f"Authorization: Bearer {token}",
                           "-H", "Expect:", "-F", f"file=@{path};type=application/octet-stream", f"{url}/v1/jobs"],
                          capture_output=True, text=True, timeout=600)
    elapsed = time.perf_counter() - start
    stop.set()
    sampler.join()
    body, _, code = done.stdout.rpartition("\n")
    size = path.stat().st_size
    peak = max([_rss_kb(status, "VmHWM"), *samples])
    job_id = json.loads(body)["id"] if code == "201" else None
    if job_id:  # nothing to learn from slicing a 4-million-triangle sheet; free the worker
        httpx.post(f"{url}/v1/jobs/{job_id}/cancel", headers={"Authorization": f"Bearer {token}"}, timeout=30)
    return {"bytes": size, "http_status": int(code or 0), "seconds": elapsed, "mb_per_s": size / 1e6 / elapsed,
            "rss_baseline_mb": baseline / 1024, "rss_peak_mb": peak / 1024, "rss_growth_mb": (peak - baseline) / 1024,
            "job": job_id, "reply": body[:300] if code != "201" else None}


def _rss_kb(status: Path, field: str) -> int:
    found = re.search(rf"^{field}:\s+(\d+) kB", status.read_text(), re.M)
    return int(found.group(1)) if found else 0


def table(r: dict[str, Any]) -> str:
    a, b, c, d = r["overhead"], r["planar"], r["polling"], r["upload"]
    rows = [
        ("job overhead p50 (created -> first stage start)", "< 50 ms", f"{a['p50_ms']:.1f} ms", a["p50_ms"] < 50),
        (f"{b['model']} end to end / CLI", "<= 1.5x",
         f"{b['ratio']:.2f}x ({statistics.median(b['service_s']):.2f} s vs {statistics.median(b['cli_s']):.2f} s;"
         f" {b['ratio_to_cli_stages']:.2f}x the CLI's stages alone)",
         b["ratio"] <= 1.5),
        (f"status polling ({c['tool']}, {c['connections']} conns)", ">= 1500 req/s",
         f"{c['requests_per_s']:.0f} req/s", (c["requests_per_s"] or 0) >= 1500 and c["non_2xx"] == 0),
        ("status polling p99", "< 25 ms", f"{c['p99_ms']:.1f} ms", (c["p99_ms"] or 1e9) < 25),
        (f"upload {d['bytes'] / 1e6:.0f} MB throughput", ">= 200 MB/s", f"{d['mb_per_s']:.0f} MB/s",
         d["mb_per_s"] >= 200 and d["http_status"] == 201),
        ("API RSS growth during the upload", "< 100 MB", f"{d['rss_growth_mb']:.1f} MB", d["rss_growth_mb"] < 100),
    ]
    lines = ["| measure | target | measured | met |", "|---|---|---|---|"]
    lines += [f"| {name} | {target} | {measured} | {'yes' if ok else 'NO'} |" for name, target, measured, ok in rows]
    return "\n".join(lines)


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--poll-client":
        poll_client(sys.argv[2], sys.argv[3], float(sys.argv[4]), int(sys.argv[5]))
        return
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--jobs", type=int, default=30, help="small jobs for the overhead figure")
    parser.add_argument("--model", type=Path, default=DEFAULT_MODELS / "pi_3mm.stl", help="the end-to-end model")
    parser.add_argument("--runs", type=int, default=3, help="end-to-end runs (each against one CLI run)")
    parser.add_argument("--poll-seconds", type=int, default=10, help="status polling duration")
    parser.add_argument("--connections", type=int, default=16, help="concurrent polling connections")
    parser.add_argument("--upload-mb", type=int, default=200, help="size of the generated upload")
    parser.add_argument("--workers", type=int, default=None, help="worker processes (default: one per core)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="pentaslice-bench-service-") as name:
        tmp = Path(name)
        big = tmp / "big.stl"
        big_stl(big, args.upload_mb)
        stack = Stack(tmp, args.workers)
        try:
            with httpx.Client(base_url=stack.url, headers={"Authorization": f"Bearer {stack.token}"},
                              timeout=60) as client:
                results: dict[str, Any] = {"overhead": job_overhead(client, args.jobs)}
                results["planar"] = planar_vs_cli(client, args.model, args.runs, tmp)
            results["polling"] = polling(stack.url, stack.token, results["overhead"]["last_job"], args.poll_seconds,
                                         args.connections, tmp)
            results["upload"] = upload(stack.url, stack.token, big, stack.api_pid)
        finally:
            stack.stop()
    report = table(results)
    print(report)
    path = write_results("bench_service", {"machine": machine_info(), "args": vars(args), "table": report,
                                           **results})
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
