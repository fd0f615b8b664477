"""The agent's calls to the API (``AgentPaths``), what their failures mean, and the retry back-off.

Three kinds of failure, because the agent does three different things about them:
``AuthRejected`` (401/403: a wrong key, or another printer's key) stops the agent; ``ApiUnreachable``
(no connection, a timeout, 5xx, 429) is waited out with ``Backoff``; ``ApiRefused`` (any other 4xx)
will never succeed when repeated: the print is no longer ours, or we sent something the API cannot take.
"""

from __future__ import annotations

import hashlib
import logging
import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import httpx
from pydantic import BaseModel, ValidationError

from pentaslice_contracts.farm import (
    AgentHello,
    AgentPaths,
    Assignment,
    PrintOutcome,
    ReportBatch,
    ReportReply,
)

log = logging.getLogger("pentaslice_agent")

CHUNK_BYTES = 1 << 20


class ApiError(Exception):
    """A call to the API that did not succeed; ``status`` is the HTTP status when there was an answer."""

    def __init__(self, message: str, status: int | None = None) -> None:
        super().__init__(message)
        self.status = status


class AuthRejected(ApiError):
    """401/403: the agent key is wrong, revoked, or belongs to another printer. Retrying cannot help."""


class ApiUnreachable(ApiError):
    """No answer, or an answer saying "later" (5xx, 429): try again after a back-off."""


class ApiRefused(ApiError):
    """A 4xx other than 401/403: this request will fail the same way every time."""


class GcodeMismatch(Exception):
    """The downloaded G-code does not have the sha256 the assignment promised."""


@dataclass
class Backoff:
    """Capped exponential delays with "equal jitter": half the delay fixed, half random.

    The fixed half keeps a restarted API from being hammered; the random half keeps many agents
    that lost the API at the same moment from coming back in lockstep.
    """

    base_s: float = 0.5
    cap_s: float = 30.0
    rng: random.Random = field(default_factory=random.Random)
    failures: int = 0

    def next_delay_s(self) -> float:
        """The wait after one more failure."""
        ceiling = min(self.cap_s, self.base_s * 2.0 ** min(self.failures, 30))
        self.failures += 1
        return ceiling / 2.0 + self.rng.uniform(0.0, ceiling / 2.0)

    def reset(self) -> None:
        self.failures = 0


def _problem_detail(answer: httpx.Response) -> str:
    """The problem+json ``detail`` (or ``title``) of an error answer, else the start of its body."""
    try:
        body: Any = answer.json()
    except ValueError:
        return answer.text[:200] or answer.reason_phrase
    if isinstance(body, dict):
        return str(body.get("detail") or body.get("title") or body)[:500]
    return str(body)[:200]


def raise_for_answer(answer: httpx.Response, what: str) -> None:
    """Turn an unsuccessful answer into the error kind that tells the agent what to do."""
    if answer.is_success:
        return
    status = answer.status_code
    detail = _problem_detail(answer)
    if status in (401, 403):
        raise AuthRejected(f"{what}: the API refused the agent key ({status}): {detail}", status)
    if status >= 500 or status in (408, 429):
        raise ApiUnreachable(f"{what}: the API answered {status}: {detail}", status)
    raise ApiRefused(f"{what}: the API answered {status}: {detail}", status)


M = TypeVar("M", bound=BaseModel)


def _parse(model: type[M], answer: httpx.Response, what: str) -> M:
    try:
        return model.model_validate_json(answer.content)
    except ValidationError as error:
        # A proxy's error page or an API of another version: waiting may help, stopping would not.
        raise ApiUnreachable(f"{what}: unexpected answer ({answer.status_code}): {error.errors()[0]['msg']}") from None


