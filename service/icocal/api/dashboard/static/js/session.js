// One session: live from its events while it runs, then its results.

import { html, useState, useEffect, useRef } from "./html.js";
import { request, ApiError } from "./api.js";
import { followEvents } from "./events.js";
import { NetView, NetLegend } from "./net.js";
import { ResultsView } from "./results.js";
import { CoverageMap } from "./coverage.js";

// Coverage events carry only the fraction; the cells come with the session's JSON,
// fetched again at most this often while coverage changes (notify, then refetch).
const CELLS_REFRESH_MS = 1000;

const TERMINAL = new Set(["completed", "failed", "cancelled", "interrupted"]);

function freshDevice(d) {
  return {
    id: d.device_id,
    serial: d.serial,
    state: "collecting",
    reason: null,
    pose: { state: "moving", face: null, fraction: 0 },
    nextFace: null,
    faces: new Map(), // face -> statistics, from face events only
    order: [], // faces in the order their events arrived
    coverage: 0,
    verdicts: null,
    refused: [],
  };
}

// Apply one event to the live state (a new object each time, for Preact).
function apply(live, type, data) {
  const next = { ...live, devices: { ...live.devices } };
  const dev = data.device_id && next.devices[data.device_id];
  const device = dev ? { ...dev } : null;
  switch (type) {
    case "state":
      next.state = data.state;
      next.reason = data.reason;
      return next;
    case "pose":
      if (!device) return live;
      device.pose = { state: data.state, face: data.face, fraction: data.fraction };
      device.nextFace = data.next_face;
      break;
    case "face":
      if (!device) return live;
      device.faces = new Map(device.faces).set(data.face, data.statistics);
      device.order = [...device.order, data.face];
      if (data.next_face !== null) device.nextFace = data.next_face;
      break;
    case "coverage":
      if (!device) return live;
      device.coverage = data.fraction;
      break;
    case "device":
      if (!device) return live;
      device.state = data.state;
      device.reason = data.reason;
      break;
    case "refused":
      if (!device) return live;
      device.refused = [...device.refused, `face ${data.face}: ${data.reason}`];
      break;
    case "result":
      if (!device) return live;
      device.verdicts = data.sensors;
      device.state = "done";
      break;
    default:
      return live; // a newer daemon's event type: ignored, as the API asks
  }
  next.devices[device.id] = device;
  return next;
}

export function SessionView({ id, caps, onError }) {
  const [snapshot, setSnapshot] = useState(null);
  const [live, setLive] = useState(null);
  const [net, setNet] = useState(null);
  const [stream, setStream] = useState({ text: "connecting", connections: 0 });
  const [problem, setProblem] = useState("");
  const [final, setFinal] = useState(null);
  const [cells, setCells] = useState({});
  useEffect(() => {
    const abort = new AbortController();
    let state = null;
    let refreshing = null;
    const cellsOf = (session) => Object.fromEntries(session.devices.map((d) => [d.device_id, d.mag_cells]));
    // One refetch at a time, and not more often than CELLS_REFRESH_MS.
    const refreshCells = () => {
      if (refreshing || abort.signal.aborted) return;
      refreshing = new Promise((resolve) => setTimeout(resolve, CELLS_REFRESH_MS))
        .then(() => request(`/v1/sessions/${encodeURIComponent(id)}`, { signal: abort.signal }))
        .then((session) => setCells(cellsOf(session)))
        .catch(() => {}) // the next coverage event tries again; the final snapshot settles it
        .finally(() => (refreshing = null));
    };
    (async () => {
      try {
        const [session, layout] = await Promise.all([
          request(`/v1/sessions/${encodeURIComponent(id)}`),
          request("/ui/net.json"),
        ]);
        setNet(layout);
        setSnapshot(session);
        setCells(cellsOf(session));
        state = { state: "created", reason: null, devices: {} };
        for (const d of session.devices) state.devices[d.device_id] = freshDevice(d);
        setLive(state);
        await followEvents(id, {
          signal: abort.signal,
          onStatus: (text, connections) => setStream({ text, connections }),
          onEvent: (type, data) => {
            state = apply(state, type, data);
            setLive(state);
            if (type === "coverage") refreshCells();
          },
        });
        if (!abort.signal.aborted && state && TERMINAL.has(state.state)) {
          const ended = await request(`/v1/sessions/${encodeURIComponent(id)}`);
          setCells(cellsOf(ended));
          setFinal(ended);
        }
      } catch (err) {
        if (abort.signal.aborted) return;
        setProblem(err.message);
        if (err instanceof ApiError) onError(err);
      }
    })();
    return () => abort.abort();
  }, [id]);

  if (problem) return html`<p class="problem" role="alert">${problem}</p>`;
  if (!snapshot || !live || !net) return html`<p>Loading session ${id}\u2026</p>`;
  const ended = TERMINAL.has(live.state);
  return html`<section aria-labelledby="session-title">
    <h2 id="session-title">Session <code>${id}</code></h2>
    <p class="session-head">
      <span data-testid="session-state" class="state-${live.state}">${live.state}</span>${live.reason ? `: ${live.reason}` : ""}
      ${` \u00b7 ${snapshot.mode} mode \u00b7 hold ${snapshot.hold_s} s \u00b7 ${snapshot.sensors.join(", ")} \u00b7 events: `}
      <span data-testid="stream-status">${stream.text}</span>
    </p>
    ${caps.operator && !ended && html`<${Controls} id=${id} snapshot=${snapshot} live=${live} />`}
    <${NetLegend} />
    <div class="device-cards">${Object.values(live.devices).map(
      (d, i) => html`<${DeviceCard} device=${d} net=${net} index=${i} snapshot=${snapshot} cells=${cells[d.id]} />`,
    )}</div>
    ${final && html`<${ResultsView} session=${final} caps=${caps} />`}
  </section>`;
}

