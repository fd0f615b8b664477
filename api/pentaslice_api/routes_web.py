"""The browser frontend: ``/`` is the page, ``/web/`` its modules and styles, ``/vendor/three/`` three.js.

There is no build step: the page loads ES modules and maps the bare name ``three`` (an import map)
to the npm package that ``make install`` puts into ``ApiConfig.web_vendor_dir`` (``npm ci --prefix
api``). Only three's ``build/`` and ``examples/jsm/`` folders are served, nothing else of node_modules.
The page's Content-Security-Policy allows scripts from this origin and the import map by its hash,
so an injected script cannot read the bearer token the page keeps in sessionStorage.
"""

from __future__ import annotations

import base64
import hashlib
import logging
import re
from pathlib import Path

from fastapi import FastAPI, Request, Response
from starlette.staticfiles import StaticFiles

from pentaslice_api.config import ApiConfig
from pentaslice_api.problems import ProblemError

log = logging.getLogger("pentaslice_api")

WEB_DIR = Path(__file__).with_name("web")
THREE_FOLDERS = ("build", "examples/jsm")
"""The parts of the three package the page imports: the module build and the add-ons (OrbitControls)."""

_IMPORT_MAP = re.compile(rb'<script type="importmap">(.*?)</script>', re.DOTALL)


def content_security_policy(page: bytes) -> str:
    """The page's policy: same-origin everything, plus the inline import map allowed by its sha256."""
    found = _IMPORT_MAP.search(page)
    digest = base64.b64encode(hashlib.sha256(found.group(1)).digest()).decode() if found else ""
    scripts = "'self'" + (f" 'sha256-{digest}'" if found else "")
    return (
        f"default-src 'self'; script-src {scripts}; style-src 'self'; img-src 'self' data: blob:; "
        "connect-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'none'; form-action 'self'"
    )


def _missing_three(vendor: Path) -> ProblemError:
    return ProblemError(
        503,
        f"three.js is not installed in {vendor}: run `make install` (it runs `npm ci --prefix api`)"
        " or point PENTASLICE_WEB_VENDOR at a node_modules folder that holds three",
        kind="web-vendor-missing",
    )


def install_web(app: FastAPI, config: ApiConfig) -> None:
    """Serve the frontend on ``app``: ``/``, ``/web/...`` and ``/vendor/three/{build,examples/jsm}/...``."""
    if not (WEB_DIR / "index.html").is_file():
        # An install without the package's web files (a wheel built without them) still serves the API.
        log.warning("the web frontend's files are missing from %s: / answers 503", WEB_DIR)

        async def no_page() -> Response:
            raise ProblemError(
                503,
                f"the web frontend is not installed ({WEB_DIR} is missing); reinstall pentaslice-api",
                kind="web-missing",
            )

        app.add_api_route("/", no_page, methods=["GET", "HEAD"], include_in_schema=False)
        return
    page = (WEB_DIR / "index.html").read_bytes()
    headers = {
        "Content-Security-Policy": content_security_policy(page),
        "Cache-Control": "no-cache",
        "X-Content-Type-Options": "nosniff",
        "Referrer-Policy": "no-referrer",
    }

    async def index() -> Response:
        return Response(page, media_type="text/html; charset=utf-8", headers=headers)

    app.add_api_route("/", index, methods=["GET", "HEAD"], include_in_schema=False)
    app.mount("/web", StaticFiles(directory=WEB_DIR), name="web")

    three = config.web_vendor_dir / "three"
    if all((three / folder).is_dir() for folder in THREE_FOLDERS):
        for folder in THREE_FOLDERS:
            app.mount(f"/vendor/three/{folder}", StaticFiles(directory=three / folder), name=f"three-{folder}")
        return
    log.warning("three.js not found in %s: the web page's 3D preview will not load", config.web_vendor_dir)

    async def missing(path: str, request: Request) -> Response:
        raise _missing_three(config.web_vendor_dir)

    app.add_api_route("/vendor/three/{path:path}", missing, methods=["GET"], include_in_schema=False)
