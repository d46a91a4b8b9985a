// The console's entry point: panels as tabs (the URL hash names the panel), the API token, one
// server-sent event stream shared by every panel, and the device banner shown on every panel.

import * as api from "./api.js";
import { $, h, fill, say } from "./dom.js";
import * as device from "./device.js";
import * as plan from "./plan.js";
import * as live from "./live.js";
import * as jobs from "./jobs.js";
import * as results from "./results.js";

const PANELS = ["device", "new-scan", "live", "jobs", "results"];
const modules = [device, plan, live, jobs, results];

/** Cross-panel messages: `scan-started`, `open-scan`, `open-model`, `scans-changed`. */
const bus = new EventTarget();

function show(panel, { focus = false } = {}) {
  if (!PANELS.includes(panel)) panel = "device";
  for (const p of PANELS) {
    $(`#panel-${p}`).hidden = p !== panel;
    const tab = $(`a[data-tab="${p}"]`);
    if (p === panel) tab.setAttribute("aria-current", "page");
    else tab.removeAttribute("aria-current");
  }
  if (location.hash !== `#${panel}`) history.replaceState(null, "", `#${panel}`);
  const heading = $(`#h-${panel}`);
  if (focus && heading) {
    heading.setAttribute("tabindex", "-1");
    heading.focus();
  }
}

/** The scan the engine is measuring (from scan events), for the header badge. */
let measuring = null;
let lastDevice = null;
const BUSY = new Set(["running", "pausing", "stopping"]);

/** The device banner: a lost device is said loudly on every panel, not only on Device. */
function deviceBanner(v) {
  lastDevice = v;
  const badge = $("#device-badge");
  const alerts = $("#alerts");
  const old = $("#device-alert");
  if (v.connected) {
    if (measuring) say(badge, "ok", `Device: measuring scan ${measuring}`);
    else say(badge, v.state === "idle" ? "ok" : "warn", `Device: ${v.state}`);
    old?.remove();
    return;
  }
  // Known identity: it answered once and went away. None: the daemon never reached it.
  const lost = Boolean(v.identity);
  say(badge, "error", lost ? "Device: lost" : "Device: not connected");
  const why = v.error ? ` (${v.error})` : "";
  const text =
    `The instrument is not answering${why}. Scans cannot start or continue until it is ` +
    (lost
      ? "reconnected; samples already stored are kept, and a scan that was running can be resumed."
      : "connected and the daemon restarted; stored scans and models can still be read.");
  const title = lost ? "Device lost." : "No device.";
  if (old) {
    $("strong", old).textContent = title;
    $("span", old).textContent = text;
    return;
  }
  alerts.append(h("p", { id: "device-alert", class: "alert", role: "alert" }, h("strong", {}, title), " ", h("span", {}, text)));
}

let source = null;

function connectEvents() {
  const badge = $("#stream-badge");
  // The browser reconnects by itself and sends the id of the last event it saw; the daemon
  // replays what came after it, or sends `reset` when it no longer has it.
  source = new EventSource("/api/events");
  source.addEventListener("open", () => {
    say(badge, "ok", "Live updates: on");
    // Events published before this stream opened (the first time, or while reconnecting) are
    // not on it: read the REST views again.
    refreshAll();
  });
  source.addEventListener("error", () => {
    say(badge, "warn", "Live updates: reconnecting\u2026");
  });
  const parse = (e) => {
    try {
      return JSON.parse(e.data);
    } catch {
      return null;
    }
  };
  source.addEventListener("scan", (e) => {
    const v = parse(e);
    if (!v) return;
    const was = measuring;
    if (BUSY.has(v.state)) measuring = v.id;
    else if (measuring === v.id) measuring = null;
    if (was !== measuring && lastDevice) deviceBanner(lastDevice);
    for (const m of modules) m.onScan?.(v);
  });
  source.addEventListener("job", (e) => {
    const v = parse(e);
    if (v) for (const m of modules) m.onJob?.(v);
  });
  source.addEventListener("device", (e) => {
    const v = parse(e);
    if (v) {
      deviceBanner(v);
      for (const m of modules) m.onDevice?.(v);
    }
  });
  source.addEventListener("reset", () => refreshAll());
}

function refreshAll() {
  for (const m of modules) m.refresh?.();
}

/** Seconds between rereads of the REST views while a scan or job is moving. */
const RECONCILE_MS = 3000;

/**
 * Events are the fast path; this is the guarantee. While any scan or job can change by itself,
 * the scans, the jobs and the device are read again every few seconds, so a state whose event
 * the page did not get (or got before an older REST answer) is shown within one period.
 */
function reconcile() {
  if (document.visibilityState === "hidden") return;
  if (!modules.some((m) => m.busy?.())) return;
  live.refresh();
  jobs.refresh();
  device.refresh();
}

function initToken() {
  const form = $("#token-form");
  const input = $("#token");
  input.value = api.token();
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    api.setToken(input.value.trim());
    say($("#device-msg"), "info", input.value.trim() ? "API token set for this tab." : "API token cleared.");
  });
}

function init() {
  initToken();
  const ctx = { bus, show, deviceBanner };
  for (const m of modules) m.init(ctx);
  for (const a of document.querySelectorAll("a[data-tab]")) {
    a.addEventListener("click", (e) => {
      e.preventDefault();
      show(a.dataset.tab, { focus: true });
    });
  }
  window.addEventListener("hashchange", () => show(location.hash.slice(1)));
  show(location.hash.slice(1) || "device");
  connectEvents();
  refreshAll();
  setInterval(reconcile, RECONCILE_MS);
}

if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", init);
else init();

// Exposed for the browser tests and for the curious operator at the devtools console.
window.goniod = { api, show, refreshAll, fill };
