"""``pentaslice up``: the whole service on one machine, with no external services.

Redis (``PENTASLICE_REDIS_URL`` when set, else an :class:`EmbeddedRedis` of our own on a private
unix socket with AOF), the API (``python -m pentaslice_api``) and one Celery worker with one
process per core, all children of this launcher. Each child gets its own process group, so a
Ctrl-C in the terminal reaches only the launcher, which then stops them in order (worker warm
shutdown, API, Redis) and kills whatever a child left behind in its group. A worker that dies is
restarted with a backoff; after repeated crashes in a short window the launcher gives up.

Bad input (port in use, unusable data dir, bad option) prints one line and exits 2.
"""

from __future__ import annotations

import argparse
import errno
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from pentaslice_contracts.jobs import QUEUE

if TYPE_CHECKING:
    from pentaslice_store import EmbeddedRedis

EXIT_OK, EXIT_FAILED, EXIT_INPUT = 0, 1, 2
READY_TIMEOUT_S = 120.0
WORKER_STOP_TIMEOUT_S = 30.0
"""How long a warm shutdown may take (running stages finish) before the worker is killed."""
API_STOP_TIMEOUT_S = 10.0
CRASH_WINDOW_S = 60.0
MAX_CRASHES = 5
"""Give up when the worker died this many times within CRASH_WINDOW_S."""
POLL_S = 0.1


class LaunchError(Exception):
    """Why the stack cannot start or run; ``code`` is the exit code (2 for bad input)."""

    def __init__(self, reason: str, code: int = EXIT_FAILED) -> None:
        super().__init__(reason)
        self.reason, self.code = reason, code


