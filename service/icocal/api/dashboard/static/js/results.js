// A finished session: per unit the verdicts in words, parameters, per-face |g| error before
// and after the fit, exports; then the batch of units side by side.

import { html, useState } from "./html.js";
import { download } from "./api.js";
import { BatchView } from "./batch.js";

// The verdict codes of icocal.calibration.verdict, in words.
const REASONS = {
  scale_out_of_bounds: "a scale factor is outside its allowed range",
  off_diagonal_out_of_bounds: "the axes are more misaligned (or cross-coupled) than allowed",
  bias_out_of_bounds: "an offset is larger than the chip's tolerance",
  residual_too_high: "the calibrated magnitudes still scatter too much about the reference",
  poorly_conditioned: "the poses did not pin the parameters down (poorly conditioned fit)",
  too_many_outliers: "too many samples or faces had to be set aside as outliers",
  coverage_too_low: "too few orientations were visited",
  validation_error_high: "the calibration does not carry to orientations its fit left out",
  validation_unavailable: "no held-out check could be made: the fit is too fragile",
  too_few_rotations: "too few turns between faces to fit the gyroscope's matrix",
  rotations_too_small: "the turns between faces were too small to fit the gyroscope's matrix",
  rotation_axes_degenerate: "the turns between faces were all about nearly the same axis",
  transitions_saturated: "too many turns reached the gyroscope's full scale",
  accel_not_calibrated: "the accelerometer was not calibrated, so the turns cannot be checked",
  accel_rejected: "the accelerometer's calibration, whose frame the gyroscope uses, was rejected",
  scale_unreferenced: "the magnetometer's scale is relative: no field reference was given",
};

export function reasonWords(code) {
  return REASONS[code] || code.replaceAll("_", " ");
}

const fmt = (v, digits = 4) => (v === null || v === undefined ? "\u2014" : Number(v).toFixed(digits));

// |g| error of each face's mean before (nominal scale) and after the accelerometer fit:
// the daemon's per-face table (quality.faces, the paper's Tables IV-VII), in face order.
export function faceErrors(accel) {
  const g = accel.quality.reference;
  return [...(accel.quality.faces || [])]
    .sort((a, b) => a.face - b.face)
    .map((row) => ({ face: row.face, before: row.before - g, after: row.after - g }));
}

// Two panels, each on its own scale: after a good fit the errors are a hundred times
// smaller than before, and on one scale the "after" bars would vanish.
function ErrorPanel({ rows, key_, title, x0, width }) {
  const rowH = 12;
  const max = Math.max(1e-9, ...rows.map((r) => Math.abs(r[key_])));
  const mid = x0 + width / 2;
  const scale = (width / 2 - 2) / max;
  return html`<g class="panel ${key_}">
    <text x=${mid} y="10" class="panel-title">${title} (±${fmt(max, 4)})</text>
    <line x1=${mid} x2=${mid} y1="14" y2=${14 + rows.length * rowH} class="axis" />
    ${rows.map((r, i) => {
      const v = r[key_];
      const w = Math.max(Math.abs(v) * scale, 0.5);
      return html`<rect x=${v < 0 ? mid - w : mid} y=${15 + i * rowH} width=${w} height=${rowH - 3} class=${key_} data-face=${r.face}>
        <title>face ${r.face} ${key_}: ${fmt(v, 5)} m/s²</title></rect>`;
    })}
  </g>`;
}