class AgentClient:
    """One printer's calls to the API, bearer = its agent key. Thread-safe for one caller per method."""

    def __init__(
        self,
        api_url: str,
        agent_key: str,
        printer_id: str,
        *,
        timeout_s: float = 10.0,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self.printer_id = printer_id
        self.timeout_s = timeout_s
        self._http = httpx.Client(
            base_url=api_url.rstrip("/"),
            headers={"Authorization": f"Bearer {agent_key}"},
            timeout=httpx.Timeout(timeout_s),
            transport=transport,
        )

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> AgentClient:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def _request(
        self, method: str, path: str, what: str, body: BaseModel | None = None, **kwargs: Any
    ) -> httpx.Response:
        if body is not None:
            kwargs["content"] = body.model_dump_json()
            kwargs["headers"] = {"Content-Type": "application/json"}
        try:
            answer = self._http.request(method, path, **kwargs)
        except httpx.TransportError as error:
            raise ApiUnreachable(f"{what}: {type(error).__name__}: {error or 'no answer'}") from None
        raise_for_answer(answer, what)
        return answer

    def hello(self, hello: AgentHello) -> None:
        """Register the printer's capabilities and firmware (PUT, so repeating it is harmless)."""
        self._request("PUT", AgentPaths.hello(self.printer_id), "hello", hello)

    def next_assignment(self, wait_s: float) -> Assignment | None:
        """Long poll: the next print leased to this printer, or None when ``wait_s`` passed without one."""
        what = "assignment poll"
        answer = self._request(
            "GET",
            AgentPaths.assignment(self.printer_id),
            what,
            params={"wait": f"{wait_s:g}"},
            timeout=httpx.Timeout(self.timeout_s, read=wait_s + self.timeout_s),
        )
        if answer.status_code == 204:
            return None
        return _parse(Assignment, answer, what)

    def send_reports(self, print_id: str, batch: ReportBatch) -> ReportReply:
        what = f"reports of print {print_id}"
        path = AgentPaths.reports(self.printer_id, print_id)
        answer = self._request("POST", path, what, batch)
        return _parse(ReportReply, answer, what)

    def send_outcome(self, print_id: str, outcome: PrintOutcome) -> ReportReply:
        what = f"outcome of print {print_id}"
        path = AgentPaths.outcome(self.printer_id, print_id)
        answer = self._request("POST", path, what, outcome)
        return _parse(ReportReply, answer, what)

    def download(self, url_path: str, part: Path) -> None:
        """Append the rest of ``url_path`` to ``part``, asking only for what ``part`` lacks (HTTP Range).

        On a transport error what arrived stays in ``part`` (flushed), so the next call resumes there.
        """
        what = f"G-code download {url_path}"
        have = part.stat().st_size if part.exists() else 0
        headers = {"Range": f"bytes={have}-"} if have else {}
        try:
            with self._http.stream("GET", url_path, headers=headers) as answer:
                if answer.status_code == 416:
                    # The partial file is not a prefix of this G-code (longer than it): start over.
                    part.unlink(missing_ok=True)
                    raise ApiUnreachable(f"{what}: the partial file did not fit, starting over", 416)
                if not answer.is_success:
                    answer.read()
                    raise_for_answer(answer, what)
                resumed = answer.status_code == 206
                if resumed and _range_start(answer) != have:
                    answer.close()
                    part.unlink(missing_ok=True)
                    raise ApiUnreachable(f"{what}: the API resumed at another byte than asked, starting over")
                with part.open("ab" if resumed else "wb") as out:
                    for chunk in answer.iter_bytes():  # as it arrives: a cut keeps every byte received
                        out.write(chunk)
        except httpx.TransportError as error:
            raise ApiUnreachable(f"{what}: {type(error).__name__}: {error or 'connection lost'}") from None


def _range_start(answer: httpx.Response) -> int | None:
    """The first byte of a 206 answer, from ``Content-Range: bytes START-END/TOTAL``."""
    unit, _, spec = answer.headers.get("content-range", "").partition(" ")
    start = spec.split("-", 1)[0]
    return int(start) if unit == "bytes" and start.isdigit() else None


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as data:
        while chunk := data.read(CHUNK_BYTES):
            digest.update(chunk)
    return digest.hexdigest()


def fetch_gcode(client: AgentClient, assignment: Assignment, directory: Path) -> Path:
    """The assignment's G-code as a verified file in ``directory`` (named by its sha256).

    A partial file from an interrupted download is resumed. When the whole file does not match
    ``gcode_sha256`` it is discarded and downloaded once more from scratch; a second mismatch raises
    ``GcodeMismatch``. ``ApiUnreachable`` leaves the partial file for the next call to resume.
    """
    directory.mkdir(parents=True, exist_ok=True)
    final = directory / f"{assignment.gcode_sha256}.gcode"
    if final.exists() and file_sha256(final) == assignment.gcode_sha256:
        return final
    part = directory / f"{assignment.gcode_sha256}.gcode.part"
    for attempt in (1, 2):
        client.download(assignment.gcode_path, part)
        got = file_sha256(part)
        if got == assignment.gcode_sha256:
            part.replace(final)
            return final
        size = part.stat().st_size
        part.unlink()
        log.warning(
            "G-code of print %s: sha256 %s (%d bytes) instead of %s (%d bytes)%s",
            assignment.print_id, got[:12], size, assignment.gcode_sha256[:12], assignment.gcode_bytes,
            ", downloading it again" if attempt == 1 else "",
        )  # fmt: skip
    raise GcodeMismatch(
        f"the G-code of print {assignment.print_id} did not match its sha256 {assignment.gcode_sha256} twice"
    )
