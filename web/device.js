// Device panel: identity, connection state, axis positions, detector range, lamp; Home and Stop.

import * as api from "./api.js";
import { $, h, fill, say, fmtValue } from "./dom.js";

let ctx;
let busy = false;
let last = null;

function rangeText(r) {
  if (r === null || r === undefined) return "\u2013";
  if (r === "Auto") return "autorange";
  if (typeof r === "object" && "Fixed" in r) return `fixed, range ${r.Fixed}`;
  return fmtValue(r);
}

function render(v) {
  // A success message from before the device went away would now mislead.
  if (last?.connected && !v.connected && $("#device-msg").dataset.kind === "ok") say($("#device-msg"), "info", "");
  last = v;
  const id = v.identity ?? {};
  const rows = [
    ["Connection", v.connected ? "connected" : "lost"],
    ["State", v.state],
    ["Model", id.model],
    ["Vendor", id.vendor],
    ["Serial number", id.serial],
    ["Firmware", id.firmware],
    ["Protocol", id.protocol],
    ["Detector range", rangeText(v.detector_range)],
    ["Shutter", v.shutter_open === null || v.shutter_open === undefined ? "\u2013" : v.shutter_open ? "open" : "closed"],
    ["Lamp monitor", typeof v.lamp_a === "number" ? `${v.lamp_a.toExponential(3)} A` : "\u2013"],
  ];
  if (v.error) rows.push(["Problem", v.error]);
  fill(
    $("#device-info"),
    rows.flatMap(([k, val]) => [
      h("dt", {}, k),
      h("dd", { class: k === "Problem" || (k === "Connection" && !v.connected) ? "state" : null, "data-state": k === "Connection" && !v.connected ? "failed" : null }, val ?? "\u2013"),
    ]),
  );
  const axes = [];
  for (const [group, pos] of Object.entries(v.positions ?? {})) {
    if (pos && typeof pos === "object") {
      for (const [axis, deg] of Object.entries(pos)) {
        axes.push(h("tr", {}, h("th", { scope: "row" }, `${group} ${axis}`), h("td", { class: "num" }, `${Number(deg).toFixed(2)}\u00b0`)));
      }
    } else {
      axes.push(h("tr", {}, h("th", { scope: "row" }, group), h("td", { class: "num" }, fmtValue(pos))));
    }
  }
  fill($("#device-axes tbody"), axes.length ? axes : h("tr", {}, h("td", { colspan: 2 }, "unknown (device not answering)")));
  $("#device-home").disabled = busy || !v.connected;
  $("#device-stop").disabled = busy || !v.connected;
  ctx.deviceBanner(v);
}

async function action(path, doing, done) {
  const msg = $("#device-msg");
  busy = true;
  if (last) render(last);
  say(msg, "info", doing);
  try {
    render(await api.post(path));
    say(msg, "ok", done);
  } catch (e) {
    say(msg, "error", e.describe ? e.describe() : String(e));
    await refresh();
  } finally {
    busy = false;
    if (last) render(last);
  }
}

export async function refresh() {
  try {
    render(await api.get("/api/device"));
  } catch (e) {
    say($("#device-msg"), "error", e.describe ? e.describe() : String(e));
    render({ connected: false, state: "unknown", error: e.describe ? e.describe() : String(e) });
  }
}

export function onDevice(v) {
  render(v);
}

export function init(c) {
  ctx = c;
  $("#device-home").addEventListener("click", () => action("/api/device/home", "Homing\u2026", "Homed."));
  $("#device-stop").addEventListener("click", () => action("/api/device/stop", "Stopping\u2026", "Stopped."));
  $("#device-refresh").addEventListener("click", () => refresh());
  // Events announce changes; a slow poll also catches a device that goes quiet without one.
  setInterval(() => {
    if (!busy && document.visibilityState !== "hidden") refresh();
  }, 5000);
}
