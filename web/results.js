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

/** True for a non-empty array of plain objects whose values are all scalars. */
function isRecordList(v) {
  return (
    Array.isArray(v) &&
    v.length > 0 &&
    v.every((x) => x && typeof x === "object" && !Array.isArray(x) && Object.values(x).every((y) => y === null || typeof y !== "object"))
  );
}

/**
 * Flattens nested objects and arrays into dotted keys ("front.alpha_r", "fit.warnings[0].code"),
 * so any parameters or summary read as a two-column table whatever their shape. Lists of flat
 * records (per-incident errors, warnings) are kept aside in `lists` to show as tables.
 */
function flat(obj, prefix = "", out = {}, lists = null) {
  // The model's own parameters before the fit's bookkeeping.
  const first = ["model", "front", "back"];
  const entries = Object.entries(obj ?? {}).sort(
    ([a], [b]) => (first.includes(a) ? first.indexOf(a) : 9) - (first.includes(b) ? first.indexOf(b) : 9),
  );
  for (const [k, v] of entries) {
    const key = prefix ? (Array.isArray(obj) ? `${prefix}[${k}]` : `${prefix}.${k}`) : k;
    if (Array.isArray(v) && v.every((x) => x === null || typeof x !== "object")) out[key] = v.length ? v.join(", ") : "none";
    else if (lists && isRecordList(v)) lists.push([key, v]);
    else if (v && typeof v === "object") flat(v, key, out, lists);
    else out[key] = v;
  }
  return out;
}

/** A record list as a table: one row per record, one column per key (scrolls if wide). */
/** Columns a reader looks for first (the JSON's own key order is alphabetical). */
const FIRST_COLUMNS = ["label", "code", "component", "kind", "theta", "phi", "rel_rms", "log_rms", "hemi_err", "samples"];

function recordTable(name, rows) {
  const keys = [...new Set(rows.flatMap((r) => Object.keys(r)))].sort((a, b) => {
    const ia = FIRST_COLUMNS.indexOf(a);
    const ib = FIRST_COLUMNS.indexOf(b);
    return (ia < 0 ? 99 : ia) - (ib < 0 ? 99 : ib);
  });
  const table = h(
    "table",
    { class: "list records" },
    h("caption", {}, name),
    h("thead", {}, h("tr", {}, keys.map((k) => h("th", { scope: "col" }, k)))),
    h("tbody", {}, rows.map((r) => h("tr", {}, keys.map((k) => h("td", {}, fmtValue(r[k])))))),
  );
  // Focusable, so a keyboard user can scroll it (axe: scrollable-region-focusable).
  return h("div", { class: "scroll", tabindex: 0, role: "region", "aria-label": name }, table);
}

/** An object as a key/value table followed by tables of its record lists. */
function objectView(obj, caption) {
  const lists = [];
  const scalars = flat(obj, "", {}, lists);
  const plain = Object.keys(scalars).length || !lists.length ? kvTable(scalars, caption) : h("h4", {}, caption);
  return [plain, lists.map(([k, rows]) => recordTable(`${caption}: ${k}`, rows))];
}

const RELATIVE = "relative units";

const KIND_NAMES = { walter: "Walter et al. 2007 fit", ward: "Ward et al. data-driven route", compare: "comparison of candidate models" };

/** The model's metadata as labelled fields, in the order a report gives them. */
function modelFacts(m) {
  const p = m.provenance ?? {};
  const facts = {
    Model: m.id,
    Kind: KIND_NAMES[m.kind] ?? m.kind,
    "Scans": scansOf(m).join(", ") || "\u2013",
    "Values in": m.units === RELATIVE ? `${RELATIVE} (raw detector signal, not calibrated to 1/sr)` : m.units,
    "Model file": m.storage_bytes === null ? "\u2013" : `${fmtBytes(m.storage_bytes)} (${m.storage_bytes.toLocaleString("en")} bytes)`,
    "Compute time": m.seconds === null ? "\u2013" : fmtDuration(m.seconds),
    Created: m.created_at,
  };
  if (p.job !== null && p.job !== undefined) facts.Job = p.job;
  if (p.seed !== null && p.seed !== undefined) facts.Seed = p.seed;
  if (p.options && Object.keys(p.options).length) facts.Options = JSON.stringify(p.options);
  facts["goniod"] = `${p.goniod_version ?? "?"} (${p.git_hash ?? "?"})`;
  return facts;
}

