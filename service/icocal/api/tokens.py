"""Bearer tokens: generation, hashing and constant-time lookup (no FastAPI here).

A token is ``icocal_`` followed by 32 random bytes in URL-safe base64 (256 bits).
Only its SHA-256 is stored. A fast hash is enough because the secret is not a
password: with 2**256 equally likely tokens an attacker holding the hash cannot
search the space however fast each guess is, so a slow KDF (bcrypt, argon2)
would only cost CPU on every request without adding safety.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from collections.abc import Iterable
from dataclasses import dataclass

from icocal.settings import Scope, TokenEntry

TOKEN_PREFIX = "icocal_"
TOKEN_BYTES = 32  # 256 bits of entropy
ALL_SCOPES: tuple[Scope, ...] = ("operator", "reader", "admin")


def generate_token() -> str:
    return TOKEN_PREFIX + secrets.token_urlsafe(TOKEN_BYTES)


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


@dataclass(frozen=True, slots=True)
class Principal:
    """Who made a request: the token's name and its scopes."""

    name: str
    scopes: frozenset[Scope]

    def allows(self, scope: Scope) -> bool:
        return "admin" in self.scopes or scope in self.scopes


ANONYMOUS = Principal(name="anonymous", scopes=frozenset({"admin"}))


class TokenVerifier:
    """Finds the configured token matching a presented one in time independent of which."""

    def __init__(self, entries: Iterable[TokenEntry]) -> None:
        self._entries = [
            (bytes.fromhex(e.sha256), Principal(e.name, frozenset(e.scopes))) for e in entries
        ]

    @property
    def enabled(self) -> bool:
        return bool(self._entries)

    def verify(self, token: str) -> Principal | None:
        presented = hashlib.sha256(token.encode("utf-8")).digest()
        found: Principal | None = None
        # Compare against every entry, never stopping at a match, so the response
        # time says nothing about which (or whether an early) entry matched.
        for digest, principal in self._entries:
            if hmac.compare_digest(presented, digest):
                found = principal
        return found


def toml_snippet(name: str, token_hash: str, scopes: Iterable[Scope]) -> str:
    scope_list = ", ".join(f'"{s}"' for s in scopes)
    return f'[[auth.tokens]]\nname = "{name}"\nsha256 = "{token_hash}"\nscopes = [{scope_list}]\n'
