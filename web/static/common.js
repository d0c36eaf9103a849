// Shared by every page: the API call with the CSRF header, the login check, the navigation bar.
"use strict";

function csrfToken() {
  const m = document.cookie.match(/(?:^|;\s*)nt_csrf=([^;]+)/);
  return m ? decodeURIComponent(m[1]) : "";
}

class ApiError extends Error {
  constructor(status, detail) { super(detail); this.status = status; this.detail = detail; }
}

// api("POST", "/api/v1/...", {json}) -> parsed JSON (or null for 204); throws ApiError with the server's words
async function api(method, path, body) {
  const opts = { method, headers: { "Accept": "application/json" }, credentials: "same-origin" };
  if (method !== "GET" && method !== "HEAD") opts.headers["X-CSRF-Token"] = csrfToken();
  if (body !== undefined) { opts.headers["Content-Type"] = "application/json"; opts.body = JSON.stringify(body); }
  const r = await fetch(path, opts);
  if (r.status === 401 && !path.endsWith("/session")) { location.href = "/login?next=" + encodeURIComponent(location.pathname); }
  if (r.status === 204) return null;
  const text = await r.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch (e) { data = { detail: text }; }
  if (!r.ok) {
    let d = data && data.detail !== undefined ? data.detail : r.statusText;
    if (Array.isArray(d)) d = d.map(e => (e.loc ? e.loc.slice(1).join(".") + ": " : "") + e.msg).join("; ");
    throw new ApiError(r.status, String(d));
  }
  return data;
}

function el(tag, attrs, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (k === "class") e.className = v; else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else if (v !== null && v !== undefined && v !== false) e.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children.flat()) if (c !== null && c !== undefined) e.append(c instanceof Node ? c : String(c));
  return e;
}

let ME = null;
const NAV = [["/", "Line", "line.read"], ["/operator", "Operator", "run.start"], ["/records", "Records", "records.read"],
             ["/quality", "Quality", "analytics.read"], ["/admin", "Admin", "users.manage"]];

// Fetch who is logged in, draw the navigation bar into <header id="nav">, return the user.
async function boot(active) {
  ME = await api("GET", "/api/v1/session");
  const nav = document.getElementById("nav");
  if (nav) {
    nav.replaceChildren(el("span", { class: "brand" }, "NT-ARS line"),
      ...NAV.filter(n => ME.permissions.includes(n[2])).map(n =>
        el("a", { href: n[0], class: n[0] === active ? "active" : "" }, n[1])),
      el("span", { class: "who", id: "who" }, `${ME.username} (${ME.role})`),
      el("button", { class: "logout", id: "logout", onclick: async () => { await api("DELETE", "/api/v1/session"); location.href = "/login"; } }, "Log out"));
  }
  return ME;
}

function fmtTime(ts) { return ts ? new Date(typeof ts === "number" ? ts * 1000 : ts).toLocaleString() : ""; }

// ---- the line's live picture, shared by the line and operator screens ----------------------------------------

// Bay states as shape + word (never colour alone); `abnormal` ones get the alarm or warning colour in CSS.
const STATE_VIEW = {
  idle: ["\u25CB", "Idle"], loading: ["\u22EF", "Loading"], running: ["\u25B6", "Running"], paused: ["\u275A\u275A", "Paused"],
  stopping: ["\u25A0", "Stopping"], faulted: ["\u25C6", "Faulted"], offline: ["\u26A0", "Offline"],
};
function stateBadge(state) {
  const [shape, word] = STATE_VIEW[state] || ["?", state];
  return el("span", { class: `state state-${state}`, "data-state": state }, el("span", { class: "shape", "aria-hidden": "true" }, shape), " ", word);
}

// A failure's code and the station's own message, for a technician: the code once ("noise.accel = ..." names it).
function failureDetail(s) {
  if (!s.reason) return s.failure_code || "";
  return s.failure_code && !s.reason.startsWith(s.failure_code) ? `${s.failure_code}: ${s.reason}` : s.reason;
}

// Slot outcomes: PASS plain; the others in the alarm colour with a symbol and the word.
const OUTCOME_SYMBOL = { PASS: "\u2714", FAIL: "\u2716", ERROR: "\u26A0", ABORTED: "\u25A0", INTERRUPTED: "\u25A0" };
function outcomeBadge(outcome) {
  if (!outcome) return el("span", { class: "outcome outcome-pending" }, "\u2026");
  return el("span", { class: `outcome outcome-${outcome}`, "data-outcome": outcome },
    el("span", { class: "shape", "aria-hidden": "true" }, OUTCOME_SYMBOL[outcome] || "?"), " ", outcome);
}

function fmtDuration(s) {
  if (s === null || s === undefined) return "\u2013";
  s = Math.max(0, Math.round(s));
  const h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), sec = s % 60;
  return (h ? `${h}:${String(m).padStart(2, "0")}` : `${m}`) + `:${String(sec).padStart(2, "0")}`;
}
function fmtPercent(x, digits = 1) { return x === null || x === undefined ? "\u2013" : `${(100 * x).toFixed(digits)} %`; }

// Subscribe to /api/v1/line/stream: onView(view) on every snapshot, onLive(bool) when the link comes and goes.
// EventSource reconnects by itself after an error; a closed one (e.g. the session ended: 401) is reopened after
// the API has had a chance to send the browser to the login page.
// The server ends each stream after a minute and the browser reconnects at once, so "lost" is said only when
// no snapshot has come back within 3 s.
function lineStream(onView, onLive) {
  let es = null, lost = null;
  const open = () => {
    es = new EventSource("/api/v1/line/stream");
    es.addEventListener("snapshot", e => {
      clearTimeout(lost); lost = null;
      onLive && onLive(true);
      onView(JSON.parse(e.data));
    });
    es.onerror = () => {
      if (lost === null) lost = setTimeout(() => onLive && onLive(false), 3000);
      if (es.readyState === EventSource.CLOSED) setTimeout(() => api("GET", "/api/v1/session").then(open, open), 2000);
    };
  };
  open();
  return () => es && es.close();
}