/** How much worse the kept XML may be than the best candidate before the reader is told. */
const FAR_LESS_ACCURATE = 2;

/**
 * The chooser's verdicts on a comparison: the most accurate candidate, the smallest on the
 * storage front, and the XML candidate the job kept as its model.
 */
function verdicts(c, kept) {
  const out = new Map();
  const add = (label, v) => out.set(label, [...(out.get(label) ?? []), v]);
  const ok = (c.candidates ?? []).filter((r) => Number.isFinite(r.error?.rel_rms));
  const best = ok.reduce((a, r) => (!a || r.error.rel_rms < a.error.rel_rms ? r : a), null);
  if (best) add(best.label, "most accurate");
  const front = (c.candidates ?? []).filter((r) => (c.pareto_storage ?? []).includes(r.label));
  const smallest = front.reduce((a, r) => (!a || r.bytes < a.bytes ? r : a), null);
  if (smallest && smallest !== best) add(smallest.label, "smallest on the accuracy/storage front");
  if (kept) add(kept, "kept as this model's XML");
  return { out, best };
}

/** What a comparison says besides its candidates: the data, the fronts, the truth used. */
function comparisonFacts(c) {
  const out = {};
  for (const [k, v] of Object.entries(c ?? {})) if (k !== "candidates") out[k] = v;
  return out;
}

/** A number or "–", for table cells of the candidate table. */
function cell(v, fmt = fmtValue) {
  return v === null || v === undefined ? "\u2013" : fmt(v);
}