function FaceErrorBars({ rows, serial }) {
  const label = 22;
  const panel = 150;
  const height = 18 + rows.length * 12;
  return html`<figure class="bars">
    <figcaption>|g| error of each face of ${serial} in m/s², measured minus reference:
      before the fit (hatched) and after (solid), each panel on its own scale</figcaption>
    <svg viewBox="0 0 ${label + 2 * panel + 10} ${height}" role="img" aria-label="per-face gravity error, before and after">
      <defs><pattern id="hatch" width="4" height="4" patternUnits="userSpaceOnUse" patternTransform="rotate(45)">
        <rect width="2" height="4" class="hatch" /></pattern></defs>
      ${rows.map((r, i) => html`<text x="0" y=${23 + i * 12} class="bar-label">${r.face}</text>`)}
      <${ErrorPanel} rows=${rows} key_="before" title="before" x0=${label} width=${panel} />
      <${ErrorPanel} rows=${rows} key_="after" title="after" x0=${label + panel + 10} width=${panel} />
    </svg></figure>`;
}

// The magnetometer's residuals against direction: per direction cell of the sphere
// (the icosahedron's 20, where the calibrated samples point), the mean |B| error in %
// of the field, with the cell's direction and sample count in its tooltip.
function DirectionBars({ rows }) {
  const rowH = 12;
  const label = 22;
  const width = 300;
  const max = Math.max(1e-9, ...rows.map((r) => Math.abs(r.mean_error_pct)));
  const mid = label + width / 2;
  const scale = (width / 2 - 2) / max;
  const dir = (d) => d.map((v) => v.toFixed(2)).join(", ");
  return html`<figure class="directions">
    <figcaption>Magnetometer: mean |B| error per direction cell, % of the field (±${fmt(max, 3)} %)</figcaption>
    <svg viewBox="0 0 ${label + width + 10} ${18 + rows.length * rowH}" role="img" aria-label="magnetometer residuals against direction">
      <line x1=${mid} x2=${mid} y1="4" y2=${6 + rows.length * rowH} class="axis" />
      ${rows.map((r, i) => {
        const w = Math.max(Math.abs(r.mean_error_pct) * scale, 0.5);
        return html`<text x="0" y=${13 + i * rowH} class="bar-label">${r.cell}</text>
          <rect x=${r.mean_error_pct < 0 ? mid - w : mid} y=${5 + i * rowH} width=${w} height=${rowH - 3} class="dir" data-cell=${r.cell}>
          <title>cell ${r.cell} (towards ${dir(r.direction)}): ${fmt(r.mean_error_pct, 3)} % over ${r.samples} samples</title></rect>`;
      })}
    </svg></figure>`;
}

function Matrix({ K, b, unit }) {
  const axes = ["x", "y", "z"];
  if (!K) {
    return html`<table class="matrix"><thead><tr><th></th><th>b (${unit})</th></tr></thead>
      <tbody>${axes.map((axis, i) => html`<tr><th>${axis}</th><td>${b ? fmt(b[i], 5) : "\u2014"}</td></tr>`)}</tbody></table>`;
  }
  return html`<table class="matrix"><thead><tr><th></th><th>K x</th><th>K y</th><th>K z</th><th>b (${unit})</th></tr></thead>
    <tbody>${axes.map(
      (axis, i) => html`<tr><th>${axis}</th>${K[i].map((v) => html`<td>${fmt(v, 5)}</td>`)}<td>${b ? fmt(b[i], 4) : "\u2014"}</td></tr>`,
    )}</tbody></table>`;
}

const UNITS = { accel: "m/s\u00b2", mag: "\u00b5T", gyro: "rad/s" };

