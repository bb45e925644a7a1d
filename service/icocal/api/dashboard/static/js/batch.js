// The units of one session side by side: each parameter's spread, and which units lie
// outside median +/- k MAD (MAD scaled by 1.4826 so that it estimates a normal sigma).

import { html, useState } from "./html.js";

const MAD_TO_SIGMA = 1.4826; // 1 / Phi^-1(3/4): MAD of a normal distribution is 0.6745 sigma
// Below this many units the median and MAD of a parameter say too little to call one an
// outlier (of 3 values, one always sits on the median and the MAD is set by one other).
export const MIN_UNITS_FOR_OUTLIERS = 5;

export function median(values) {
  const s = [...values].sort((a, b) => a - b);
  const m = Math.floor(s.length / 2);
  return s.length % 2 ? s[m] : (s[m - 1] + s[m]) / 2;
}

// Every fitted number of every unit, by parameter name ("accel K_xx", "gyro b_y", ...).
export function parameters(session) {
  const axes = ["x", "y", "z"];
  const table = new Map();
  for (const d of session.devices) {
    for (const r of d.results) {
      const put = (name, value) => {
        if (!table.has(name)) table.set(name, new Map());
        table.get(name).set(d.serial, value);
      };
      if (r.K && r.model !== "bias") axes.forEach((a, i) => axes.forEach((c, j) => {
        if (j >= i && (i === j || r.model !== "diagonal")) put(`${r.sensor} K_${a}${c}`, r.K[i][j]);
      }));
      if (r.b) axes.forEach((a, i) => put(`${r.sensor} b_${a}`, r.b[i]));
    }
  }
  return table;
}

export function spread(values, k) {
  const med = median(values);
  const mad = MAD_TO_SIGMA * median(values.map((v) => Math.abs(v - med)));
  const judged = values.length >= MIN_UNITS_FOR_OUTLIERS && mad > 0;
  return { med, mad, judged, outlier: (v) => judged && Math.abs(v - med) > k * mad };
}

function Strip({ values, med, mad, k, outlier }) {
  const lo = Math.min(...values, med - k * mad);
  const hi = Math.max(...values, med + k * mad);
  const span = hi - lo || 1;
  const x = (v) => 4 + ((v - lo) / span) * 152;
  return html`<svg class="strip" viewBox="0 0 160 20" role="img" aria-label="spread">
    ${mad > 0 && html`<rect x=${x(med - k * mad)} y="6" width=${x(med + k * mad) - x(med - k * mad)} height="8" class="band" />`}
    <line x1=${x(med)} x2=${x(med)} y1="2" y2="18" class="median" />
    ${values.map((v) => outlier(v)
      ? html`<path d="M${x(v) - 4} 16 L${x(v)} 4 L${x(v) + 4} 16 Z" class="dot outlier" />`
      : html`<circle cx=${x(v)} cy="10" r="3" class="dot" />`)}
  </svg>`;
}

export function BatchView({ session }) {
  const [k, setK] = useState("3");
  const kk = Number(k) > 0 ? Number(k) : 3;
  const table = parameters(session);
  const serials = session.devices.map((d) => d.serial);
  let flagged = 0;
  const rows = [...table.entries()].map(([name, byUnit]) => {
    const values = [...byUnit.values()];
    const s = spread(values, kk);
    return { name, byUnit, values, ...s };
  });
  rows.forEach((r) => (flagged += r.values.filter(r.outlier).length));
  return html`<section class="batch" aria-labelledby="batch-title">
    <h3 id="batch-title">Batch: ${serials.length} units</h3>
    <label>Mark units beyond median \u00b1 k\u00b7MAD, k = <input type="number" name="k" min="0.5" step="0.5" value=${k}
      onInput=${(e) => setK(e.target.value)} /></label>
    <p data-testid="outlier-count">${serials.length < MIN_UNITS_FOR_OUTLIERS
      ? `Outliers are marked from ${MIN_UNITS_FOR_OUTLIERS} units on; this session has ${serials.length}.`
      : flagged === 0 ? "No unit lies outside the band." : `${flagged} value${flagged === 1 ? "" : "s"} outside the band (marked \u25b2).`}</p>
    <div class="scroll"><table class="batch-table">
      <thead><tr><th>parameter</th><th>median</th><th>MAD\u00b71.4826</th>${serials.map((s) => html`<th>${s}</th>`)}<th>spread</th></tr></thead>
      <tbody>${rows.map((r) => html`<tr>
        <th>${r.name}</th><td>${r.med.toPrecision(6)}</td><td>${r.mad.toPrecision(3)}</td>
        ${serials.map((s) => {
          const v = r.byUnit.get(s);
          if (v === undefined) return html`<td>\u2014</td>`;
          const out = r.outlier(v);
          return html`<td class=${out ? "outlier" : ""} data-outlier=${out ? "yes" : "no"}>${v.toPrecision(6)}${out ? " \u25b2" : ""}</td>`;
        })}
        <td><${Strip} values=${r.values} med=${r.med} mad=${r.mad} k=${kk} outlier=${r.outlier} /></td>
      </tr>`)}</tbody></table></div>
  </section>`;
}