/** A candidate's model file as a download from its job's report, when the job kept it. */
function candidateFile(r, job, files) {
  if (!r.file || !job) return "\u2013";
  const f = files.find((x) => x.name === r.file);
  if (!f) return "\u2013";
  const base = r.file.replace(/^models\//, "");
  return h("a", { href: f.url, download: base, class: "candidate-file", "data-label": r.label }, `${base} (${fmtBytes(f.bytes)})`);
}

/**
 * The comparison's candidates (a compare job's summary) as one table, most accurate first;
 * `files` is the job's report index, for the candidates' model files.
 */
function candidatesTable(c, kept, job, files = []) {
  const { out: verdict, best } = verdicts(c, kept);
  const list = [...(c.candidates ?? [])].sort(
    (a, b) => (a.error?.rel_rms ?? Infinity) - (b.error?.rel_rms ?? Infinity),
  );
  const cols = [
    ["Candidate", (r) => r.label],
    ["Method", (r) => r.method],
    ["Format", (r) => r.format],
    ["Resolution", (r) => cell(r.resolution)],
    ["Rel. RMS error", (r) => cell(r.error?.rel_rms)],
    ["Log RMS error", (r) => cell(r.error?.log_rms)],
    ["Error vs truth", (r) => cell(typeof r.truth_error === "object" && r.truth_error ? r.truth_error.rel_rms : r.truth_error)],
    ["Storage", (r) => cell(r.bytes, fmtBytes)],
    ["Time", (r) => cell(r.seconds, fmtDuration)],
    ["Verdict", (r) => (verdict.get(r.label) ?? []).join("; ")],
    ["Model file", (r) => candidateFile(r, job, files)],
  ];
  const keptRow = (c.candidates ?? []).find((r) => r.label === kept);
  const far = best && keptRow && best !== keptRow && keptRow.error?.rel_rms > FAR_LESS_ACCURATE * best.error.rel_rms;
  const notice = far
    ? h(
        "p",
        { class: "msg", "data-kind": "error", id: "kept-notice", role: "note" },
        `This model keeps ${kept} (relative RMS error ${fmtValue(keptRow.error.rel_rms)}), the most accurate XML candidate, ` +
          `but ${best.label} is far more accurate (${fmtValue(best.error.rel_rms)}): use it where a renderer accepts it.`,
      )
    : null;
  const table = h(
    "table",
    { class: "list", id: "candidates" },
    h("caption", {}, "Candidates of the comparison, most accurate first"),
    h("thead", {}, h("tr", {}, cols.map(([name]) => h("th", { scope: "col" }, name)))),
    h(
      "tbody",
      {},
      list.map((r) => h("tr", {}, cols.map(([, f], i) => (i === 0 ? h("th", { scope: "row" }, f(r)) : h("td", {}, f(r)))))),
    ),
  );
  return [notice, table];
}

/**
 * A compare job's report (GET /api/jobs/{job}/report): its SVG charts shown as images (same
 * origin, so the page's CSP allows them) and every file as a download.
 */
async function showReport(m, links) {
  const job = m.provenance?.job;
  if (m.kind !== "compare" || !job) return;
  let report;
  try {
    report = await api.get(`/api/jobs/${job}/report`);
  } catch (e) {
    fill($("#model-charts"), h("p", { class: "msg", "data-kind": "error" }, `Report not available: ${e.describe ? e.describe() : e}`));
    return;
  }
  const svgs = report.files.filter((f) => f.content_type.startsWith("image/svg"));
  fill(
    $("#model-charts"),
    svgs.length
      ? [
          h("h4", {}, "Charts"),
          h(
            "div",
            { class: "charts" },
            svgs.map((f) => h("figure", {}, h("img", { src: f.url, alt: `Chart ${f.name.replace(/\.svg$/, "").replace(/_/g, " ")}` }), h("figcaption", {}, f.name))),
          ),
        ]
      : null,
  );
  // The candidates' model files are in the candidate table, each on its row.
  for (const f of report.files.filter((x) => !x.name.startsWith("models/"))) {
    links.push(h("li", {}, h("a", { href: f.url, download: f.name, class: "report-file" }, `report: ${f.name}`), ` (${fmtBytes(f.bytes)})`));
  }
  return report;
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
  const what = m.kind === "compare" ? "comparison" : `${m.kind} fit`;
  head.textContent = `Model ${m.id}: ${what} of scan ${scansOf(m).join(", ")}`;
  const isCompare = m.kind === "compare" && Array.isArray(m.summary?.candidates);
  fill(
    $("#model-params"),
    kvTable(modelFacts(m), "Model"),
    m.units === RELATIVE
      ? h("p", { class: "msg", "data-kind": "info", id: "relative-notice" }, "Values are in relative units: errors are relative numbers, hemispherical figures are not reflectances.")
      : null,
    m.parameters ? objectView(m.parameters, "Parameters") : null,
    m.summary && !isCompare ? objectView(m.summary, "Summary") : null,
    isCompare ? objectView(comparisonFacts(m.summary), "Comparison") : null,
    !m.parameters && !m.summary ? h("p", {}, "No parameters or summary stored.") : null,
  );
  // A compare model's metrics carry its report files' text (served under the report); the
  // rest are its figures.
  const metrics = { ...(m.metrics ?? {}) };
  delete metrics.report_files;
  fill($("#model-metrics"), objectView(metrics, "Error metrics"));
  fill($("#model-wide"), isCompare ? candidatesTable(m.summary, m.metrics?.xml_candidate) : null);
  fill($("#model-charts"));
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
  const links = [];
  const report = await showReport(m, links);
  if (openId !== id) return;
  if (isCompare && report) {
    fill($("#model-wide"), candidatesTable(m.summary, m.metrics?.xml_candidate, m.provenance?.job, report.files));
  }
  // The scan's measurement files, as `goniod export` writes them.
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

