"""CPU per step of one distinct-unit fetch, in this process, without HTTP or acquisition.

    .venv/bin/python benchmarks/fetch_components.py [--db sqlite | --db postgresql://...]

Stores the 400 units of benchmarks/unit_fleet.py, then times the three steps of
GET /v1/units/{serial}/calibration for every unit in turn: the registry's current set
(query and rows to records), the document, and its JSON rendering. CPU time of this
process (time.process_time, so a busy machine inflates it less than wall time), best
of 5 passes over the 400 units. Run it with another tree first on PYTHONPATH to
compare code versions on the same machine back to back.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from api_benchmark import registry_url  # run as a script: benchmarks/ is on the path
from machine import describe
from unit_fleet import seed_registry, unit_serials

from icocal import __version__
from icocal.exports import calibration_set_document, render
from icocal.store import Registry

PASSES = 5


def best_ms(step: Callable[[Any], object], items: Sequence[Any]) -> float:
    """Least CPU per item over PASSES passes, in ms."""
    per_item = []
    for _ in range(PASSES):
        t0 = time.process_time()
        for item in items:
            step(item)
        per_item.append((time.process_time() - t0) / len(items) * 1000.0)
    return min(per_item)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--db", default="sqlite", help='"sqlite" or a PostgreSQL URL')
    args = parser.parse_args()
    print(f"icocal {__version__}, {describe()}, {datetime.now(UTC):%Y-%m-%d %H:%M} UTC")
    serials = unit_serials(400)
    with (
        tempfile.TemporaryDirectory(prefix="icocal-bench-") as tmp,
        registry_url(args.db, Path(tmp)) as (backend, url),
    ):
        seed_registry(url, serials)
        with Registry.open(url) as registry:
            sets = [registry.current_calibration(s) for s in serials]  # warm
            documents = [calibration_set_document(c) for c in sets]
            query = best_ms(registry.current_calibration, serials)
            document = best_ms(calibration_set_document, sets)
            json_ms = best_ms(lambda d: render(d, "json"), documents)
    size = len(render(documents[0], "json"))
    print(f"\n{backend}, {len(serials)} units, JSON document {size} bytes")
    print(f"{'step':<34}{'CPU ms/fetch':>13}")
    print("-" * 47)
    for name, ms in (
        ("current set (query, rows)", query),
        ("document", document),
        ("JSON rendering", json_ms),
        ("total", query + document + json_ms),
    ):
        print(f"{name:<34}{ms:>13.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
