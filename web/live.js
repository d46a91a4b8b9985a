// Live scan view: progress with ETA, state, pause/resume/abort, the interruptions log and the
// hemisphere plot of the samples arriving. Scan events from /api/events drive it; each event for
// the shown scan fetches only the segments committed since the last fetch.

import * as api from "./api.js";
import { $, h, fill, say, fmtDuration } from "./dom.js";
import { drawDisk, drawBar, logRange } from "./hemisphere.js";

let ctx;
/** Scans by id (the JSON of GET /api/scans/{id}). */
const scans = new Map();
let selected = null;
/** Samples of the selected scan: blocks by index, and the next segment to ask for. */
let data = { scan: null, next: 0, blocks: new Map() };
let fetching = false;
let lastFetch = 0;
let again = false;
let lastState = null;

const FINAL = new Set(["done", "aborted", "failed"]);
const ACTIVE = new Set(["queued", "running", "pausing", "paused", "suspended", "stopping"]);

function label(s) {
  return `Scan ${s.id} \u2013 ${s.material} (${s.state})`;
}

function renderSelect() {
  const sel = $("#live-scan");
  const ids = [...scans.keys()].sort((a, b) => b - a);
  fill(
    sel,
    ids.length ? ids.map((id) => h("option", { value: id, selected: id === selected }, label(scans.get(id)))) : h("option", { value: "" }, "no scans yet"),
  );
  sel.disabled = !ids.length;
}

function renderInfo() {
  const s = scans.get(selected);
  const info = $("#live-info");
  const bar = $("#live-progress");
  if (!s) {
    fill(info, h("dt", {}, "Scan"), h("dd", {}, "none selected"));
    bar.value = 0;
    $("#live-progress-text").textContent = "";
    for (const id of ["#live-pause", "#live-resume", "#live-abort"]) $(id).disabled = true;
    return;
  }
  const p = s.progress;
  const frac = p.total > 0 ? Math.min(1, p.done / p.total) : s.state === "done" ? 1 : 0;
  fill(
    info,
    h("dt", {}, "Material"), h("dd", {}, s.material),
    h("dt", {}, "State"), h("dd", {}, h("span", { class: "state", "data-state": s.state, id: "live-state" }, s.state)),
    s.state_reason ? [h("dt", {}, "Why"), h("dd", {}, s.state_reason)] : null,
    h("dt", {}, "Time left"), h("dd", { class: "num", id: "live-eta" }, FINAL.has(s.state) ? "\u2013" : fmtDuration(p.eta_s)),
    h("dt", {}, "Started"), h("dd", {}, s.started_at ?? "not yet"),
    h("dt", {}, "Finished"), h("dd", {}, s.finished_at ?? "\u2013"),
    h("dt", {}, "Operator"), h("dd", {}, s.provenance?.operator ?? "\u2013"),
  );
  bar.value = frac;
  bar.setAttribute("aria-valuetext", `${Math.round(frac * 100)} percent, ${p.done} of ${p.total} samples`);
  $("#live-progress-text").textContent = `${p.done.toLocaleString("en")} / ${p.total.toLocaleString("en")} samples (${Math.round(frac * 100)}%)`;
  $("#live-pause").disabled = !["running", "suspended"].includes(s.state);
  $("#live-resume").disabled = !["paused", "pausing", "suspended", "aborted", "failed"].includes(s.state);
  $("#live-abort").disabled = !["queued", "running", "pausing", "paused", "suspended"].includes(s.state);
  $("#live-resume").textContent = ["aborted", "failed"].includes(s.state) ? "Continue" : "Resume";
}

