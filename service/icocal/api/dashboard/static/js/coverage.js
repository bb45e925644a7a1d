// The magnetometer's coverage as a map of the sphere: each equal-area cell the field
// direction has visited enough, dark; the rest light. The cell shapes come from the daemon
// (/ui/mag-cells.json, computed by the segmenter's own HEALPix code).

import { html, useEffect, useRef, useState } from "./html.js";
import { request } from "./api.js";

const maps = new Map(); // cell count -> promise of the pixel-to-cell map

function cellMap(cells) {
  if (!maps.has(cells)) maps.set(cells, request(`/ui/mag-cells.json?cells=${cells}`));
  return maps.get(cells);
}

const COVERED = [15, 90, 110]; // dark teal
const EMPTY = [236, 240, 243]; // light grey: differs from COVERED in lightness, not only hue

export function CoverageMap({ cells, serial }) {
  const canvas = useRef(null);
  const [grid, setGrid] = useState(null);
  useEffect(() => {
    if (cells) cellMap(cells.length).then(setGrid, () => setGrid(null));
  }, [cells ? cells.length : 0]);
  useEffect(() => {
    if (!grid || !cells || !canvas.current) return;
    const ctx = canvas.current.getContext("2d");
    const image = ctx.createImageData(grid.width, grid.height);
    grid.cells.forEach((cell, i) => {
      const rgb = cells[cell] === "1" ? COVERED : EMPTY;
      image.data.set([...rgb, 255], i * 4);
    });
    ctx.putImageData(image, 0, 0);
  }, [grid, cells]);
  if (!cells) return html`<p class="small">No coverage map for this session (replayed from the registry).</p>`;
  const filled = [...cells].filter((c) => c === "1").length;
  return html`<figure class="coverage-map">
    <canvas ref=${canvas} width=${grid ? grid.width : 1} height=${grid ? grid.height : 1}
      data-filled=${filled} role="img"
      aria-label="Magnetometer coverage of ${serial}: ${filled} of ${cells.length} direction cells"></canvas>
    <figcaption class="small"><span data-testid="cells-filled">${filled}</span> of ${cells.length} field
      directions covered (dark), longitude across, latitude up, sensor frame</figcaption>
  </figure>`;
}
