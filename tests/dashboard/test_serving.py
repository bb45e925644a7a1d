"""The page and its files as the daemon serves them: offline, small, in the package."""

from __future__ import annotations

import json
import re
import tomllib
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from icocal.api.app import create_app
from icocal.api.dashboard import STATIC_DIR
from icocal.settings import load_settings
from tests.support.live_server import live_server

ROOT = Path(__file__).resolve().parents[2]
FIRST_LOAD_LIMIT = 300 * 1024  # bytes, the budget for a first load
_IMPORT = re.compile(r"""(?:from|import)\s*["']([^"']+)["']""")
_ATTRIBUTE = re.compile(r"""(?:href|src)="(/ui/[^"]+)\"""")
_IMPORT_MAP = re.compile(r'<script type="importmap">(.*?)</script>', re.S)


@pytest.fixture(scope="module")
def base_url() -> Iterator[str]:
    app = create_app(load_settings(), runtime_factory=lambda settings: [])
    with live_server(app) as url:
        yield url


def _first_load(client: httpx.Client) -> dict[str, int]:
    """Every file the page loads before it talks to the API, and its size on the wire."""
    page = client.get("/")
    sizes = {"/": len(page.content)}
    found = _IMPORT_MAP.search(page.text)
    assert found is not None
    import_map: dict[str, str] = json.loads(found.group(1))["imports"]
    todo = _ATTRIBUTE.findall(page.text)
    while todo:
        path = todo.pop()
        if path in sizes:
            continue
        response = client.get(path)
        assert response.status_code == 200, path
        sizes[path] = len(response.content)
        if path.endswith(".js"):
            for spec in _IMPORT.findall(response.text):
                target = import_map.get(spec) or str(Path(path).parent / spec).replace("/./", "/")
                todo.append(str(Path(target)))
    return sizes


def test_the_page_and_its_files_are_served_under_300_kb(base_url: str) -> None:
    with httpx.Client(base_url=base_url) as client:
        sizes = _first_load(client)
        net = client.get("/ui/net.json")
    assert "/ui/vendor/preact/preact.module.js" in sizes
    assert "/ui/js/session.js" in sizes
    total = sum(sizes.values()) + len(net.content)
    assert total < FIRST_LOAD_LIMIT, f"first load is {total} bytes"


def test_the_page_may_reach_no_other_host(base_url: str) -> None:
    response = httpx.get(base_url + "/")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/html")
    policy = response.headers["content-security-policy"]
    assert "default-src 'self'" in policy
    assert "connect-src 'self'" in policy
    assert "'unsafe-inline'" not in policy
    # No file refers to another host (no CDN, no web font).
    for path in STATIC_DIR.rglob("*"):
        if path.suffix in {".js", ".css", ".html"}:
            text = path.read_text(encoding="utf-8")
            assert not re.search(r"""(?:src|href|url\()\s*=?\s*["']?(?:https?:)?//""", text), path


def test_the_dashboard_is_not_part_of_the_api_document(base_url: str) -> None:
    paths = httpx.get(base_url + "/v1/openapi.json").json()["paths"]
    assert "/" not in paths
    assert not [p for p in paths if p.startswith("/ui")]


def test_a_missing_asset_is_a_404(base_url: str) -> None:
    assert httpx.get(base_url + "/ui/js/nothing.js").status_code == 404


def test_every_static_file_is_package_data() -> None:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    patterns = config["tool"]["setuptools"]["package-data"]["icocal"]
    package = ROOT / "service" / "icocal"
    files = {p for p in STATIC_DIR.rglob("*") if p.is_file()}
    assert files
    # setuptools expands the patterns with glob, relative to the package.
    covered = {p for pattern in patterns for p in package.glob(pattern) if p.is_file()}
    assert sorted(str(p.relative_to(package)) for p in files - covered) == []


def test_vendored_libraries_carry_their_licences() -> None:
    for library in ("preact", "htm"):
        folder = STATIC_DIR / "vendor" / library
        assert (folder / "LICENSE").read_text(encoding="utf-8").strip()


def test_the_coverage_map_shows_every_magnetometer_cell(base_url: str) -> None:
    body = httpx.get(base_url + "/ui/mag-cells.json", params={"cells": 192}).json()
    assert body["nside"] == 4
    assert len(body["cells"]) == body["width"] * body["height"]
    assert set(body["cells"]) == set(range(192))
    # The north pole's row (top) holds only the first ring's 4 cells, the south's the last 4.
    top = set(body["cells"][: body["width"]])
    bottom = set(body["cells"][-body["width"] :])
    assert top == {0, 1, 2, 3}
    assert bottom == {188, 189, 190, 191}


def test_a_cell_count_no_grid_has_is_refused_with_a_problem(base_url: str) -> None:
    response = httpx.get(base_url + "/ui/mag-cells.json", params={"cells": 100})
    assert response.status_code == 422
    assert "12 nside^2" in response.json()["detail"]
