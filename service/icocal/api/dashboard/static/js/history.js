// Unit history: every calibration of one serial, with its session, verdict and provenance.

import { html, useState, useEffect } from "./html.js";
import { request } from "./api.js";
import { reasonWords } from "./results.js";

export function HistoryView({ serial }) {
  const [query, setQuery] = useState(serial || "");
  const [rows, setRows] = useState(null);
  const [problem, setProblem] = useState("");
  useEffect(() => {
    setQuery(serial || "");
    setRows(null);
    setProblem("");
    if (!serial) return;
    request(`/v1/units/${encodeURIComponent(serial)}/calibrations`)
      .then((list) => setRows(list))
      .catch((err) => setProblem(err.status === 404 ? `No unit ${serial} is in the registry.` : err.message));
  }, [serial]);
  function search(event) {
    event.preventDefault();
    const s = query.trim();
    if (s) window.location.hash = `#/history/${encodeURIComponent(s)}`;
  }
  return html`<section aria-labelledby="history-title">
    <h2 id="history-title">Unit history</h2>
    <form class="search" onSubmit=${search} role="search">
      <label>Serial <input name="serial" value=${query} autocomplete="off" placeholder="scan or type"
        onInput=${(e) => setQuery(e.target.value)} /></label>
      <button type="submit">Search</button>
    </form>
    ${problem && html`<p class="problem" role="alert">${problem}</p>`}
    ${rows && rows.length === 0 && html`<p>${serial} has no calibration yet.</p>`}
    ${rows && rows.length > 0 && html`<div class="scroll"><table class="history">
      <caption>${rows.length} calibration${rows.length === 1 ? "" : "s"} of ${serial}</caption>
      <thead><tr><th>when</th><th>sensor</th><th>verdict</th><th>session</th><th>provenance</th></tr></thead>
      <tbody>${rows.map((c) => html`<tr data-calibration=${c.calibration_id}>
        <td>${new Date(c.calibrated_at).toLocaleString()}</td>
        <td>${c.sensor} <span class="small">${c.model}</span></td>
        <td><span class="verdict ${c.accepted ? "good" : "bad"}">${c.accepted ? "\u2713 accepted" : "\u2717 rejected"}</span>
          ${c.reasons.length > 0 && html`<ul class="reasons">${c.reasons.map((r) => html`<li>${reasonWords(r)}</li>`)}</ul>`}</td>
        <td>${c.session_id ? html`<a href="#/session/${c.session_id}">${c.session_id}</a>` : "\u2014"}</td>
        <td class="small">${Object.entries(c.provenance || {}).filter(([, v]) => v !== null && typeof v !== "object")
          .map(([k, v]) => `${k}: ${v}`).join(" \u00b7 ")}</td>
      </tr>`)}</tbody></table></div>`}
  </section>`;
}
