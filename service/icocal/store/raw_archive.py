"""Compressed, size-bounded archives of raw samples, kept so a unit can be re-fitted later.

Arrays are packed with numpy's savez_compressed (zip + deflate; loaded with pickling off, so
an archive can never run code). Cap policy: the *compressed* size must not exceed the cap;
a bigger archive is refused whole with `RawArchiveTooLargeError` and nothing is stored. Nothing is
ever truncated, because a silently shortened archive would re-fit on different data than the
original fit used.
"""

from __future__ import annotations

import hashlib
import io
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import numpy as np
import sqlalchemy as sa

from icocal.store._entities import get_device, get_session
from icocal.store.errors import (
    InvalidRecordError,
    RawArchiveTooLargeError,
    RegistryError,
    UnknownRawArchiveError,
)
from icocal.store.records import RawArchiveInfo, require_text
from icocal.store.schema import raw_archives

CODEC = "npz-deflate"
DEFAULT_CAP_BYTES = 32 * 1024 * 1024  # ~10 min of 3 IMUs at 400 Hz compresses well below this
_NUMERIC_KINDS = "biuf"  # bool, signed, unsigned, float: nothing that needs pickle


@dataclass(frozen=True)
class RawArchiveRequest:
    """Arrays to archive with a write (`Registry.store_calibrations`), and how they were used."""

    session_id: str
    device_id: int | None
    label: str
    arrays: Mapping[str, Any]
    settings: Mapping[str, Any] | None = None


@dataclass(frozen=True)
class EncodedArchive:
    names: tuple[str, ...]
    data: bytes
    raw_bytes: int
    sha256: str


def encode(arrays: Mapping[str, Any], cap_bytes: int) -> EncodedArchive:
    if not isinstance(arrays, Mapping) or not arrays:
        raise InvalidRecordError("raw archive needs a non-empty mapping of name -> numpy array")
    clean: dict[str, np.ndarray] = {}
    for name, value in arrays.items():
        require_text("raw array name", name, max_len=64)
        if not name.isidentifier():
            raise InvalidRecordError(f"raw array name {name!r} must be a Python identifier")
        array = np.asarray(value)
        if array.dtype.kind not in _NUMERIC_KINDS:
            raise InvalidRecordError(f"raw array {name!r} has dtype {array.dtype}; only numbers")
        clean[name] = array
    buffer = io.BytesIO()
    np.savez_compressed(buffer, allow_pickle=False, **clean)
    data = buffer.getvalue()
    if len(data) > cap_bytes:
        raise RawArchiveTooLargeError(len(data), cap_bytes)
    raw = sum(a.nbytes for a in clean.values())
    return EncodedArchive(tuple(clean), data, raw, hashlib.sha256(data).hexdigest())


def decode(data: bytes, expected_sha256: str) -> dict[str, np.ndarray]:
    if hashlib.sha256(data).hexdigest() != expected_sha256:
        raise RegistryError("raw archive bytes do not match their stored sha256")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            return {name: npz[name] for name in npz.files}
    except (ValueError, OSError, zipfile.BadZipFile) as exc:
        raise RegistryError(f"raw archive cannot be decoded: {exc}") from exc


def store(
    c: sa.Connection,
    *,
    session_id: str,
    device_id: int | None,
    label: str,
    encoded: EncodedArchive,
    now: datetime,
    settings: Mapping[str, Any] | None = None,
) -> RawArchiveInfo:
    get_session(c, session_id)
    if device_id is not None:
        get_device(c, device_id)
    require_text("raw archive label", label)
    if settings is not None and not isinstance(settings, Mapping):
        raise InvalidRecordError(f"raw archive settings must be a mapping, got {settings!r}")
    archive_id = c.execute(
        sa.insert(raw_archives)
        .values(
            session_id=session_id,
            device_id=device_id,
            label=label,
            array_names=list(encoded.names),
            codec=CODEC,
            raw_bytes=encoded.raw_bytes,
            stored_bytes=len(encoded.data),
            sha256=encoded.sha256,
            data=encoded.data,
            created_at=now,
            settings=None if settings is None else dict(settings),
        )
        .returning(raw_archives.c.archive_id)
    ).scalar_one()
    return info(c, archive_id)


_INFO_COLUMNS = [c for c in raw_archives.c if c.name != "data"]


def info(c: sa.Connection, archive_id: int) -> RawArchiveInfo:
    row = c.execute(
        sa.select(*_INFO_COLUMNS).where(raw_archives.c.archive_id == archive_id)
    ).one_or_none()
    if row is None:
        raise UnknownRawArchiveError(f"no raw archive with id {archive_id}")
    return _info(row)


def _info(row: sa.Row[Any]) -> RawArchiveInfo:
    return RawArchiveInfo(
        archive_id=row.archive_id,
        session_id=row.session_id,
        device_id=row.device_id,
        label=row.label,
        array_names=tuple(row.array_names),
        raw_bytes=row.raw_bytes,
        stored_bytes=row.stored_bytes,
        sha256=row.sha256,
        created_at=row.created_at,
        settings=row.settings,
    )


def list_for_session(c: sa.Connection, session_id: str) -> list[RawArchiveInfo]:
    get_session(c, session_id)
    query = sa.select(*_INFO_COLUMNS).where(raw_archives.c.session_id == session_id)
    return [_info(r) for r in c.execute(query.order_by(raw_archives.c.archive_id))]


def find(c: sa.Connection, session_id: str, device_id: int, label: str) -> RawArchiveInfo | None:
    """The newest archive of one device of a session under `label`, or None."""
    query = (
        sa.select(*_INFO_COLUMNS)
        .where(
            raw_archives.c.session_id == session_id,
            raw_archives.c.device_id == device_id,
            raw_archives.c.label == label,
        )
        .order_by(raw_archives.c.archive_id.desc())
        .limit(1)
    )
    row = c.execute(query).one_or_none()
    return None if row is None else _info(row)


def load(c: sa.Connection, archive_id: int) -> dict[str, np.ndarray]:
    row = c.execute(
        sa.select(raw_archives.c.data, raw_archives.c.sha256, raw_archives.c.codec).where(
            raw_archives.c.archive_id == archive_id
        )
    ).one_or_none()
    if row is None:
        raise UnknownRawArchiveError(f"no raw archive with id {archive_id}")
    if row.codec != CODEC:
        raise RegistryError(f"raw archive {archive_id} uses unknown codec {row.codec!r}")
    return decode(bytes(row.data), row.sha256)
