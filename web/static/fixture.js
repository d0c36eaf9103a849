// A fixture's page: its latest model (each parameter with its σ, what is unobservable), control charts of its
// checks' residuals (the RMS, then each pose), and its history of model versions and checks.
"use strict";

const FIXTURE = decodeURIComponent(location.pathname.split("/").pop());
const deg = v => (v === null || v === undefined) ? "–" : `${v >= 0 ? "+" : ""}${v.toFixed(4)}°`;

function row(...cells) { return el("tr", {}, ...cells.map(c => el("td", {}, c))); }

function modelTable(m) {
  const doc = m.model, rows = [el("tr", {}, el("th", {}, "parameter"), el("th", {}, "value"), el("th", {}, "σ"))];
  for (const [k, e] of Object.entries(doc.parameters || {})) rows.push(row(k, deg(e.value), e.sigma.toFixed(4) + "°"));
  if (!doc.parameters) {
    for (const k of ["level_x_deg", "level_y_deg", "outer_offset_deg", "inner_offset_deg", "nonorth_deg"])
      if (k in doc) rows.push(row(k, deg(doc[k]), (doc.sigma || {})[k] !== undefined ? doc.sigma[k].toFixed(4) + "°" : "–"));
  }
  for (const [k, why] of Object.entries(doc.unobservable || {})) rows.push(row(k, "unobservable", why));
  return rows;
}

// mean ± 3σ of the series itself: a check that moves away from the fixture's usual is out of control
function chart(title, values, labels, high) {
  const v = values.filter(x => x !== null && x !== undefined);
  const mean = v.reduce((a, b) => a + b, 0) / (v.length || 1);
  const sd = Math.sqrt(v.reduce((a, b) => a + (b - mean) ** 2, 0) / Math.max(1, v.length - 1));
  const ucl = v.length > 2 ? mean + 3 * sd : null;
  return Charts.control({
    title, yLabel: "deg", xLabel: "check, in time order", mean, ucl, lcl: null, high,
    points: values.map((y, i) => ({ y, label: labels[i], ool: high !== null && y > high, ooc: ucl !== null && y > ucl })) });
}

async function load() {
  const msg = document.getElementById("message");
  let f;
  try { f = await api("GET", "/api/v1/fixtures/" + encodeURIComponent(FIXTURE)); }
  catch (e) { msg.textContent = e.message; msg.hidden = false; document.getElementById("title").textContent = FIXTURE; return; }
  document.title = `${FIXTURE} · fixture · NT-ARS`;
  document.getElementById("title").textContent = `Fixture ${FIXTURE}`;
  const latest = f.models[f.models.length - 1], last = f.checks[0];
  document.getElementById("status").replaceChildren(
    el("span", {}, latest ? `model v${latest.version} by ${latest.made_by}, ${fmtTime(latest.made_at)}` : "no model"),
    last ? el("span", { class: last.passed ? "" : "fail" }, `last check ${last.passed ? "passed" : "FAILED"} ${fmtTime(last.at)}`)
         : el("span", { class: "warnmark" }, "never checked"));
  if (latest) {
    document.getElementById("model-title").textContent = `Model v${latest.version}`;
    document.getElementById("model").replaceChildren(...modelTable(latest));
  }
  const checks = f.checks.slice().reverse(), labels = checks.map(c => `${fmtTime(c.at)} (v${c.model_version}, ${c.made_by})`);
  const boxes = [];
  if (checks.length) {
    const limit = (checks[checks.length - 1].residuals.criterion || {}).limit_deg ?? null;
    boxes.push(chart("residual RMS per check", checks.map(c => c.residuals.rms_deg ?? null), labels, limit));
    const poses = new Map();
    checks.forEach((c, i) => (c.residuals.captures || []).forEach(p => {
      const key = `slot ${p.slot} ${p.unit} at (${p.outer}, ${p.inner})`;
      if (!poses.has(key)) poses.set(key, new Array(checks.length).fill(null));
      poses.get(key)[i] = p.residual_deg;
    }));
    for (const [key, vals] of poses) boxes.push(chart(`residual, ${key}`, vals, labels, null));
  } else boxes.push(el("p", { class: "muted" }, "No check yet: station fixture check."));
  document.getElementById("charts").replaceChildren(...boxes);
  const hist = [el("tr", {}, el("th", {}, "when"), el("th", {}, "what"), el("th", {}, "by"), el("th", {}, "result"))];
  const events = [...f.models.map(m => ({ at: m.made_at, what: `model v${m.version}`, by: m.made_by, res: m.recording_path || "" })),
                  ...f.checks.map(c => ({ at: c.at, what: `check against v${c.model_version}`, by: c.made_by,
                                          res: `${c.passed ? "pass" : "FAIL"}, RMS ${deg(c.residuals.rms_deg ?? null)}` }))];
  events.sort((a, b) => (a.at < b.at ? 1 : -1));
  hist.push(...events.map(e => row(fmtTime(e.at), e.what, e.by, e.res)));
  document.getElementById("history").replaceChildren(...hist);
}

(async () => { await boot("/records"); await load(); })();
