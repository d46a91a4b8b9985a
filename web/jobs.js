// Jobs panel: the fit queue with states and progress, and a form to start a Walter, Ward or
// compare job on a scan.

import * as api from "./api.js";
import { $, h, fill, say } from "./dom.js";

let ctx;
const jobs = new Map();
let scanList = [];

function renderScans() {
  const sel = $("#job-scan");
  const keep = sel.value;
  const list = [...scanList].sort((a, b) => b.id - a.id);
  fill(
    sel,
    list.length
      ? list.map((s) => h("option", { value: s.id }, `Scan ${s.id} \u2013 ${s.material} (${s.state})`))
      : h("option", { value: "" }, "no scans yet"),
  );
  if (list.some((s) => String(s.id) === keep)) sel.value = keep;
  else {
    const done = list.find((s) => s.state === "done");
    if (done) sel.value = String(done.id);
  }
}

/** A running (or failed) job's stage as one line: "tree: 1 of 2 components, 14 s". */
function stageText(j) {
  const s = j.stage;
  if (!s || !s.name) return "";
  const secs = Number.isFinite(s.seconds) ? `${Math.round(s.seconds)} s` : "";
  return [s.name, [s.detail, secs].filter(Boolean).join(", ")].filter(Boolean).join(": ");
}

function row(j) {
  const pct = Math.round((j.progress ?? 0) * 100);
  const stage = stageText(j);
  return h(
    "tr",
    { id: `job-${j.id}`, "data-state": j.state },
    h("th", { scope: "row" }, `Job ${j.id}`),
    h("td", {}, j.kind),
    h("td", {}, j.scans.join(", ")),
    h("td", {}, h("span", { class: "state", "data-state": j.state }, j.state)),
    h(
      "td",
      {},
      h("progress", {
        max: 1,
        value: j.progress ?? 0,
        "aria-label": `Job ${j.id} progress`,
        "aria-valuetext": stage ? `${pct} percent, ${stage}` : `${pct} percent`,
      }),
      ` ${pct}%`,
      stage ? h("span", { class: "stage", id: `job-${j.id}-stage`, "data-stage": j.stage.name }, ` ${stage}`) : null,
    ),
    h("td", { class: "num" }, j.attempts),
    h("td", { class: "err" }, j.error ?? ""),
    h(
      "td",
      {},
      j.model
        ? h(
            "button",
            {
              type: "button",
              class: "open-result",
              "data-model": j.model,
              onclick: () => ctx.bus.dispatchEvent(new CustomEvent("open-model", { detail: j.model })),
            },
            `Open model ${j.model}`,
          )
        : "\u2013",
    ),
  );
}

function render() {
  const list = [...jobs.values()].sort((a, b) => b.id - a.id);
  fill($("#job-table tbody"), list.length ? list.map(row) : h("tr", {}, h("td", { colspan: 8 }, "No jobs yet.")));
}

const FINAL = new Set(["done", "failed"]);

/**
 * Keeps the newer of two views of one job. A job never leaves `done` or `failed`, so a view
 * that is not final arriving after a final one (a REST answer overtaken by the job's event) is
 * stale and dropped.
 */
function merge(j) {
  const prev = jobs.get(j.id);
  if (prev && FINAL.has(prev.state) && !FINAL.has(j.state)) return prev;
  jobs.set(j.id, j);
  return j;
}

/** True while a job is queued or running, so the page rereads the queue. */
export function busy() {
  for (const j of jobs.values()) if (!FINAL.has(j.state)) return true;
  return false;
}

export async function refresh() {
  try {
    const list = await api.get("/api/jobs");
    const seen = new Set(list.map((j) => j.id));
    for (const id of [...jobs.keys()]) if (!seen.has(id)) jobs.delete(id);
    const before = new Map([...jobs].map(([id, j]) => [id, j.state]));
    for (const j of list) merge(j);
    render();
    for (const [id, j] of jobs) {
      if (j.state === "done" && before.has(id) && before.get(id) !== "done") {
        ctx.bus.dispatchEvent(new CustomEvent("models-changed"));
        break;
      }
    }
  } catch (e) {
    say($("#job-msg"), "error", e.describe ? e.describe() : String(e));
  }
}

export function onJob(v) {
  const prev = jobs.get(v.id);
  const j = merge(v);
  render();
  if (j.state === "done" && prev?.state !== "done") ctx.bus.dispatchEvent(new CustomEvent("models-changed"));
}

async function start() {
  const msg = $("#job-msg");
  const scan = Number($("#job-scan").value);
  const opts = $("#job-options");
  opts.removeAttribute("aria-invalid");
  if (!scan) {
    say(msg, "error", "Scan: choose a scan first (measure one under New scan).");
    return;
  }
  let options = {};
  const text = opts.value.trim();
  if (text) {
    try {
      options = JSON.parse(text);
    } catch (e) {
      opts.setAttribute("aria-invalid", "true");
      say(msg, "error", `Options: not JSON (${e.message}).`);
      opts.focus();
      return;
    }
    if (!options || typeof options !== "object" || Array.isArray(options)) {
      opts.setAttribute("aria-invalid", "true");
      say(msg, "error", "Options: must be a JSON object such as {} or {\"restarts\": 4}.");
      return;
    }
  }
  const kind = $("#job-kind").value;
  try {
    const created = await api.post("/api/jobs", { scan, kind, options });
    const notes = (created.warnings || []).join(" ");
    say(msg, "ok", `Job ${created.id} (${kind} on scan ${scan}) queued.${notes ? " " + notes : ""}`);
    const j = await api.get(`/api/jobs/${created.id}`);
    onJob(j);
  } catch (e) {
    if (e.field?.startsWith("options")) opts.setAttribute("aria-invalid", "true");
    say(msg, "error", `The job was not started: ${e.describe ? e.describe() : e}`);
  }
}

export function init(c) {
  ctx = c;
  $("#job-form").addEventListener("submit", (e) => {
    e.preventDefault();
    start();
  });
  ctx.bus.addEventListener("scans-changed", (e) => {
    scanList = e.detail;
    renderScans();
  });
  renderScans();
  render();
}