function poseWords(device) {
  const p = device.pose;
  if (p.state === "capturing") return `holding face ${p.face}: ${Math.round(p.fraction * 100)} %`;
  if (p.state === "captured") return `face ${p.face} captured; turn to the next`;
  if (p.state === "still") return p.face ? `still on face ${p.face}` : "still";
  if (p.state === "settling") return p.face ? `settling on face ${p.face}` : "settling";
  return "moving";
}

function DeviceCard({ device, net, index, snapshot, cells }) {
  const last = device.order.length ? device.faces.get(device.order[device.order.length - 1]) : null;
  const temp = last && last.temp && last.temp.mean.length ? last.temp.mean[0] : null;
  const wantsMag = snapshot.sensors.includes("mag");
  const need = snapshot.mag_coverage_required;
  return html`<article class="device-card" data-device=${device.id} aria-label="Unit ${device.serial}">
    <h3>${device.serial} <span class="small"><code>${device.id}</code></span></h3>
    <p><span data-testid="device-state">${device.state}</span>${device.reason ? `: ${device.reason}` : ""}
      ${device.state === "collecting" && html`${" \u00b7 "}<span data-testid="pose">${poseWords(device)}</span>`}</p>
    <${NetView} net=${net} device=${device} idPrefix="d${index}" />
    <p><span data-testid="faces-count">${device.faces.size}</span>${` of ${snapshot.faces_required} faces \u00b7 next: `}
      <strong data-testid="next-face">${device.nextFace ?? "\u2014"}</strong>
      ${` \u00b7 temperature ${temp === null ? "\u2014" : `${temp.toFixed(1)} \u00b0C`}`}</p>
    ${wantsMag && html`<label class="meter">Magnetometer coverage
      <meter min="0" max="1" low=${need} optimum="1" value=${device.coverage}></meter>
      <span data-testid="coverage">${Math.round(device.coverage * 100)} %</span> (needs ${Math.round(need * 100)} %)</label>
      <${CoverageMap} cells=${cells} serial=${device.serial} />`}
    <p class="small">Captured in order: <span data-testid="face-order">${device.order.join(" ")}</span></p>
    ${device.refused.length > 0 && html`<ul class="refused">${device.refused.map((r) => html`<li>refused ${r}</li>`)}</ul>`}
    ${device.verdicts && html`<p data-testid="verdicts">${Object.entries(device.verdicts).map(
      ([s, v]) => html`<span class="verdict ${v.accepted ? "good" : "bad"}">${s}: ${v.accepted ? "\u2713 accepted" : "\u2717 rejected"}</span> `,
    )}</p>`}
  </article>`;
}

function Controls({ id, snapshot, live }) {
  const [face, setFace] = useState("");
  const [message, setMessage] = useState("");
  const suggested = Object.values(live.devices).map((d) => d.nextFace).find((f) => f);
  async function declare(event) {
    event.preventDefault();
    const n = Number(face || suggested);
    try {
      const answer = await request(`/v1/sessions/${encodeURIComponent(id)}/captures`, {
        method: "POST",
        body: { face: n },
      });
      const parts = Object.entries(answer.devices).map(([d, a]) => `${d}: ${a.status}${a.reason ? ` (${a.reason})` : ""}`);
      setMessage(`Face ${n} declared. ${parts.join("; ")}`);
      setFace("");
    } catch (err) {
      setMessage(err.message);
    }
  }
  async function cancel() {
    if (!window.confirm("Cancel this session? Faces captured so far are kept, no fit is made.")) return;
    try {
      await request(`/v1/sessions/${encodeURIComponent(id)}/cancel`, { method: "POST" });
    } catch (err) {
      setMessage(err.message);
    }
  }
  return html`<div class="controls">
    ${snapshot.mode === "triggered" && html`<form onSubmit=${declare} class="declare">
      <label>Face down <input type="number" name="face" min="1" max="20" value=${face}
        placeholder=${suggested || ""} onInput=${(e) => setFace(e.target.value)} /></label>
      <button type="submit">Face ${face || suggested || "N"} is down</button></form>`}
    <button type="button" class="danger" onClick=${cancel}>Cancel session</button>
    ${message && html`<p role="status">${message}</p>`}
  </div>`;
}
