// The bench: every device with its slot, chip, status, counters and session; starting a
// session (serials typed or scanned per slot) for operators; recent sessions.

import { html, useState, useEffect, useRef } from "./html.js";
import { request } from "./api.js";

const POLL_MS = 2000;
const SENSORS = ["accel", "gyro", "mag"];

function StatusText({ device }) {
  const ok = device.status === "ok";
  return html`<span class="status ${ok ? "good" : "bad"}">${ok ? "\u25cf ok" : `\u26a0 ${device.status}`}</span>
    ${device.fault_reason ? html`<div class="small">${device.fault_reason}</div>` : null}`;
}

function Counters({ counters }) {
  if (!counters) return html`<span class="small">none</span>`;
  const names = [
    ["samples", "samples"],
    ["fifo_overflows", "FIFO overflows"],
    ["fifo_near_full", "FIFO near full"],
    ["i2c_errors", "I2C errors"],
    ["retries", "retries"],
    ["reinitialisations", "re-inits"],
  ];
  return html`<span class="counters">${names.map(
    ([k, label]) => html`<span class=${counters[k] > 0 && k !== "samples" ? "warn" : ""}>${label} ${counters[k]}</span>`,
  )}</span>`;
}

export function BenchView({ caps, onError }) {
  const [devices, setDevices] = useState(null);
  const [sessions, setSessions] = useState([]);
  const [problem, setProblem] = useState("");
  useEffect(() => {
    let stop = false;
    let timer = null;
    async function poll() {
      try {
        const list = await request("/v1/devices");
        if (stop) return;
        setDevices(list);
        setProblem("");
        if (caps.operator) setSessions(await request("/v1/sessions"));
      } catch (err) {
        if (stop) return;
        setProblem(err.message);
        onError(err);
      }
      if (!stop) timer = setTimeout(poll, POLL_MS);
    }
    poll();
    return () => {
      stop = true;
      clearTimeout(timer);
    };
  }, [caps.operator]);
  return html`<section aria-labelledby="bench-title">
    <h2 id="bench-title">Bench</h2>
    ${problem && html`<p class="problem" role="alert">${problem}</p>`}
    ${devices === null && !problem ? html`<p>Loading devices\u2026</p>` : null}
    ${devices && html`<${DeviceTable} devices=${devices} />`}
    ${devices && caps.operator && html`<${StartForm} devices=${devices} />`}
    ${devices && !caps.operator && html`<p class="note">Starting a session needs a token with the operator scope.</p>`}
    ${caps.operator && sessions.length > 0 && html`<${RecentSessions} sessions=${sessions} />`}
  </section>`;
}

function DeviceTable({ devices }) {
  if (!devices.length) return html`<p>No IMU was found on this bench.</p>`;
  return html`<div class="scroll"><table class="devices">
    <caption>${devices.length} device${devices.length === 1 ? "" : "s"}</caption>
    <thead><tr><th>slot</th><th>chip</th><th>status</th><th>counters</th><th>session</th></tr></thead>
    <tbody>${devices.map(
      (d) => html`<tr data-device=${d.id}>
        <td><code>${d.id}</code></td>
        <td>${d.chip || "unknown"} ${d.has_magnetometer ? "+ AK8963" : ""}</td>
        <td><${StatusText} device=${d} /></td>
        <td><${Counters} counters=${d.counters} /></td>
        <td>${d.session_id ? html`<a href="#/session/${d.session_id}">${d.session_id}</a>` : "free"}</td>
      </tr>`,
    )}</tbody></table></div>`;
}

function RecentSessions({ sessions }) {
  return html`<h3>Recent sessions</h3>
    <ul class="sessions">${sessions.map(
      (s) => html`<li><a href="#/session/${s.id}">${s.id}</a> ${s.state}${s.reason ? `: ${s.reason}` : ""}
        <span class="small">${new Date(s.created_at).toLocaleString()}</span></li>`,
    )}</ul>`;
}

function StartForm({ devices }) {
  const free = devices.filter((d) => !d.session_id && d.status !== "faulty");
  const [serials, setSerials] = useState({});
  const [sensors, setSensors] = useState(new Set(SENSORS));
  const [mode, setMode] = useState("auto");
  const [hold, setHold] = useState(""); // empty: the daemon's configured hold time
  const [problem, setProblem] = useState("");
  const [busy, setBusy] = useState(false);
  const fields = useRef({});

  // A barcode scanner types the serial and sends Enter: go on to the next slot's field
  // rather than submitting the form half filled.
  function onKey(event, index) {
    if (event.key !== "Enter") return;
    event.preventDefault();
    const next = free[index + 1];
    if (next && fields.current[next.id]) fields.current[next.id].focus();
  }
  async function submit(event) {
    event.preventDefault();
    const chosen = free.filter((d) => (serials[d.id] || "").trim());
    if (!chosen.length) {
      setProblem("Enter a serial for at least one device.");
      return;
    }
    if (!sensors.size) {
      setProblem("Choose at least one sensor.");
      return;
    }
    const body = {
      devices: chosen.map((d) => ({ device_id: d.id, serial: serials[d.id].trim() })),
      sensors: SENSORS.filter((s) => sensors.has(s)),
      mode,
    };
    if (hold.trim()) body.hold_s = Number(hold);
    setBusy(true);
    try {
      const session = await request("/v1/sessions", { method: "POST", body });
      window.location.hash = `#/session/${session.id}`;
    } catch (err) {
      setProblem(err.message);
    } finally {
      setBusy(false);
    }
  }
  function toggle(sensor) {
    const next = new Set(sensors);
    if (next.has(sensor)) next.delete(sensor);
    else next.add(sensor);
    setSensors(next);
  }
  return html`<form class="start" onSubmit=${submit} aria-labelledby="start-title">
    <h3 id="start-title">Start a session</h3>
    ${free.length === 0 && html`<p>No device is free.</p>`}
    <div class="serials">${free.map(
      (d, i) => html`<label>Serial for <code>${d.id}</code>
        <input name="serial-${d.id}" data-device=${d.id} autocomplete="off" spellcheck="false"
          placeholder="scan or type" value=${serials[d.id] || ""}
          ref=${(el) => (fields.current[d.id] = el)}
          onKeyDown=${(e) => onKey(e, i)}
          onInput=${(e) => setSerials({ ...serials, [d.id]: e.target.value })} /></label>`,
    )}</div>
    <fieldset><legend>Sensors</legend>${SENSORS.map(
      (s) => html`<label class="inline"><input type="checkbox" name="sensor-${s}" checked=${sensors.has(s)}
        onChange=${() => toggle(s)} /> ${s}</label>`,
    )}</fieldset>
    <label>Mode <select name="mode" value=${mode} onChange=${(e) => setMode(e.target.value)}>
      <option value="auto">auto: faces captured when still</option>
      <option value="triggered">triggered: operator declares each face</option>
    </select></label>
    <label>Hold time per face (s) <input name="hold" type="number" min="0.2" max="600" step="0.1"
      placeholder="daemon default" value=${hold} onInput=${(e) => setHold(e.target.value)} /></label>
    ${problem && html`<p class="problem" role="alert">${problem}</p>`}
    <button type="submit" disabled=${busy || free.length === 0}>Start session</button>
  </form>`;
}