function SensorResult({ result }) {
  const q = result.quality || {};
  return html`<div class="sensor-result" data-sensor=${result.sensor}>
    <h5>${result.sensor}: <span class="verdict ${result.accepted ? "good" : "bad"}">${result.accepted ? "\u2713 accepted" : "\u2717 rejected"}</span>
      ${" "}<span class="small">${result.model} model</span></h5>
    ${result.error && html`<p class="problem">${result.error}</p>`}
    ${result.reasons.length > 0 && html`<ul class="reasons">${result.reasons.map((r) => html`<li>${reasonWords(r)}</li>`)}</ul>`}
    <${Matrix} K=${result.model === "bias" ? null : result.K} b=${result.b} unit=${UNITS[result.sensor]} />
    ${q.residual_rms !== undefined && html`<p class="small">RMS magnitude error ${fmt(q.magnitude_error_rms_pct, 3)} %,
      condition ${fmt(q.condition_number, 1)}, outliers ${fmt(100 * q.outlier_fraction, 1)} %, ${q.n_samples} samples</p>`}
    ${q.face_scatter_rms_rad_s !== undefined && html`<p class="small">from ${q.faces} faces, scatter ${fmt(q.face_scatter_rms_rad_s, 6)} rad/s</p>`}
    ${q.validation_error_rms_pct !== undefined && q.validation_error_rms_pct !== null && html`<p class="small">held out (${q.validation_scheme}): ${fmt(q.validation_error_rms_pct, 3)} %</p>`}
    ${q.transitions_used !== undefined && html`<p class="small">K from ${q.transitions_used} turns (median ${fmt(q.turn_median_deg, 1)}°),
      gravity misfit ${fmt(q.gravity_misfit_rms_deg, 3)}° RMS</p>`}
    ${q.temperature && html`<${TemperatureLine} t=${q.temperature} />`}
    ${Array.isArray(q.directions) && q.directions.length > 0 && html`<${DirectionBars} rows=${q.directions} />`}
  </div>`;
}

// The accelerometer bias's temperature coefficient (mg/degC) or why the session cannot show it.
function TemperatureLine({ t }) {
  const range = `${fmt(t.min_c, 1)}–${fmt(t.max_c, 1)} °C`;
  if (!t.observable) {
    return html`<p class="small temperature">calibrated at ${range}; temperature coefficient not observable: ${t.reason}</p>`;
  }
  const mg = (v) => fmt((1000 * v) / 9.80665, 3); // mg of standard gravity (CGPM 1901)
  return html`<p class="small temperature">calibrated at ${range}; bias per °C (mg):
    ${t.bias_per_c.map((v, i) => html`${i > 0 ? ", " : ""}${mg(v)} ± ${mg(t.bias_per_c_standard_errors[i])}`)}</p>`;
}

function Exports({ serial, caps }) {
  const [problem, setProblem] = useState("");
  if (!caps.reader) return html`<p class="note">Exports need a token with the reader scope.</p>`;
  const get = async (format, ext) => {
    try {
      await download(`/v1/units/${encodeURIComponent(serial)}/calibration?format=${format}`, `${serial}-calibration.${ext}`);
      setProblem("");
    } catch (err) {
      setProblem(err.message);
    }
  };
  return html`<p class="exports">Download ${serial}:
    <button type="button" onClick=${() => get("json", "json")}>JSON</button>
    <button type="button" onClick=${() => get("yaml", "yaml")}>YAML</button>
    <button type="button" onClick=${() => get("c", "h")}>C header</button>
    ${problem && html`<span class="problem" role="alert">${problem}</span>`}</p>`;
}

export function ResultsView({ session, caps }) {
  return html`<section class="results" aria-labelledby="results-title">
    <h3 id="results-title">Results</h3>
    ${session.devices.map((d) => {
      const accel = d.results.find((r) => r.sensor === "accel" && r.K && r.quality && r.quality.reference);
      return html`<article class="unit-result" data-serial=${d.serial}>
        <h4>${d.serial} <span class="small"><code>${d.device_id}</code> \u00b7 ${d.state}${d.reason ? `: ${d.reason}` : ""}</span></h4>
        <div class="result-grid">
          <div>${d.results.map((r) => html`<${SensorResult} result=${r} />`)}
            ${d.results.some((r) => r.accepted) && html`<${Exports} serial=${d.serial} caps=${caps} />`}</div>
          ${accel && (accel.quality.faces || []).length > 0 && html`<${FaceErrorBars} rows=${faceErrors(accel)} serial=${d.serial} />`}
        </div>
      </article>`;
    })}
    ${session.devices.length > 1 && html`<${BatchView} session=${session} />`}
  </section>`;
}
