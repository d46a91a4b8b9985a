// The live hemisphere plot: samples of one (incident direction, hemisphere) block on the
// projected-solid-angle disk (radius = sin theta_out, so equal areas hold equal projected solid
// angle), coloured by log10 BSDF, with a labelled colour bar.

// Viridis at nine stops (perceptually uniform, readable in grey and by most colour-blind eyes).
const STOPS = [
  [68, 1, 84], [72, 40, 120], [62, 74, 137], [49, 104, 142], [38, 130, 142],
  [31, 158, 137], [53, 183, 121], [109, 205, 89], [180, 222, 44], [253, 231, 37],
];

/** RGB of t in [0, 1]. */
export function colour(t) {
  const x = Math.min(1, Math.max(0, Number.isFinite(t) ? t : 0)) * (STOPS.length - 1);
  const i = Math.min(STOPS.length - 2, Math.floor(x));
  const f = x - i;
  const a = STOPS[i];
  const b = STOPS[i + 1];
  return [0, 1, 2].map((k) => Math.round(a[k] + (b[k] - a[k]) * f));
}

/**
 * The log range shown: the largest value down to at most `decades` below it, rounded out to
 * whole decades so the colour bar's ticks are powers of ten.
 */
export function logRange(values, decades = 6) {
  let hi = -Infinity;
  let lo = Infinity;
  for (const v of values) {
    if (v > 0) {
      const l = Math.log10(v);
      if (l > hi) hi = l;
      if (l < lo) lo = l;
    }
  }
  if (!Number.isFinite(hi)) return { lo: -3, hi: 0 };
  hi = Math.ceil(hi);
  lo = Math.max(Math.floor(lo), hi - decades);
  if (lo >= hi) lo = hi - 1;
  return { lo, hi };
}

/** Disk position (unit radius) of an outgoing direction in degrees. */
export function diskXY(thetaDeg, phiDeg) {
  const r = Math.abs(Math.sin((thetaDeg * Math.PI) / 180));
  const p = (phiDeg * Math.PI) / 180;
  return [r * Math.cos(p), r * Math.sin(p)];
}

function cssVar(name, fallback) {
  const v = getComputedStyle(document.documentElement).getPropertyValue(name).trim();
  return v || fallback;
}

/** Draws `block` ({theta, phi, bsdf, incident, hemisphere}) on the disk canvas. */
export function drawDisk(canvas, block, range) {
  const g = canvas.getContext("2d", { willReadFrequently: true });
  const w = canvas.width;
  const hgt = canvas.height;
  const R = Math.min(w, hgt) / 2 - 34;
  const cx = w / 2;
  const cy = hgt / 2;
  g.clearRect(0, 0, w, hgt);
  g.fillStyle = "#f3f4f6";
  g.beginPath();
  g.arc(cx, cy, R, 0, 2 * Math.PI);
  g.fill();
  if (block) {
    const span = range.hi - range.lo;
    const n = block.theta.length;
    const img = g.getImageData(0, 0, w, hgt);
    const px = img.data;
    for (let i = 0; i < n; i++) {
      const [x, y] = diskXY(block.theta[i], block.phi[i]);
      const v = block.bsdf[i];
      const t = v > 0 ? (Math.log10(v) - range.lo) / span : 0;
      const [r, gg, b] = colour(t);
      const X = Math.round(cx + x * R);
      const Y = Math.round(cy - y * R);
      // A 2x2 dot, written straight into the pixels: tens of thousands of samples stay fast.
      for (let dy = 0; dy < 2; dy++) {
        for (let dx = 0; dx < 2; dx++) {
          const xx = X + dx;
          const yy = Y + dy;
          if (xx < 0 || yy < 0 || xx >= w || yy >= hgt) continue;
          const o = (yy * w + xx) * 4;
          px[o] = r;
          px[o + 1] = gg;
          px[o + 2] = b;
          px[o + 3] = 255;
        }
      }
    }
    g.putImageData(img, 0, 0);
  }
  // Rings at theta_out = 30, 60 and 90 degrees and the phi = 0 / 90 axes.
  const ink = cssVar("--ink", "#1b1f24");
  g.strokeStyle = "rgba(27, 31, 36, 0.45)";
  g.lineWidth = 1;
  for (const th of [30, 60, 90]) {
    g.beginPath();
    g.arc(cx, cy, R * Math.sin((th * Math.PI) / 180), 0, 2 * Math.PI);
    g.stroke();
  }
  g.beginPath();
  g.moveTo(cx - R, cy);
  g.lineTo(cx + R, cy);
  g.moveTo(cx, cy - R);
  g.lineTo(cx, cy + R);
  g.stroke();
  g.fillStyle = ink;
  g.font = "12px system-ui, sans-serif";
  g.textAlign = "left";
  g.textBaseline = "middle";
  g.fillText("0\u00b0", cx + R + 4, cy - 8);
  g.textAlign = "center";
  g.fillText("90\u00b0", cx, cy - R - 10);
  g.textAlign = "right";
  g.fillText("180\u00b0", cx - R - 4, cy - 8);
  g.textAlign = "center";
  g.fillText("270\u00b0", cx, cy + R + 12);
  g.textAlign = "left";
  for (const th of [30, 60]) {
    g.fillText(`${th}\u00b0`, cx + 3, cy - R * Math.sin((th * Math.PI) / 180) + 8);
  }
}

/** Draws the vertical colour bar with a tick and label at every decade. */
export function drawBar(canvas, range) {
  const g = canvas.getContext("2d", { willReadFrequently: true });
  const w = canvas.width;
  const hgt = canvas.height;
  g.clearRect(0, 0, w, hgt);
  const top = 30;
  const bottom = hgt - 24;
  const x0 = 8;
  const bw = 18;
  for (let y = top; y <= bottom; y++) {
    const [r, gg, b] = colour(1 - (y - top) / (bottom - top));
    g.fillStyle = `rgb(${r},${gg},${b})`;
    g.fillRect(x0, y, bw, 1);
  }
  g.strokeStyle = "#1b1f24";
  g.strokeRect(x0 + 0.5, top + 0.5, bw - 1, bottom - top);
  g.fillStyle = cssVar("--ink", "#1b1f24");
  g.font = "12px system-ui, sans-serif";
  g.textBaseline = "middle";
  g.textAlign = "left";
  g.fillText("BSDF, 1/sr", 0, 12);
  const span = range.hi - range.lo;
  const step = span > 8 ? 2 : 1;
  for (let k = range.lo; k <= range.hi; k += step) {
    const y = bottom - ((k - range.lo) / span) * (bottom - top);
    g.beginPath();
    g.moveTo(x0 + bw, y);
    g.lineTo(x0 + bw + 5, y);
    g.stroke();
    g.fillText(`1e${k}`, x0 + bw + 8, y);
  }
}
