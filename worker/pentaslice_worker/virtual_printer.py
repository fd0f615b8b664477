"""The virtual printer of ``pentaslice up --with-printer``: a pentaslice-sim pty and its agent.

The launcher runs both as commands (it imports neither: the simulator and the agent are separate
distributions). The printer is added through the API once; its id and agent key are kept in the
data directory (mode 0600), because the API shows an agent key only when it makes it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

VIRTUAL_PRINTER = "virtual five-axis printer"
SIM_READY_TIMEOUT_S = 15.0


class PrinterStartError(RuntimeError):
    """The virtual printer or its registration could not be set up; the message says why."""


def _command(name: str) -> str:
    found = shutil.which(name) or str(Path(sys.executable).with_name(name))
    if not Path(found).exists():
        raise PrinterStartError(f"{name} is not installed (make install installs it)")
    return found


def start_sim(log_path: Path, env: dict[str, str]) -> tuple[subprocess.Popen[bytes], str]:
    """Start the simulator; (process, the pty path it printed first)."""
    with log_path.open("ab") as log:
        sim = subprocess.Popen([_command("pentaslice-sim"), "--axes", "5"], stdout=subprocess.PIPE, stderr=log,
                               stdin=subprocess.DEVNULL, env=env, start_new_session=True)
    assert sim.stdout is not None
    deadline = time.monotonic() + SIM_READY_TIMEOUT_S
    line = b""
    while not line.endswith(b"\n"):
        if sim.poll() is not None or time.monotonic() > deadline:
            sim.kill()
            raise PrinterStartError(f"pentaslice-sim did not start; see {log_path}")
        line += sim.stdout.readline()
    # The simulator says nothing more on stdout; closing our end keeps no pipe to fill.
    sim.stdout.close()
    return sim, line.decode().strip()


def ensure_printer(url: str, admin_token: str, saved: Path) -> tuple[str, str]:
    """The virtual printer's (id, agent key): the saved ones while the API still knows them, else new."""
    headers = {"Authorization": f"Bearer {admin_token}", "Content-Type": "application/json"}
    if saved.exists():
        known = json.loads(saved.read_text())
        try:
            with urllib.request.urlopen(urllib.request.Request(f"{url}/v1/printers/{known['id']}", headers=headers),
                                        timeout=10):
                return str(known["id"]), str(known["agent_key"])
        except urllib.error.HTTPError as exc:
            if exc.code != 404:
                raise PrinterStartError(f"the API answered {exc.code} for the saved virtual printer") from None
    body = json.dumps({"name": VIRTUAL_PRINTER, "tags": ["virtual"]}).encode()
    request = urllib.request.Request(f"{url}/v1/printers", data=body, headers=headers, method="POST")
    with urllib.request.urlopen(request, timeout=10) as answer:
        created = json.loads(answer.read())
    printer_id, key = str(created["printer"]["id"]), str(created["agent_key"])
    fd = os.open(saved, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as out:
        json.dump({"id": printer_id, "agent_key": key}, out)
    return printer_id, key


def agent_command(url: str, printer_id: str, pty_path: str, state_dir: Path) -> list[str]:
    """The agent for the simulator: the five-axis-ac profile's machine (0.3 mm nozzle, 200 mm cube)."""
    return [
        _command("pentaslice-agent"), "--api", url, "--printer-id", printer_id, "--port", pty_path,
        "--state-dir", str(state_dir), "--kinematics", "xyzac-trt", "--build-volume", "200,200,200",
        "--nozzle", "0.3", "--material", "PLA", "--profile", "five-axis-ac", "--tag", "virtual",
    ]
