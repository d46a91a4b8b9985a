// Results panel: every model with its parameters or summary, error metrics, storage and time,
// the comparison charts when a model carries them, and downloads (XML, PARAMS.json, the scan's
// pab-opto files).

import * as api from "./api.js";
import { $, h, fill, fmtBytes, fmtDuration, fmtValue, kvTable } from "./dom.js";

let ctx;
let models = [];
let openId = null;
let paramsUrl = null;

function scansOf(m) {
  const s = m.provenance?.scans;
  return Array.isArray(s) ? s : [];
}

function renderTable() {
  const list = [...models].sort((a, b) => b.id - a.id);
  fill(
    $("#model-table tbody"),
    list.length
      ? list.map((m) =>
          h(
            "tr",
            { id: `model-row-${m.id}` },
            h("th", { scope: "row" }, `Model ${m.id}`),
            h("td", {}, m.kind),
            h("td", {}, scansOf(m).join(", ")),
            h("td", { class: "num" }, m.storage_bytes === null ? "\u2013" : fmtBytes(m.storage_bytes)),
            h("td", { class: "num" }, m.seconds === null ? "\u2013" : fmtDuration(m.seconds)),
            h("td", {}, m.created_at),
            h("td", {}, h("button", { type: "button", onclick: () => open(m.id), "aria-label": `Open model ${m.id}` }, "Open")),
          ),
        )
      : h("tr", {}, h("td", { colspan: 7 }, "No models yet: start a job on a scan under Jobs.")),
  );
}

/**
 * Flattens nested objects and arrays into dotted keys ("front.alpha_r", "fit.warnings[0].code"),
 * so any parameters or summary read as a two-column table whatever their shape.
 */
function flat(obj, prefix = "", out = {}) {
  // The model's own parameters before the fit's bookkeeping.
  const first = ["model", "front", "back"];
  const entries = Object.entries(obj ?? {}).sort(
    ([a], [b]) => (first.includes(a) ? first.indexOf(a) : 9) - (first.includes(b) ? first.indexOf(b) : 9),
  );
  for (const [k, v] of entries) {
    const key = prefix ? (Array.isArray(obj) ? `${prefix}[${k}]` : `${prefix}.${k}`) : k;
    if (Array.isArray(v) && v.every((x) => x === null || typeof x !== "object")) out[key] = v.join(", ");
    else if (v && typeof v === "object") flat(v, key, out);
    else out[key] = v;
  }
  return out;
}

/** Charts a model may carry (the comparison job's SVGs): `charts` as URLs or inline SVG text. */
function charts(m) {
  const found = [];
  const src = m.summary?.charts ?? m.metrics?.charts ?? m.charts;
  const add = (name, c) => {
    if (typeof c !== "string") return;
    if (c.trimStart().startsWith("<svg") || c.trimStart().startsWith("<?xml")) {
      found.push({ name, url: URL.createObjectURL(new Blob([c], { type: "image/svg+xml" })) });
    } else if (c.startsWith("/api/")) found.push({ name, url: c });
  };
  if (Array.isArray(src)) src.forEach((c, i) => add(typeof c === "object" ? c.name ?? `chart ${i + 1}` : `chart ${i + 1}`, typeof c === "object" ? c.url ?? c.svg : c));
  else if (src && typeof src === "object") for (const [k, v] of Object.entries(src)) add(k, v);
  return found;
}

async function open(id) {
  openId = id;
  const box = $("#model-detail");
  let m;
  try {
    m = await api.get(`/api/models/${id}`);
  } catch (e) {
    box.hidden = false;
    fill($("#model-params"), h("p", { class: "msg", "data-kind": "error" }, e.describe()));
    return;
  }
  ctx.show("results");
  box.hidden = false;
  const head = $("#h-model");
  head.textContent = `Model ${m.id}: ${m.kind} fit of scan ${scansOf(m).join(", ")}`;
  fill(
    $("#model-params"),
    m.parameters ? kvTable(flat(m.parameters), "Parameters") : null,
    m.summary ? kvTable(flat(m.summary), "Summary") : null,
    !m.parameters && !m.summary ? h("p", {}, "No parameters or summary stored.") : null,
  );
  fill(
    $("#model-metrics"),
    kvTable(flat(m.metrics), "Error metrics"),
    kvTable(
      {
        Storage: m.storage_bytes === null ? "\u2013" : `${fmtBytes(m.storage_bytes)} (${m.storage_bytes.toLocaleString("en")} bytes)`,
        "Compute time": m.seconds === null ? "\u2013" : `${fmtValue(m.seconds)} s`,
        Created: m.created_at,
      },
      "Cost",
    ),
  );
  const cs = charts(m);
  fill(
    $("#model-charts"),
    cs.length ? [h("h4", {}, "Charts"), h("div", { class: "charts" }, cs.map((c) => h("figure", {}, h("img", { src: c.url, alt: c.name }), h("figcaption", {}, c.name))))] : null,
  );
  $("#model-provenance").textContent = JSON.stringify(m.provenance, null, 2);
  const dl = $("#model-downloads");
  const items = [];
  if (m.storage_bytes !== null) {
    items.push(h("li", {}, h("a", { href: `/api/models/${m.id}/xml`, download: `model-${m.id}.xml`, id: "download-xml" }, `LBNL XML (model-${m.id}.xml)`)));
  }
  if (paramsUrl) URL.revokeObjectURL(paramsUrl);
  paramsUrl = null;
  if (m.parameters) {
    paramsUrl = URL.createObjectURL(new Blob([JSON.stringify(m.parameters, null, 2) + "\n"], { type: "application/json" }));
    items.push(h("li", {}, h("a", { href: paramsUrl, download: `model-${m.id}-PARAMS.json`, id: "download-params" }, "PARAMS.json")));
  }
  fill(dl, items, h("li", { id: "pabopto-pending" }, "pab-opto files: loading\u2026"));
  head.focus();
  // The scan's measurement files, as `goniod export` writes them.
  const links = [];
  for (const s of scansOf(m)) {
    try {
      const files = await api.get(`/api/scans/${s}/files`);
      for (const f of files) {
        links.push(
          h("li", {}, h("a", { href: `/api/scans/${s}/files/${encodeURIComponent(f.name)}`, download: f.name, class: "pabopto" }, `scan ${s}: ${f.name}`), ` (${fmtBytes(f.bytes)})`),
        );
      }
    } catch (e) {
      links.push(h("li", {}, `scan ${s}: files not available (${e.describe ? e.describe() : e})`));
    }
  }
  if (openId !== id) return;
  $("#pabopto-pending")?.remove();
  dl.append(...(links.length ? links : [h("li", {}, "no pab-opto files")]));
}

export async function refresh() {
  try {
    models = await api.get("/api/models");
    renderTable();
  } catch (e) {
    fill($("#model-table tbody"), h("tr", {}, h("td", { colspan: 7 }, e.describe ? e.describe() : String(e))));
  }
}

export function init(c) {
  ctx = c;
  ctx.bus.addEventListener("models-changed", () => refresh());
  ctx.bus.addEventListener("open-model", async (e) => {
    await refresh();
    await open(e.detail);
  });
  renderTable();
}