async function loadInterruptions() {
  const box = $("#live-interruptions");
  if (!selected) {
    fill(box);
    return;
  }
  let list;
  try {
    list = await api.get(`/api/scans/${selected}/interruptions`);
  } catch (e) {
    fill(box, h("p", { class: "msg", "data-kind": "error" }, e.describe()));
    return;
  }
  if (!list.length) {
    fill(box, h("p", { id: "live-no-interruptions" }, "None so far."));
    return;
  }
  fill(
    box,
    h(
      "table",
      { class: "list", id: "live-interruption-table" },
      h("caption", { class: "vh" }, "Interruptions of this scan, oldest first"),
      h("thead", {}, h("tr", {}, ["Kind", "Segment", "Message", "From", "Until"].map((c) => h("th", { scope: "col" }, c)))),
      h(
        "tbody",
        {},
        list.map((i) =>
          h("tr", {}, h("td", {}, i.kind), h("td", { class: "num" }, i.seg_index ?? "\u2013"), h("td", {}, i.message), h("td", {}, i.started_at), h("td", {}, i.ended_at ?? "ongoing")),
        ),
      ),
    ),
  );
}

function blockName(b) {
  return `\u03b8i ${b.incident.theta}\u00b0, \u03c6i ${b.incident.phi}\u00b0 \u2013 ${b.hemisphere}`;
}

function renderPlot() {
  const sel = $("#plot-block");
  const keep = sel.value;
  const keys = [...data.blocks.keys()].sort((a, b) => a - b);
  fill(
    sel,
    h("option", { value: "latest" }, "latest (follow the scan)"),
    keys.map((k) => h("option", { value: k }, blockName(data.blocks.get(k)))),
  );
  sel.value = keep === "latest" || data.blocks.has(Number(keep)) ? keep : "latest";
  const key = sel.value === "latest" ? keys[keys.length - 1] : Number(sel.value);
  const block = data.blocks.get(key);
  const range = logRange(block ? block.bsdf : []);
  const disk = $("#plot-disk");
  drawDisk(disk, block, range);
  const bar = $("#plot-bar");
  drawBar(bar, range);
  bar.setAttribute("aria-label", `Colour bar: BSDF in 1/sr on a log scale, from 1e${range.lo} (dark purple) to 1e${range.hi} (yellow)`);
  const total = [...data.blocks.values()].reduce((n, b) => n + b.theta.length, 0);
  disk.dataset.samples = String(block ? block.theta.length : 0);
  disk.dataset.total = String(total);
  disk.setAttribute(
    "aria-label",
    block
      ? `Hemisphere plot: ${block.theta.length} samples for ${blockName(block)}; colour from 1e${range.lo} to 1e${range.hi} per steradian (${total} samples in the scan so far)`
      : "Hemisphere plot: no samples yet",
  );
}

/** Fetches the segments committed since the last fetch; coalesces calls made meanwhile. */
async function loadSamples() {
  if (fetching) {
    again = true;
    return;
  }
  const scan = selected;
  if (!scan) return;
  fetching = true;
  // Progress events come many times a second; one request per ~300 ms is plenty for a plot.
  const wait = lastFetch + 300 - Date.now();
  if (wait > 0) await new Promise((r) => setTimeout(r, wait));
  lastFetch = Date.now();
  try {
    if (data.scan !== scan) data = { scan, next: 0, blocks: new Map() };
    for (;;) {
      const page = await api.get(`/api/scans/${scan}/samples?since=${data.next}`);
      if (data.scan !== scan || selected !== scan) break;
      for (const seg of page.segments) {
        let b = data.blocks.get(seg.block);
        if (!b) {
          b = { incident: seg.incident, hemisphere: seg.hemisphere, theta: [], phi: [], bsdf: [] };
          data.blocks.set(seg.block, b);
        }
        for (let i = 0; i < seg.theta.length; i++) {
          b.theta.push(seg.theta[i]);
          b.phi.push(seg.phi[i]);
          b.bsdf.push(seg.bsdf[i]);
        }
      }
      data.next = page.next;
      if (!page.more) break;
    }
    renderPlot();
  } catch (e) {
    say($("#live-msg"), "error", `Samples could not be read: ${e.describe ? e.describe() : e}`);
  } finally {
    fetching = false;
  }
  if (again) {
    again = false;
    loadSamples();
  }
}

