"""One API process holding 1,000 long-polling printer agents: memory, CPU, and how fast work reaches them.

Starts ``pentaslice up`` (one API process, one worker), adds N printers, and runs N agents' HTTP
loops (register, then long-poll for assignments) from one asyncio client process. While every poll
is held it samples the API's open connections, RSS and CPU; then it queues prints for chosen
printers and measures the time from ``POST /v1/prints`` to that printer's poll returning the
assignment. Not a test and not run by CI.

    .venv/bin/python benchmarks/bench_farm_poll.py              # 1,000 agents
    .venv/bin/python benchmarks/bench_farm_poll.py --agents 200 --hold-seconds 20
"""

from __future__ import annotations

import argparse
import asyncio
import random
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import psutil
from bench_common import machine_info, write_results
from bench_service import Stack, cube_stl

from pentaslice_contracts.farm import AgentPaths

POLL_WAIT_S = 25.0


class Agents:
    """N agents' HTTP loops: each registers, then long-polls; an assignment is answered with 'done'."""

    def __init__(self, url: str, printers: list[tuple[str, str]], admin: dict[str, str]) -> None:
        self.admin = admin
        limits = httpx.Limits(max_connections=len(printers) + 50, max_keepalive_connections=len(printers) + 50)
        self.client = httpx.AsyncClient(base_url=url, limits=limits, timeout=httpx.Timeout(POLL_WAIT_S + 30))
        self.printers = printers
        self.polls = 0
        self.registered = 0
        self.errors: list[str] = []
        self.arrived: dict[str, float] = {}
        self.stop = asyncio.Event()

    async def run(self) -> None:
        await asyncio.gather(*(self._agent(pid, key) for pid, key in self.printers))

    async def _agent(self, printer_id: str, key: str) -> None:
        headers = {"Authorization": f"Bearer {key}"}
        caps = {"kinematics": "xyz", "build_volume_mm": [250, 250, 250], "nozzle_diameter_mm": 0.4, "material": "PLA"}
        answer = await self.client.put(AgentPaths.hello(printer_id), json={"capabilities": caps}, headers=headers)
        if answer.status_code != 200:
            self.errors.append(f"hello {answer.status_code}")
            return
        self.registered += 1
        while not self.stop.is_set():
            try:
                answer = await self.client.get(
                    AgentPaths.assignment(printer_id), params={"wait": POLL_WAIT_S}, headers=headers
                )
            except httpx.HTTPError as exc:
                if self.stop.is_set():
                    return
                self.errors.append(type(exc).__name__)
                await asyncio.sleep(1.0)
                continue
            self.polls += 1
            if answer.status_code == 200:
                assignment = answer.json()
                self.arrived[assignment["print_id"]] = time.perf_counter()
                await self._finish(printer_id, headers, assignment)
            elif answer.status_code != 204:
                self.errors.append(f"poll {answer.status_code}")
                await asyncio.sleep(1.0)

    async def _finish(self, printer_id: str, headers: dict[str, str], assignment: dict[str, Any]) -> None:
        path = AgentPaths.outcome(printer_id, assignment["print_id"])
        body = {"lease_id": assignment["lease_id"], "seq": 1, "state": "done"}
        await self.client.post(path, json=body, headers=headers)
        await self.client.post(f"/v1/printers/{printer_id}/clear", headers=self.admin)


def api_sample(pid: int, seconds: float) -> dict[str, float]:
    proc = psutil.Process(pid)
    proc.cpu_percent(None)
    time.sleep(seconds)
    cpu = proc.cpu_percent(None)
    conns = [c for c in proc.net_connections(kind="tcp") if c.status == psutil.CONN_ESTABLISHED]
    return {"cpu_percent": cpu, "rss_mb": proc.memory_info().rss / 1e6, "connections": float(len(conns))}


async def bench(args: argparse.Namespace, stack: Stack) -> dict[str, Any]:
    admin = {"Authorization": f"Bearer {stack.token}"}
    async with httpx.AsyncClient(base_url=stack.url, timeout=60) as client:
        started = time.perf_counter()
        printers: list[tuple[str, str]] = []
        for i in range(args.agents):
            answer = await client.post("/v1/printers", json={"name": f"p{i:04d}"}, headers=admin)
            answer.raise_for_status()
            created = answer.json()
            printers.append((created["printer"]["id"], created["agent_key"]))
        create_s = time.perf_counter() - started
        rss_idle = psutil.Process(stack.api_pid).memory_info().rss / 1e6
        upload = await client.post("/v1/jobs", headers=admin, files={"file": ("box.stl", cube_stl())})
        upload.raise_for_status()
        job_id = upload.json()["id"]
        while (await client.get(f"/v1/jobs/{job_id}", headers=admin)).json()["status"] not in ("succeeded", "failed"):
            await asyncio.sleep(0.2)

        agents = Agents(stack.url, printers, admin)
        runner = asyncio.create_task(agents.run())
        await asyncio.sleep(min(10.0, 2.0 + args.agents / 200))  # every agent registered and polling
        held = await asyncio.to_thread(api_sample, stack.api_pid, args.hold_seconds)

        latencies: list[float] = []
        for target in random.Random(1).sample(printers, args.prints):
            sent = time.perf_counter()
            answer = await client.post("/v1/prints", json={"job_id": job_id, "printer_id": target[0]}, headers=admin)
            answer.raise_for_status()
            print_id = answer.json()["id"]
            while print_id not in agents.arrived and time.perf_counter() - sent < 30:
                await asyncio.sleep(0.005)
            if print_id in agents.arrived:
                latencies.append(agents.arrived[print_id] - sent)
            await asyncio.sleep(0.2)
        agents.stop.set()
        polls = agents.polls
        runner.cancel()
        await agents.client.aclose()
    return {
        "agents": args.agents,
        "printers_created_per_s": round(args.agents / create_s, 1),
        "api_connections_held": int(held["connections"]),
        "api_rss_mb_before_agents": round(rss_idle, 1),
        "api_rss_mb_holding": round(held["rss_mb"], 1),
        "api_cpu_percent_holding": round(held["cpu_percent"], 1),
        "agents_registered": agents.registered,
        "polls_answered": polls,
        "errors": len(agents.errors),
        "error_kinds": sorted(set(agents.errors))[:5],
        "assignment_latency_ms_median": round(1000 * statistics.median(latencies), 1) if latencies else None,
        "assignment_latency_ms_max": round(1000 * max(latencies), 1) if latencies else None,
        "assignments_delivered": f"{len(latencies)}/{args.prints}",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=1000)
    parser.add_argument("--hold-seconds", type=float, default=10.0)
    parser.add_argument("--prints", type=int, default=20)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="pentaslice-bench-farm-") as tmp:
        stack = Stack(Path(tmp), workers=1)
        try:
            result = asyncio.run(bench(args, stack))
            if result["errors"]:
                api_log = "\n".join(p.read_text(errors="replace") for p in (Path(tmp) / "data" / "logs").glob("api*"))
                print("API log tail:\n" + "\n".join(api_log.splitlines()[-40:]))
        finally:
            stack.stop()
    width = max(len(k) for k in result)
    for name, value in result.items():
        print(f"{name:<{width}}  {value}")
    write_results("farm_poll", {"machine": machine_info(), "result": result})


if __name__ == "__main__":
    main()
