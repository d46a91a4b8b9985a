// New scan panel: a plan from form fields or pasted TOML/JSON, checked by the daemon's dry run
// (POST /api/plans/check) before Start is offered. Start is enabled only for the exact plan that
// passed: any edit disables it again until the next check.

import * as api from "./api.js";
import { $, h, fill, say, fmtDuration, fmtBytes } from "./dom.js";

let ctx;
/** The plan (JSON) that passed the last check, or null. */
let checked = null;

class FormError extends Error {
  constructor(input, message) {
    super(message);
    this.input = input;
  }
}

function numberList(input, name) {
  const parts = input.value.split(/[\s,;]+/).filter((s) => s.length);
  if (!parts.length) throw new FormError(input, `${name}: give at least one angle`);
  return parts.map((s) => {
    const x = Number(s);
    if (!Number.isFinite(x)) throw new FormError(input, `${name}: \u201c${s}\u201d is not a number`);
    return x;
  });
}

function number(input, name) {
  const x = input.valueAsNumber;
  if (!Number.isFinite(x)) throw new FormError(input, `${name}: enter a number`);
  return x;
}

function mode() {
  return document.querySelector('input[name="plan-mode"]:checked')?.value ?? "form";
}

/** The plan the form fields describe (the JSON that POST /api/plans/check takes). */
function planFromForm() {
  const hemispheres = [];
  if ($("#p-refl").checked) hemispheres.push("reflection");
  if ($("#p-trans").checked) hemispheres.push("transmission");
  const rangeText = $("#p-range").value.trim().toLowerCase();
  let range;
  if (rangeText === "" || rangeText === "auto") range = "auto";
  else if (/^\d+$/.test(rangeText) && Number(rangeText) <= 255) range = Number(rangeText);
  else throw new FormError($("#p-range"), "Detector range: \u201cauto\u201d or an index 0\u2013255");
  return {
    incident: { theta: numberList($("#p-theta"), "Incident \u03b8"), phi: numberList($("#p-phi"), "Incident \u03c6") },
    hemispheres,
    path_spacing_deg: number($("#p-spacing"), "Path spacing"),
    step_deg: number($("#p-step"), "Step along a path"),
    theta_out_max_deg: number($("#p-thmax"), "Largest outgoing \u03b8"),
    peak: $("#p-peak").checked
      ? { radius_deg: number($("#p-peak-r"), "Peak patch radius"), step_deg: number($("#p-peak-s"), "Peak patch step") }
      : null,
    detector: { range, integration_ms: number($("#p-int"), "Integration time") },
  };
}

async function currentPlan() {
  if (mode() === "form") return planFromForm();
  const text = $("#plan-text").value;
  if (!text.trim()) throw new FormError($("#plan-text"), "Paste a plan (TOML or JSON) first");
  // The daemon parses it with the command line's parser, so TOML means what a file would.
  return api.postText("/api/plans/parse", text);
}

function clearInvalid() {
  for (const el of document.querySelectorAll("#scan-form [aria-invalid]")) {
    el.removeAttribute("aria-invalid");
  }
}

/** Marks the form input a violation's field path belongs to (form mode only). */
function markField(path) {
  if (mode() !== "form") {
    $("#plan-text").setAttribute("aria-invalid", "true");
    return;
  }
  const bare = path.replace(/^plan\./, "");
  for (const el of document.querySelectorAll("#scan-form [data-field]")) {
    const f = el.dataset.field;
    if (bare === f || bare.startsWith(`${f}[`) || bare.startsWith(`${f}.`) || (f === "incident.theta" && /^incident\[\d+\]\.theta/.test(bare)) || (f === "incident.phi" && /^incident\[\d+\]\.phi/.test(bare))) {
      el.setAttribute("aria-invalid", "true");
    }
  }
}

function showViolations(list, heading) {
  const box = $("#plan-violations");
  if (!list.length) {
    fill(box);
    return;
  }
  fill(
    box,
    h(
      "div",
      { class: "violations", role: "alert" },
      h("h4", {}, heading),
      h("ul", {}, list.map((v) => h("li", {}, v.field ? [h("code", {}, v.field), ": "] : null, v.message))),
    ),
  );
  for (const v of list) if (v.field) markField(v.field);
}

/** Start is offered only for a checked plan and a material name. */
function syncStart() {
  $("#scan-start").disabled = !(checked && $("#material").value.trim());
}

