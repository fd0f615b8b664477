"""How the API serves the frontend: the page with its security headers, the modules, only the two
folders of three.js the page imports, and a clear 503 when three.js is not installed."""

from __future__ import annotations

import base64
import hashlib
import re
from pathlib import Path

import pytest
from webkit import running_stack


def test_page_modules_and_three_are_served(redis_url: str, tmp_path: Path) -> None:
    with running_stack(redis_url, tmp_path, worker=False) as stack:
        page = stack.http.get(f"{stack.url}/")
        assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
        policy = page.headers["content-security-policy"]
        import_map = re.search(r'<script type="importmap">(.*?)</script>', page.text, re.DOTALL)
        assert import_map is not None
        digest = base64.b64encode(hashlib.sha256(import_map.group(1).encode()).digest()).decode()
        assert f"script-src 'self' 'sha256-{digest}'" in policy and "object-src 'none'" in policy
        assert stack.http.head(f"{stack.url}/").status_code == 200
        for path in ("/web/js/app.js", "/vendor/three/build/three.module.js",
                     "/vendor/three/examples/jsm/controls/OrbitControls.js"):  # fmt: skip
            answer = stack.http.get(f"{stack.url}{path}")
            assert answer.status_code == 200, path
            assert answer.headers["content-type"].startswith("text/javascript"), path
        for path in ("/vendor/three/package.json", "/vendor/three/src/Three.js", "/web/../routes_web.py"):
            answer = stack.http.get(f"{stack.url}{path}")
            assert answer.status_code == 404, path
            assert answer.headers["content-type"].startswith("application/problem+json"), path
        paths = stack.http.get(f"{stack.url}/openapi.json").json()["paths"]
        assert not [p for p in paths if p == "/" or p.startswith(("/web", "/vendor"))], "no page in the API description"


def test_missing_three_answers_a_problem_saying_what_to_do(redis_url: str, tmp_path: Path) -> None:
    empty = tmp_path / "node_modules"
    empty.mkdir()
    with running_stack(redis_url, tmp_path / "stack", worker=False, PENTASLICE_WEB_VENDOR=str(empty)) as stack:
        assert stack.http.get(f"{stack.url}/").status_code == 200, "the page itself still loads"
        answer = stack.http.get(f"{stack.url}/vendor/three/build/three.module.js")
        assert answer.status_code == 503
        problem = answer.json()
        assert problem["type"] == "urn:pentaslice:problem:web-vendor-missing"
        assert str(empty) in problem["detail"] and "npm ci --prefix api" in problem["detail"]
        assert "PENTASLICE_WEB_VENDOR" in problem["detail"]


@pytest.mark.parametrize("value", ["", "  "])
def test_vendor_default_is_next_to_the_package(value: str) -> None:
    from pentaslice_api.config import DEFAULT_WEB_VENDOR, ApiConfig

    config = ApiConfig.from_env({"PENTASLICE_REDIS_URL": "redis://x", "PENTASLICE_WEB_VENDOR": value})
    assert config.web_vendor_dir == DEFAULT_WEB_VENDOR
    assert (DEFAULT_WEB_VENDOR / "three" / "build" / "three.module.js").is_file(), "make install ran npm ci"
    other = ApiConfig.from_env({"PENTASLICE_REDIS_URL": "redis://x", "PENTASLICE_WEB_VENDOR": "~/vendor"})
    assert other.web_vendor_dir == Path("~/vendor").expanduser()
