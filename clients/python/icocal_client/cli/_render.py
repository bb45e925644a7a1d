"""Tables for icocal-ctl's human output (rich), and JSON for scripts."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

from pydantic import BaseModel
from rich.console import Console, Group, RenderableType
from rich.table import Table
from rich.text import Text

from icocal_client._models import Binding, Calibration, Device, SensorResult, Session


def print_json(console: Console, value: BaseModel | Sequence[BaseModel] | dict[str, Any]) -> None:
    """Plain JSON on stdout (no colour, no wrapping), so `jq` and scripts can read it."""
    if isinstance(value, BaseModel):
        data: Any = value.model_dump(mode="json")
    elif isinstance(value, dict):
        data = value
    else:
        data = [v.model_dump(mode="json") for v in value]
    console.file.write(json.dumps(data, indent=2) + "\n")
    console.file.flush()


def verdict(accepted: bool) -> Text:
    return Text("accepted", style="bold green") if accepted else Text("REJECTED", style="bold red")


def devices_table(devices: Sequence[Device]) -> Table:
    table = Table(title="Devices", title_justify="left")
    for name in ("id", "chip", "status", "mag", "rate Hz", "session", "samples", "fault"):
        table.add_column(name)
    for d in devices:
        style = "green" if d.status == "ok" else "red"
        table.add_row(
            d.id,
            d.chip or "-",
            Text(d.status, style=style),
            "yes" if d.has_magnetometer else "no",
            f"{d.sample_rate_hz:g}" if d.sample_rate_hz else "-",
            d.session_id[:8] if d.session_id else "-",
            str(d.counters.samples) if d.counters else "-",
            d.fault_reason or "",
        )
    return table


def _quality(result: SensorResult, key: str = "magnitude_error_rms_pct") -> str:
    q = result.quality
    if result.sensor == "gyro":
        return "-"
    value = q.get(key)
    return f"{value:.3f}" if isinstance(value, int | float) else "-"


def _number(row: dict[str, Any], key: str, spec: str) -> str:
    value = row.get(key)
    return format(value, spec) if isinstance(value, int | float) else "-"


def face_tables(session: Session) -> list[Table]:
    """Per device, |g| per face before and after calibration (the paper's Tables IV-VII).

    Daemons older than the table send no ``faces``: then there is nothing to show."""
    tables = []
    for dev in session.devices:
        for r in dev.results:
            faces = r.quality.get("faces") if r.sensor == "accel" else None
            if not isinstance(faces, list) or not faces:
                continue
            table = Table(
                title=f"{dev.serial} ({dev.device_id}): |g| per face, m/s^2",
                title_justify="left",
            )
            for name in ("face", "before", "err % before", "after", "err % after"):
                table.add_column(name, justify="right")
            for row in faces:
                if isinstance(row, dict):
                    table.add_row(
                        str(row.get("face", "-")),
                        _number(row, "before", ".4f"),
                        _number(row, "before_error_pct", ".3f"),
                        _number(row, "after", ".4f"),
                        _number(row, "after_error_pct", ".3f"),
                    )
            tables.append(table)
    return tables


def temperature_lines(session: Session) -> list[Text]:
    """Per device, the accelerometer's temperature range and bias coefficient, or why none.

    Daemons older than the temperature fit send no ``temperature``: then no line."""
    lines = []
    for dev in session.devices:
        for r in dev.results:
            t = r.quality.get("temperature") if r.sensor == "accel" else None
            if not isinstance(t, dict):
                continue
            lines.append(
                Text(
                    f"{dev.serial} accel temperature {_number(t, 'min_c', '.2f')}"
                    f"-{_number(t, 'max_c', '.2f')} degC, T0 {_number(t, 'reference_c', '.2f')}"
                )
            )
            per_c, errors = t.get("bias_per_c"), t.get("bias_per_c_standard_errors")
            if isinstance(per_c, list) and isinstance(errors, list):
                values = " ".join(f"{v:+.2e}" for v in per_c)
                spread = " ".join(f"{v:.1e}" for v in errors)
                lines.append(Text(f"  d b / d T = [{values}] +- [{spread}] m/s^2/degC"))
            else:
                reason = t.get("reason") or "no reason given"
                lines.append(Text(f"  coefficient not observable: {reason}"))
    return lines


def results_view(session: Session) -> RenderableType:
    """The verdict table of a session, one row per device and sensor."""
    table = Table(
        title=f"Session {session.id[:8]}: {session.state}"
        + (f" ({session.reason})" if session.reason else ""),
        title_justify="left",
    )
    columns = ("serial", "device", "sensor", "model", "verdict", "|m| err rms %", "held-out %")
    for name in (*columns, "reasons"):
        table.add_column(name, no_wrap=name != "reasons")
    for dev in session.devices:
        if not dev.results:
            style = "bold red" if dev.state == "failed" else "yellow"
            table.add_row(
                dev.serial, dev.device_id, "-", "-", Text(dev.state, style=style), "-", "-",
                dev.reason or "",
            )  # fmt: skip
        for r in dev.results:
            reasons = ", ".join(r.reasons) + (f" ({r.error})" if r.error else "")
            table.add_row(
                dev.serial, dev.device_id, r.sensor, r.model, verdict(r.accepted), _quality(r),
                _quality(r, "validation_error_rms_pct"), reasons,
            )  # fmt: skip
    summary = (
        Text("All units passed.", style="bold green")
        if session.passed
        else Text("Not every unit passed.", style="bold red")
        if session.terminal
        else Text(f"Session still {session.state}.", style="yellow")
    )
    return Group(table, *face_tables(session), *temperature_lines(session), summary)


def parameters_view(session: Session) -> RenderableType:
    """Each unit's fitted K and b (calibrated = K (raw + b)), as aligned plain text."""
    lines = [Text("Parameters, calibrated = K (raw + b):", style="bold")]
    for dev in session.devices:
        lines.append(Text(f"{dev.serial} ({dev.device_id})", style="bold"))
        if not dev.results:
            lines.append(Text(f"  no fit: {dev.reason or dev.state}"))
        for r in dev.results:
            k_rows = [_row(row) for row in r.K] if r.K is not None else ["-"]
            b_text = _row(r.b) if r.b is not None else "-"
            for i, k_row in enumerate(k_rows):
                head = f"  {r.sensor:<6}K = " if i == 0 else " " * 12
                tail = f"   b = {b_text}" if i == 0 else ""
                lines.append(Text(head + k_row + tail))
    return Group(*lines)


def _row(values: Sequence[float]) -> str:
    return "[" + " ".join(f"{v:9.4f}" for v in values) + "]"


def history_table(serial: str, history: Sequence[Calibration]) -> Table:
    table = Table(title=f"Calibrations of {serial} (oldest first)", title_justify="left")
    for name in ("id", "sensor", "model", "verdict", "calibrated at", "session", "reasons"):
        table.add_column(name)
    for c in history:
        table.add_row(
            str(c.calibration_id),
            c.sensor,
            c.model,
            verdict(c.accepted),
            c.calibrated_at.isoformat(timespec="seconds"),
            (c.session_id or "-")[:8],
            ", ".join(c.reasons)
            + (f" [retired: {c.retired.reason}]" if c.retired is not None else ""),
        )
    return table


def bindings_table(serial: str, bindings: Sequence[Binding]) -> Table:
    table = Table(title=f"Chip bindings of {serial} (oldest first)", title_justify="left")
    for name in ("kind", "who_am_i", "fingerprint", "bench", "slot", "session", "by", "at"):
        table.add_column(name)
    for b in bindings:
        table.add_row(
            b.kind,
            b.who_am_i or "-",
            b.fingerprint or "-",
            b.bench_id,
            b.slot,
            (b.session_id or "-")[:8],
            b.bound_by or "-",
            b.bound_at.isoformat(timespec="seconds"),
        )
    return table
