// Small DOM helpers: build elements from data without innerHTML, so nothing the daemon or a
// user typed is ever parsed as markup.

/** `h("td", {class: "num"}, "12")`: an element with attributes and children (strings or nodes). */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs ?? {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k === "class") el.className = v;
    else if (k === "text") el.textContent = v;
    else if (k.startsWith("on") && typeof v === "function") el.addEventListener(k.slice(2), v);
    else if (v === true) el.setAttribute(k, "");
    else el.setAttribute(k, String(v));
  }
  for (const c of children.flat(Infinity)) {
    if (c === undefined || c === null || c === false) continue;
    el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return el;
}

export const $ = (sel, root = document) => root.querySelector(sel);

/** Replaces an element's children. */
export function fill(el, ...children) {
  el.replaceChildren();
  for (const c of children.flat(Infinity)) {
    if (c === undefined || c === null || c === false) continue;
    el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
}

/** A status line: `kind` is "ok", "error" or "info". */
export function say(el, kind, text) {
  el.dataset.kind = kind;
  el.textContent = text;
}

export function fmtDuration(s) {
  if (!Number.isFinite(s)) return "\u2013";
  if (s < 10) return `${Math.max(0, s).toFixed(1)} s`;
  s = Math.round(s);
  const hh = Math.floor(s / 3600);
  const mm = Math.floor((s % 3600) / 60);
  const ss = s % 60;
  if (hh) return `${hh} h ${String(mm).padStart(2, "0")} min`;
  if (mm) return `${mm} min ${String(ss).padStart(2, "0")} s`;
  return `${ss} s`;
}

// Sizes in SI units (1 kB = 1000 bytes), as the command line and the reports print them.
export function fmtBytes(b) {
  if (!Number.isFinite(b)) return "\u2013";
  if (b < 1000) return `${b} B`;
  if (b < 1e6) return `${(b / 1e3).toFixed(1)} kB`;
  if (b < 1e9) return `${(b / 1e6).toFixed(2)} MB`;
  return `${(b / 1e9).toFixed(2)} GB`;
}

export function fmtNumber(x) {
  if (typeof x !== "number") return String(x);
  if (Number.isInteger(x)) return x.toLocaleString("en");
  const a = Math.abs(x);
  if (a !== 0 && (a < 1e-3 || a >= 1e6)) return x.toExponential(3);
  return x.toPrecision(5).replace(/\.?0+$/, "");
}

/** A value of a JSON object as text for a table cell. */
export function fmtValue(v) {
  if (v === null || v === undefined) return "\u2013";
  if (typeof v === "number") return fmtNumber(v);
  if (typeof v === "string" || typeof v === "boolean") return String(v);
  return JSON.stringify(v);
}

/** A two-column table of an object's keys and values. */
export function kvTable(obj, caption) {
  const rows = Object.entries(obj ?? {}).map(([k, v]) =>
    h("tr", {}, h("th", { scope: "row" }, k), h("td", {}, fmtValue(v))),
  );
  return h(
    "table",
    { class: "kv" },
    caption ? h("caption", {}, caption) : null,
    h("tbody", {}, rows.length ? rows : h("tr", {}, h("td", { colspan: 2 }, "none"))),
  );
}