def register(subparsers: Any) -> None:
    """Add the ``up`` subcommand to the ``pentaslice`` CLI (entry-point group ``pentaslice.commands``)."""
    p = subparsers.add_parser(
        "up", help="run Redis, the API and a worker on this machine",
        description="Run the whole service on this machine: Redis (PENTASLICE_REDIS_URL, else our own), "
        "the API and one worker with one process per core. Ctrl-C stops everything.")
    p.add_argument("--host", default="127.0.0.1", help="address the API listens on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="port the API listens on (default 8000)")
    p.add_argument("--data-dir", type=Path, default=None,
                   help="where jobs, artifacts, Redis data and logs live (default $XDG_DATA_HOME/pentaslice)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: one per core)")
    p.add_argument("--with-printer", action="store_true",
                   help="also run a virtual five-axis printer (pentaslice-sim) and its printer agent")
    p.set_defaults(handler=run)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m pentaslice_worker.up [options]``: the same as ``pentaslice up [options]``."""
    parser = argparse.ArgumentParser(prog="pentaslice")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["up", *(sys.argv[1:] if argv is None else argv)])
    handler: Callable[[argparse.Namespace], int] = args.handler
    return handler(args)


def run(args: argparse.Namespace) -> int:
    """The ``up`` handler: returns the exit code."""
    env = dict(os.environ)  # noqa: TID251 (the launcher is an edge: it reads and passes on the environment)
    stack = Stack()
    try:
        workers = args.workers if args.workers is not None else _cores()
        if workers < 1:
            raise LaunchError(f"--workers must be at least 1, got {workers}", EXIT_INPUT)
        data_dir = check_data_dir(args.data_dir or default_data_dir(env))
        check_port(args.host, args.port)
        stack.with_printer = bool(getattr(args, "with_printer", False))
        return stack.run(args.host, args.port, data_dir, workers, env)
    except LaunchError as exc:
        stack.stop()
        sys.stderr.write(f"pentaslice up: error: {exc.reason}\n")
        return exc.code


def default_data_dir(env: dict[str, str]) -> Path:
    """PENTASLICE_DATA_DIR, else $XDG_DATA_HOME/pentaslice, else ~/.local/share/pentaslice."""
    if env.get("PENTASLICE_DATA_DIR"):
        return Path(env["PENTASLICE_DATA_DIR"])
    base = env.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "pentaslice"


def check_data_dir(path: Path) -> Path:
    """Create the data directory if needed; refuse one that is a file or not writable."""
    path = path.expanduser().absolute()
    if path.exists() and not path.is_dir():
        raise LaunchError(f"--data-dir {path} is a file, not a directory", EXIT_INPUT)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LaunchError(f"cannot create --data-dir {path}: {exc.strerror}", EXIT_INPUT) from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise LaunchError(f"--data-dir {path} is not writable", EXIT_INPUT)
    return path


def check_port(host: str, port: int) -> None:
    """Refuse a port the API could not listen on, before anything is started."""
    if not 1 <= port <= 65535:
        raise LaunchError(f"--port must be between 1 and 65535, got {port}", EXIT_INPUT)
    try:
        family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
    except socket.gaierror:
        raise LaunchError(f"--host {host} is not a known address", EXIT_INPUT) from None
    with socket.socket(family, kind, proto) as probe:
        # The same option uvicorn sets: only a live listener, not a TIME_WAIT socket, blocks the port.
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(address)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise LaunchError(f"port {port} on {host} is already in use (choose another with --port)",
                                  EXIT_INPUT) from None
            if exc.errno == errno.EADDRNOTAVAIL:
                raise LaunchError(f"--host {host} is not an address of this machine", EXIT_INPUT) from None
            raise LaunchError(f"cannot listen on {host}:{port}: {exc.strerror}", EXIT_INPUT) from None


class Stack:
    """The children of one launcher and the order in which they start and stop."""

    def __init__(self) -> None:
        self.redis: EmbeddedRedis | None = None
        self.api: subprocess.Popen[bytes] | None = None
        self.worker: subprocess.Popen[bytes] | None = None
        self.printer: list[subprocess.Popen[bytes]] = []
        self.with_printer = False
        self.signals = 0
        self.crashes: deque[float] = deque()
        self.logs = Path()

    def run(self, host: str, port: int, data_dir: Path, workers: int, env: dict[str, str]) -> int:
        previous = {sig: signal.signal(sig, self._on_signal) for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
        try:
            child_env = self._start(host, port, data_dir, workers, env)
            if self.signals == 0:
                self._supervise(workers, child_env)
            return EXIT_OK
        finally:
            self.stop()
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        # Only a counter: writing to stdout from a handler can re-enter a write in progress.
        self.signals += 1

    def _start(self, host: str, port: int, data_dir: Path, workers: int, env: dict[str, str]) -> dict[str, str]:
        self.logs = data_dir / "logs"
        self.logs.mkdir(exist_ok=True)
        _say(f"data in {data_dir}, logs in {self.logs}")
        # Imported here, not at the top: every `pentaslice` command loads this module to register `up`.
        from pentaslice_store import TokenStore, connect, ensure_admin

        redis_url = self._start_redis(data_dir, env)
        client = connect(redis_url)
        try:
            token, created = ensure_admin(TokenStore(client), data_dir, env.get("PENTASLICE_ADMIN_TOKEN"))
        finally:
            client.close()
        # The API reads the same admin token from data_dir (or PENTASLICE_ADMIN_TOKEN, passed through).
        child_env = {**env, "PENTASLICE_REDIS_URL": redis_url, "PENTASLICE_DATA_DIR": str(data_dir),
                     "PYTHONUNBUFFERED": "1"}
        child_env.setdefault("PENTASLICE_ARTIFACTS", str(data_dir / "artifacts"))
        url = f"http://{_url_host(host)}:{port}"
        self.api = _spawn([sys.executable, "-P", "-m", "pentaslice_api", "--host", host, "--port", str(port)],
                          child_env, self.logs / "api.log")
        self.worker = _spawn(_worker_command(workers), child_env, self.logs / "worker.log")
        _say(f"API {url} (docs at {url}/docs)")
        if env.get("PENTASLICE_ADMIN_TOKEN"):
            _say("admin token: the one in PENTASLICE_ADMIN_TOKEN")
        elif created:
            _say(f"admin token: {token} (saved in {data_dir / 'admin_token'}; shown only this once)")
        else:
            _say(f"admin token: saved in {data_dir / 'admin_token'}")
        _say(f"worker: {workers} process{'es' if workers > 1 else ''}")
        self._wait_ready(_url_host(host, probe=True), port)
        if self.with_printer and self.signals == 0:
            self._start_printer(url, data_dir, token, child_env)
        if self.signals == 0:
            _say(f"ready at {url} (Ctrl-C stops everything)")
        return child_env

    def _start_printer(self, url: str, data_dir: Path, token: str, env: dict[str, str]) -> None:
        """A virtual five-axis printer on a pty, registered once (kept in data_dir), and its agent."""
        from pentaslice_worker.virtual_printer import (
            VIRTUAL_PRINTER,
            PrinterStartError,
            agent_command,
            ensure_printer,
            start_sim,
        )

        try:
            sim, pty_path = start_sim(self.logs / "sim-printer.log", env)
            self.printer.append(sim)
            printer_id, key = ensure_printer(url, token, data_dir / "virtual_printer.json")
        except (PrinterStartError, OSError, ValueError, KeyError) as exc:
            raise LaunchError(f"cannot start the virtual printer: {exc}") from None
        agent_env = {**env, "PENTASLICE_AGENT_KEY": key}
        self.printer.append(_spawn(agent_command(url, printer_id, pty_path, data_dir / "agent"), agent_env,
                                   self.logs / "agent.log"))
        _say(f"printer: {VIRTUAL_PRINTER} {printer_id} on {pty_path} (agent log {self.logs / 'agent.log'})")

    def _start_redis(self, data_dir: Path, env: dict[str, str]) -> str:
        from pentaslice_store import EmbeddedRedis, connect

        url = env.get("PENTASLICE_REDIS_URL")
        if url:
            client = connect(url, outage_s=0)  # no retries: a wrong URL is reported at once
            try:
                client.ping()
            except Exception as exc:  # any failure to reach it is the same one line for the user
                raise LaunchError(f"cannot reach Redis at PENTASLICE_REDIS_URL={url}: {exc}", EXIT_INPUT) from None
            finally:
                client.close()
            _say(f"Redis {url} (from PENTASLICE_REDIS_URL)")
            return url
        self.redis = EmbeddedRedis(data_dir / "redis")
        try:
            url = self.redis.start()
        except Exception as exc:  # no binary, socket path too long, ...: one line, not a traceback
            raise LaunchError(f"cannot start Redis: {exc}") from None
        _say(f"Redis {url} (our own, AOF in {data_dir / 'redis'})")
        return url

    def _wait_ready(self, host: str, port: int) -> None:
        """Until /readyz answers 200 (Redis and a worker reachable), a signal, or a child's death."""
        deadline = time.monotonic() + READY_TIMEOUT_S
        while self.signals == 0:
            self._check_api(starting=True)
            if self.worker is not None and self.worker.poll() is not None:
                raise LaunchError(f"the worker stopped during start-up ({_exit_text(self.worker.returncode)}); "
                                  f"see {self.logs / 'worker.log'}")
            if _ready(host, port):
                return
            if time.monotonic() > deadline:
                raise LaunchError(f"not ready after {READY_TIMEOUT_S:.0f} s; see the logs in {self.logs}")
            time.sleep(POLL_S * 2)

    def _check_api(self, starting: bool = False) -> None:
        """LaunchError when the API (or our Redis, which everything needs) has stopped."""
        if self.redis is not None and not self.redis.running:
            raise LaunchError(f"Redis stopped; see {self.redis.log_path}")
        if self.api is None or self.api.poll() is None:
            return
        log = self.logs / "api.log"
        if starting and "address already in use" in _tail(log).lower():
            raise LaunchError("the API's port is already in use (choose another with --port)", EXIT_INPUT)
        raise LaunchError(f"the API stopped ({_exit_text(self.api.returncode)}); see {log}")

    def _supervise(self, workers: int, env: dict[str, str]) -> None:
        """Until a signal: keep the API alive (or fail) and restart a worker that dies."""
        restart_at: float | None = None
        while self.signals == 0:
            time.sleep(POLL_S)
            self._check_api()
            now = time.monotonic()
            if restart_at is not None and now >= restart_at:
                self.worker = _spawn(_worker_command(workers), env, self.logs / "worker.log")
                _say(f"worker restarted (pid {self.worker.pid})")
                restart_at = None
            elif restart_at is None and self.worker is not None and self.worker.poll() is not None:
                restart_at = now + self._crashed(self.worker, now)

    def _crashed(self, worker: subprocess.Popen[bytes], now: float) -> float:
        """Record a worker death; the backoff before the restart, or LaunchError after too many."""
        _kill_group(worker.pid)
        self.crashes.append(now)
        while self.crashes and now - self.crashes[0] > CRASH_WINDOW_S:
            self.crashes.popleft()
        how = _exit_text(worker.returncode)
        if len(self.crashes) >= MAX_CRASHES:
            raise LaunchError(f"the worker died {len(self.crashes)} times within {CRASH_WINDOW_S:.0f} s "
                              f"(last: {how}); giving up, see {self.logs / 'worker.log'}")
        delay = min(0.5 * 2.0 ** (len(self.crashes) - 1), 8.0)
        _say(f"the worker stopped ({how}); restarting it in {delay:g} s")
        return delay

    def stop(self) -> None:
        """Worker (warm shutdown), then API, then Redis; each child's process group is emptied."""
        if self.worker is not None or self.api is not None or self.redis is not None:
            _say("stopping: the worker (running stages finish; Ctrl-C again to cut short), the API, Redis")
        for child in reversed(self.printer):
            self._terminate(child, API_STOP_TIMEOUT_S)
        self.printer = []
        if self.worker is not None:
            self._terminate(self.worker, WORKER_STOP_TIMEOUT_S)
            self.worker = None
        if self.api is not None:
            self._terminate(self.api, API_STOP_TIMEOUT_S)
            self.api = None
        if self.redis is not None:
            self.redis.stop()
            self.redis = None

    def _terminate(self, child: subprocess.Popen[bytes], timeout_s: float) -> None:
        if child.poll() is None:
            seen = self.signals
            child.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + timeout_s
            # A second Ctrl-C (a signal after this one began) cuts the graceful wait short.
            while child.poll() is None and time.monotonic() < deadline and self.signals == seen:
                time.sleep(POLL_S)
        _kill_group(child.pid)
        child.wait()


def _spawn(cmd: list[str], env: dict[str, str], log_path: Path) -> subprocess.Popen[bytes]:
    from pentaslice_store.embedded import die_with_parent

    with log_path.open("ab") as log:
        log.write(f"\n==== {time.strftime('%Y-%m-%d %H:%M:%S')} {' '.join(cmd)}\n".encode())
        log.flush()
        # cwd in our own folder and -P: a stray module in the user's directory (say a timeit.py)
        # must not shadow the standard library in the children
        return subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                cwd=log_path.parent, start_new_session=True, preexec_fn=die_with_parent())


