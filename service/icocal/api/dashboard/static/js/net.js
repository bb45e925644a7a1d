// The icosahedron as a net of 20 triangles (layout from /ui/net.json), each face marked
// captured / holding (with the hold's progress) / next / to do: in fill and in text.

import { html } from "./html.js";

const SIDE = 64;
const HEIGHT = (SIDE * Math.sqrt(3)) / 2;
const PAD = 2;

function corners(t) {
  const x0 = t.x * SIDE + PAD;
  const top = t.row * HEIGHT + PAD;
  const bottom = top + HEIGHT;
  return t.up
    ? [[x0, bottom], [x0 + SIDE, bottom], [x0 + SIDE / 2, top]]
    : [[x0, top], [x0 + SIDE, top], [x0 + SIDE / 2, bottom]];
}

export function faceState(face, device) {
  if (device.faces.has(face)) return "captured";
  if (device.pose.face === face && device.pose.state === "capturing") return "holding";
  if (device.nextFace === face) return "next";
  return "todo";
}

const MARK = { captured: "\u2713", holding: "", next: "next", todo: "" };

export function NetView({ net, device, idPrefix }) {
  const width = 5.5 * SIDE + 2 * PAD;
  const height = 3 * HEIGHT + 2 * PAD;
  return html`<svg class="net" viewBox="0 0 ${width} ${height}" role="img"
      aria-label="Faces of ${device.serial}: ${device.faces.size} of 20 captured">
    ${net.map((t) => {
      const state = faceState(t.face, device);
      const pts = corners(t);
      const points = pts.map((p) => p.join(",")).join(" ");
      const cx = (pts[0][0] + pts[1][0] + pts[2][0]) / 3;
      const cy = (pts[0][1] + pts[1][1] + pts[2][1]) / 3;
      const fraction = state === "holding" ? device.pose.fraction : 0;
      const clip = `${idPrefix}-clip-${t.face}`;
      const yTop = Math.min(...pts.map((p) => p[1]));
      const mark = state === "holding" ? `${Math.round(fraction * 100)}%` : MARK[state];
      return html`<g class="face ${state}" data-face=${t.face} data-state=${state}>
        <title>face ${t.face}: ${state === "todo" ? "to do" : state}${state === "holding" ? ` ${Math.round(fraction * 100)} %` : ""}</title>
        <polygon points=${points} class="face-bg" />
        ${state === "holding" &&
        html`<clipPath id=${clip}><rect x="0" y=${yTop + HEIGHT * (1 - fraction)} width="${width}" height=${HEIGHT * fraction} /></clipPath>
          <polygon points=${points} class="face-progress" clip-path="url(#${clip})" />`}
        <polygon points=${points} class="face-edge" />
        <text x=${cx} y=${cy - 2} class="face-number">${t.face}</text>
        <text x=${cx} y=${cy + 12} class="face-mark">${mark}</text>
      </g>`;
    })}
  </svg>`;
}

export function NetLegend() {
  return html`<ul class="legend" aria-label="What the faces show">
    <li><span class="swatch captured">\u2713</span> captured</li>
    <li><span class="swatch holding">%</span> holding (progress)</li>
    <li><span class="swatch next">next</span> put down next</li>
    <li><span class="swatch todo"></span> to do</li>
  </ul>`;
}