function invalidate() {
  checked = null;
  syncStart();
}

async function check() {
  invalidate();
  clearInvalid();
  const msg = $("#plan-msg");
  const figs = $("#plan-figures");
  figs.hidden = true;
  showViolations([]);
  say(msg, "info", "Checking\u2026");
  let plan;
  try {
    plan = await currentPlan();
  } catch (e) {
    if (e instanceof FormError) {
      e.input.setAttribute("aria-invalid", "true");
      say(msg, "error", "The plan was rejected before the dry run.");
      showViolations([{ field: null, message: e.message }], "Fix this field:");
      e.input.focus();
      return;
    }
    say(msg, "error", "The plan text could not be read.");
    showViolations([{ field: e.field ?? null, message: e.message }], "The daemon could not parse it:");
    return;
  }
  let report;
  try {
    report = await api.post("/api/plans/check", plan);
  } catch (e) {
    say(msg, "error", "The plan was rejected.");
    showViolations([{ field: e.field ?? null, message: e.describe ? e.describe() : String(e) }], "The daemon did not accept this plan:");
    return;
  }
  if (report.violations.length) {
    say(msg, "error", `The plan was rejected: ${report.violations.length} limit violation${report.violations.length > 1 ? "s" : ""}. Nothing will move.`);
    showViolations(report.violations, "Limit violations (field: problem)");
    return;
  }
  fill(
    figs,
    h("dt", {}, "Points"), h("dd", { class: "num", id: "plan-points" }, report.points.toLocaleString("en")),
    h("dt", {}, "Estimated time"), h("dd", { class: "num", id: "plan-eta" }, fmtDuration(report.duration_s)),
    h("dt", {}, "Database growth"), h("dd", { class: "num", id: "plan-bytes" }, fmtBytes(report.bytes)),
  );
  figs.hidden = false;
  checked = plan;
  syncStart();
  say(msg, "ok", $("#material").value.trim() ? "The plan is valid. Press Start scan." : "The plan is valid. Enter a material name and press Start scan.");
}

async function start() {
  const msg = $("#plan-msg");
  const material = $("#material").value.trim();
  if (!material) {
    $("#material").setAttribute("aria-invalid", "true");
    say(msg, "error", "Material name: required before a scan can start.");
    $("#material").focus();
    return;
  }
  $("#material").removeAttribute("aria-invalid");
  if (!checked) return;
  const body = { material, plan: checked };
  const op = $("#operator").value.trim();
  if (op) body.operator = op;
  $("#scan-start").disabled = true;
  try {
    const created = await api.post("/api/scans", body);
    say(msg, "ok", `Scan ${created.id} queued.`);
    checked = null;
    ctx.bus.dispatchEvent(new CustomEvent("scan-started", { detail: created.id }));
  } catch (e) {
    say(msg, "error", `The scan was not started: ${e.describe ? e.describe() : String(e)}`);
    if (e.field) markField(e.field);
    syncStart();
  }
}

function syncMode() {
  const text = mode() === "text";
  $("#plan-fields").hidden = text;
  $("#plan-text-box").hidden = !text;
  invalidate();
}

function syncPeak() {
  const on = $("#p-peak").checked;
  $("#p-peak-r").disabled = !on;
  $("#p-peak-s").disabled = !on;
}

export function init(c) {
  ctx = c;
  const form = $("#scan-form");
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    check();
  });
  $("#scan-start").addEventListener("click", () => start());
  form.addEventListener("input", (e) => {
    // Editing the sample fields does not change the plan.
    if (e.target.id !== "material" && e.target.id !== "operator") invalidate();
    else syncStart();
    if (e.target.getAttribute?.("aria-invalid")) e.target.removeAttribute("aria-invalid");
  });
  for (const r of document.querySelectorAll('input[name="plan-mode"]')) r.addEventListener("change", syncMode);
  $("#p-peak").addEventListener("change", syncPeak);
  syncPeak();
  if (!$("#plan-text").value) {
    $("#plan-text").value = [
      'hemispheres = ["reflection"]',
      "path_spacing_deg = 6.0",
      "step_deg = 0.5",
      "",
      "[incident]",
      "theta = [0.0, 30.0]",
      "phi = [0.0]",
      "",
    ].join("\n");
  }
}
