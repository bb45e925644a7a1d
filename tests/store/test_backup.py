"""Online backup of a live SQLite registry."""

from __future__ import annotations

from pathlib import Path

import pytest

from icocal.store import Registry, RegistryError
from tests.store.factories import calibration, seed


def test_backup_of_a_live_registry_opens_as_a_registry(tmp_path: Path) -> None:
    with Registry.open(f"sqlite:///{tmp_path / 'live.db'}") as live:
        seed(live)
        ids = [live.store_calibration(calibration(f"k{i}", hours=i)) for i in range(5)]
        live.backup_sqlite(tmp_path / "copy.db")
        live.store_calibration(calibration("after-backup", hours=9))  # not in the copy
        with pytest.raises(RegistryError, match="exists"):
            live.backup_sqlite(tmp_path / "copy.db")
    with Registry.open(f"sqlite:///{tmp_path / 'copy.db'}") as copy:
        assert [c.calibration_id for c in copy.history("SN-1")] == ids
        assert copy.get_calibration(ids[-1]).record == calibration("k4", hours=4)


def test_backup_sqlite_works_on_sqlite_and_points_postgresql_to_pg_dump(
    registry: Registry, tmp_path: Path
) -> None:
    seed(registry)
    target = tmp_path / "copy.db"
    if registry.backend == "postgresql":
        with pytest.raises(RegistryError, match="pg_dump"):
            registry.backup_sqlite(target)
        assert not target.exists()
    else:
        registry.backup_sqlite(target)
        with Registry.open(f"sqlite:///{target}") as copy:
            assert copy.get_unit("SN-1").serial == "SN-1"
