"""The operator's dashboard: a page at `/`, its files under `/ui/`, served from the package.

Everything the page needs is in `static/` (vendored Preact and htm, see docs/dashboard.md),
so it works on a plant network with no internet; it talks to the daemon only through the
public /v1 API, with the bearer token the operator typed in. The one thing computed here
is the icosahedron's net (`net.json`), so the page and the segmenter agree on which face
borders which.
"""

from __future__ import annotations

import base64
import hashlib
import json
import re
from dataclasses import asdict
from functools import cache
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, FastAPI, Query
from fastapi.responses import HTMLResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles

from icocal.api.dashboard.net import icosahedron_net
from icocal.api.dashboard.sphere_map import nside_for, sphere_map
from icocal.api.problems import InvalidError

STATIC_DIR = Path(__file__).parent / "static"
ASSET_PREFIX = "/ui"
_INLINE_SCRIPT = re.compile(r"<script type=\"importmap\">(.*?)</script>", re.DOTALL)

router = APIRouter(include_in_schema=False)


@cache
def _page() -> tuple[str, str]:
    """index.html and its Content-Security-Policy (the import map is allowed by its hash)."""
    html = (STATIC_DIR / "index.html").read_text(encoding="utf-8")
    hashes = [
        "'sha256-" + base64.b64encode(hashlib.sha256(m.encode()).digest()).decode() + "'"
        for m in _INLINE_SCRIPT.findall(html)
    ]
    # 'self' only: the page can reach no other host, whatever a library tries.
    policy = (
        "default-src 'self'; "
        f"script-src 'self' {' '.join(hashes)}; "
        "style-src 'self'; img-src 'self' data: blob:; "
        "connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; form-action 'self'"
    )
    return html, policy


@router.get("/")
async def dashboard_page() -> HTMLResponse:
    html, policy = _page()
    return HTMLResponse(
        html, headers={"Content-Security-Policy": policy, "Cache-Control": "no-cache"}
    )


@router.get(f"{ASSET_PREFIX}/net.json")
async def dashboard_net() -> JSONResponse:
    return JSONResponse([asdict(t) for t in icosahedron_net()])


@cache
def _sphere_map_json(nside: int) -> bytes:
    return json.dumps(asdict(sphere_map(nside)), separators=(",", ":")).encode()


@router.get(f"{ASSET_PREFIX}/mag-cells.json")
async def dashboard_mag_cells(cells: Annotated[int, Query(ge=12, le=12 * 64 * 64)]) -> Response:
    """Which magnetometer cell each pixel of the page's coverage map shows."""
    nside = nside_for(cells)
    if nside is None:
        raise InvalidError(f"no equal-area grid has {cells} cells (it has 12 nside^2)")
    return Response(_sphere_map_json(nside), media_type="application/json")


def install_dashboard(app: FastAPI) -> None:
    """Serve the page at `/` and its files under /ui/ (the route above first, then the mount)."""
    app.include_router(router)
    app.mount(ASSET_PREFIX, StaticFiles(directory=STATIC_DIR), name="dashboard-assets")