function select(id) {
  selected = id;
  lastState = scans.get(id)?.state ?? null;
  data = { scan: null, next: 0, blocks: new Map() };
  $("#plot-block").value = "latest";
  renderSelect();
  renderInfo();
  renderPlot();
  loadInterruptions();
  loadSamples();
}

export async function refresh() {
  try {
    const list = await api.get("/api/scans");
    scans.clear();
    for (const s of list) scans.set(s.id, s);
  } catch (e) {
    say($("#live-msg"), "error", e.describe ? e.describe() : String(e));
    return;
  }
  if (!scans.has(selected)) {
    // Prefer the scan being measured, else the newest.
    const ids = [...scans.keys()].sort((a, b) => b - a);
    selected = ids.find((id) => ACTIVE.has(scans.get(id).state)) ?? ids[0] ?? null;
    data = { scan: null, next: 0, blocks: new Map() };
  }
  renderSelect();
  renderInfo();
  loadInterruptions();
  loadSamples();
  ctx.bus.dispatchEvent(new CustomEvent("scans-changed", { detail: [...scans.values()] }));
}

/** Scan states that change by themselves (the engine moves them on), so the page rereads. */
const MOVING = new Set(["queued", "running", "pausing", "suspended", "stopping"]);

/** True while a known scan can change without the operator acting. */
export function busy() {
  for (const s of scans.values()) if (MOVING.has(s.state)) return true;
  return false;
}

export function onScan(v) {
  const known = scans.has(v.id);
  scans.set(v.id, v);
  if (!selected) selected = v.id;
  renderSelect();
  if (v.id === selected) {
    renderInfo();
    loadSamples();
    if (v.state !== lastState) {
      lastState = v.state;
      loadInterruptions();
    }
  }
  if (!known || FINAL.has(v.state)) {
    ctx.bus.dispatchEvent(new CustomEvent("scans-changed", { detail: [...scans.values()] }));
  }
}

async function command(verb, body) {
  const msg = $("#live-msg");
  if (!selected) return;
  try {
    const v = await api.post(`/api/scans/${selected}/${verb}`, body);
    onScan(v);
    say(msg, "ok", `Scan ${selected}: ${verb} requested; now ${v.state}.`);
  } catch (e) {
    say(msg, "error", `Scan ${selected}: ${verb} refused: ${e.describe ? e.describe() : e}`);
  }
  loadInterruptions();
}

/**
 * Transitional states (pausing, stopping, queued) can settle without an event from the daemon
 * (the engine publishes on progress, and a paused scan makes none), so while the shown scan is
 * in one, it is read again every second.
 */
const SETTLING = new Set(["queued", "pausing", "stopping"]);

async function settle() {
  const s = scans.get(selected);
  if (!s || !SETTLING.has(s.state) || document.visibilityState === "hidden") return;
  try {
    const v = await api.get(`/api/scans/${s.id}`);
    if (v.state !== s.state || v.progress.done !== s.progress.done) onScan(v);
  } catch {
    // The next tick or event tries again.
  }
}

export function init(c) {
  ctx = c;
  setInterval(settle, 1000);
  $("#live-scan").addEventListener("change", (e) => select(Number(e.target.value)));
  $("#plot-block").addEventListener("change", () => renderPlot());
  $("#live-pause").addEventListener("click", () => command("pause"));
  $("#live-resume").addEventListener("click", () => command("resume"));
  $("#live-abort").addEventListener("click", () => {
    const reason = $("#live-reason").value.trim();
    command("abort", reason ? { reason } : {});
  });
  ctx.bus.addEventListener("scan-started", async (e) => {
    await refresh();
    select(e.detail);
    ctx.show("live", { focus: true });
  });
  ctx.bus.addEventListener("open-scan", (e) => {
    select(e.detail);
    ctx.show("live", { focus: true });
  });
  renderInfo();
  renderPlot();
}
