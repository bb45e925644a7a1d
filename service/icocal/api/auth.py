"""Bearer-token auth with scopes, and the loopback rule for running without tokens.

Scopes: ``operator`` (runs calibration sessions), ``reader`` (reads units,
exports, devices, sessions and their results), ``admin`` (everything, and what
only an administrator does: retire a calibration, rebind a serial to another
chip); docs/api.md tabulates every endpoint. With no token configured auth is
off, which is only safe on a loopback address: `check_bind_allowed` enforces that before
the server binds.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Awaitable, Callable
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from icocal.api.problems import ForbiddenError, UnauthorisedError
from icocal.api.tokens import ANONYMOUS, Principal, TokenVerifier
from icocal.errors import IcocalError
from icocal.settings import Scope, Settings

__all__ = [
    "BindRefusedError",
    "Principal",
    "TokenVerifier",
    "check_bind_allowed",
    "is_loopback",
    "require",
]

# auto_error=False: we answer with our own 401 problem (and its WWW-Authenticate).
_bearer = HTTPBearer(auto_error=False, description="A token from `icocal token new`")


class BindRefusedError(IcocalError, ValueError):
    """Refusing to serve an unauthenticated API on a non-loopback address."""


def is_loopback(host: str) -> bool:
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False  # a hostname: it may resolve anywhere, so treat it as public


def check_bind_allowed(host: str, settings: Settings) -> None:
    """Raise BindRefusedError if `host` is not loopback and no token is configured."""
    if settings.auth.enabled or is_loopback(host):
        return
    raise BindRefusedError(
        f"refusing to listen on {host!r} with no API token configured; bind 127.0.0.1 "
        "or add a token (icocal token new --name NAME --scope SCOPE) to [auth] tokens"
    )


def _verifier(request: Request) -> TokenVerifier:
    verifier = getattr(request.app.state, "token_verifier", None)
    if not isinstance(verifier, TokenVerifier):
        raise RuntimeError("app has no token verifier; build it with icocal.api.app.create_app")
    return verifier


def require(*scopes: Scope) -> Callable[..., Awaitable[Principal]]:
    """A dependency that admits a request holding any of `scopes` (admin holds all)."""
    if not scopes:
        raise ValueError("require() needs at least one scope")

    async def dependency(
        request: Request,
        credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    ) -> Principal:
        verifier = _verifier(request)
        if not verifier.enabled:
            return ANONYMOUS
        # An empty or whitespace-only token counts as missing, not as wrong.
        if credentials is None or not credentials.credentials.strip():
            raise UnauthorisedError("This endpoint needs an Authorization: Bearer token.")
        principal = verifier.verify(credentials.credentials.strip())
        if principal is None:
            raise UnauthorisedError("The bearer token is not valid.", invalid_token=True)
        if not any(principal.allows(scope) for scope in scopes):
            wanted = " or ".join(repr(s) for s in scopes)
            raise ForbiddenError(
                f"Token {principal.name!r} lacks the {wanted} scope.", required_scope=scopes[0]
            )
        return principal

    dependency.__name__ = f"require_{'_or_'.join(scopes)}"
    return dependency


OperatorDep = Annotated[Principal, Depends(require("operator"))]
ReaderDep = Annotated[Principal, Depends(require("reader"))]
# Sessions and their results are read by whoever runs them and by readers (dashboards).
SessionReaderDep = Annotated[Principal, Depends(require("operator", "reader"))]
# Any valid token (admin holds every scope): who is asking, not what for.
AnyScopeDep = Annotated[Principal, Depends(require("reader", "operator"))]
AdminDep = Annotated[Principal, Depends(require("admin"))]
