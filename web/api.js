// The REST client of the console: every request goes through here, so the token, the JSON error
// shape and "the daemon is unreachable" are handled in one place.

const TOKEN_KEY = "goniod.token";

/** An error answered by the daemon (status, code, message, field) or a network failure. */
export class ApiError extends Error {
  constructor(status, code, message, field) {
    super(message);
    this.status = status;
    this.code = code;
    this.field = field ?? null;
  }
  /** One line for the page: the field path first when the daemon named one. */
  describe() {
    if (this.status === 401) {
      return "The daemon requires an API token for this action: enter it under \u201cAPI token\u201d at the top.";
    }
    if (this.status === 0) return `The daemon cannot be reached: ${this.message}`;
    return this.field && !this.message.startsWith(this.field)
      ? `${this.field}: ${this.message}`
      : this.message;
  }
}

export function token() {
  try {
    return sessionStorage.getItem(TOKEN_KEY) ?? "";
  } catch {
    return "";
  }
}

export function setToken(t) {
  try {
    if (t) sessionStorage.setItem(TOKEN_KEY, t);
    else sessionStorage.removeItem(TOKEN_KEY);
  } catch {
    // Storage can be disabled; the token then lasts until the page reloads.
  }
  memoryToken = t;
}

let memoryToken = "";

function authHeaders() {
  const t = token() || memoryToken;
  return t ? { Authorization: `Bearer ${t}` } : {};
}

async function request(method, path, body, contentType) {
  const headers = { Accept: "application/json", ...authHeaders() };
  let payload;
  if (body !== undefined) {
    headers["Content-Type"] = contentType ?? "application/json";
    payload = contentType ? body : JSON.stringify(body);
  } else if (method !== "GET") {
    // The daemon accepts state-changing requests only with a JSON content type (a browser
    // cannot send one cross-site without asking), even when there is no body.
    headers["Content-Type"] = "application/json";
  }
  let res;
  try {
    res = await fetch(path, { method, headers, body: payload, cache: "no-store" });
  } catch (e) {
    throw new ApiError(0, "network", String(e?.message ?? e));
  }
  const text = await res.text();
  let data = null;
  if (text) {
    try {
      data = JSON.parse(text);
    } catch {
      data = text;
    }
  }
  if (!res.ok) {
    const d = data && typeof data === "object" ? data : {};
    throw new ApiError(res.status, d.error ?? "http", d.message ?? `HTTP ${res.status}`, d.field);
  }
  return data;
}

export const get = (path) => request("GET", path);
export const post = (path, body) => request("POST", path, body);
export const postText = (path, text) => request("POST", path, text, "text/plain; charset=utf-8");