def _worker_command(workers: int) -> list[str]:
    return [sys.executable, "-P", "-m", "celery", "-A", "pentaslice_worker.app", "worker", "-Q", QUEUE,
            "--concurrency", str(workers), "--loglevel", "INFO", "--hostname", f"up-{os.getpid()}@%h",
            "--without-mingle", "--without-gossip"]


def _kill_group(pgid: int, timeout_s: float = 5.0) -> None:
    """SIGKILL whatever is left in a child's process group and wait until it is gone."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, signal.SIGKILL)
        except ProcessLookupError:
            return
        except PermissionError:  # the group id was reused by someone else's processes
            return
        if not _group_alive(pgid):
            return
        time.sleep(POLL_S / 2)


def _group_alive(pgid: int) -> bool:
    """Whether the group has a member that is not a zombie (zombies of other parents cannot be reaped here)."""
    proc = Path("/proc")
    if not proc.is_dir():
        return True
    for entry in proc.iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[-1].split()
        if len(fields) > 2 and fields[0] != "Z" and int(fields[2]) == pgid:
            return True
    return False


def _ready(host: str, port: int) -> bool:
    try:
        with urllib.request.urlopen(f"http://{host}:{port}/readyz", timeout=2.0) as reply:
            return bool(reply.status == 200)
    except (urllib.error.URLError, OSError, ValueError):
        return False


def _url_host(host: str, probe: bool = False) -> str:
    """The host as written in a URL; with ``probe``, a wildcard address becomes loopback."""
    if probe and host in ("0.0.0.0", ""):
        host = "127.0.0.1"
    if probe and host == "::":
        host = "::1"
    return f"[{host}]" if ":" in host else host


def _exit_text(returncode: int | None) -> str:
    if returncode is not None and returncode < 0:
        return f"killed by {signal.Signals(-returncode).name}"
    return f"exit code {returncode}"


def _tail(path: Path, size: int = 4096) -> str:
    try:
        with path.open("rb") as f:
            f.seek(max(0, path.stat().st_size - size))
            return f.read().decode(errors="replace")
    except OSError:
        return ""


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _say(message: str) -> None:
    sys.stdout.write(f"pentaslice up: {message}\n")
    sys.stdout.flush()


if __name__ == "__main__":
    raise SystemExit(main())
