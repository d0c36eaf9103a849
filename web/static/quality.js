// Quality analytics: yield per bucket, failure Pareto, control chart + histogram of a chosen parameter, Cpk.
"use strict";

const fm = v => Charts.fmt(v);
const pct = v => v === null || v === undefined ? null : 100 * v;

function win() {
  const p = new URLSearchParams();
  const since = document.getElementById("since").value, until = document.getElementById("until").value;
  if (since) p.set("since", since + "T00:00:00Z");
  if (until) { const d = new Date(until + "T00:00:00Z"); d.setUTCDate(d.getUTCDate() + 1); p.set("until", d.toISOString()); }
  const st = document.getElementById("station").value.trim();
  if (st) p.set("station", st);
  return p;
}

function fail(e) { const m = document.getElementById("message"); m.textContent = e.message; m.hidden = false; }

async function yieldChart() {
  const p = win(); p.set("bucket", document.getElementById("bucket").value);
  const y = await api("GET", "/api/v1/analytics/yield?" + p);
  const hourly = y.bucket === "hour";
  const labels = y.buckets.map(b => hourly ? b.start.slice(5, 13).replace("T", " ") + "h" : b.start.slice(5, 10));
  const box = document.getElementById("yield");
  box.replaceChildren(Charts.bars({
    title: "yield over time", labels, yLabel: "%", labelEvery: Math.ceil(labels.length / 12),
    groups: [{ label: "first pass", values: y.buckets.map(b => pct(b.first_pass_yield)) },
             { label: "final", values: y.buckets.map(b => pct(b.final_yield)) }],
    hlines: [{ y: 100, text: "100 %", kind: "mean" }],
  }));
  const t = y.total;
  document.getElementById("yieldtotal").textContent = t.units
    ? `${t.units} units: first-pass yield ${fm(100 * t.first_pass_yield)} % (${t.first_pass}), final yield ${fm(100 * t.final_yield)} % (${t.final_pass}). Buckets are UTC; empty buckets have no bar.`
    : "No unit had its first attempt in this window.";
  document.getElementById("windowinfo").textContent = `${fmtTime(y.window.since)} – ${fmtTime(y.window.until)}`;
}

async function paretoChart() {
  const r = await api("GET", "/api/v1/analytics/pareto?" + win());
  const box = document.getElementById("pareto");
  if (!r.codes.length) { box.replaceChildren(el("p", { class: "muted" }, "No failing run in this window.")); return; }
  box.replaceChildren(Charts.pareto({ title: "failure Pareto", labels: r.codes.map(c => c.code), counts: r.codes.map(c => c.count),
                                      cumulative: r.codes.map(c => c.cumulative), yLabel: "runs" }),
    el("table", { class: "data" }, el("thead", {}, el("tr", {}, el("th", {}, "Failure"), el("th", { class: "num" }, "Runs"),
      el("th", { class: "num" }, "Share"), el("th", { class: "num" }, "Cumulative"))),
      el("tbody", {}, r.codes.map(c => el("tr", {}, el("td", {}, c.code), el("td", { class: "num" }, c.count),
        el("td", { class: "num" }, fm(100 * c.share) + " %"), el("td", { class: "num" }, fm(100 * c.cumulative) + " %"))))));
}

function paramQuery(opt) {
  const p = win();
  p.set("name", opt.name); p.set("table", opt.table);
  if (opt.source) p.set("source", opt.source);
  return p;
}

async function paramCharts() {
  const sel = document.getElementById("param");
  const opt = sel.selectedOptions[0];
  const cbox = document.getElementById("control"), hbox = document.getElementById("histogram");
  if (!opt) { cbox.replaceChildren(el("p", { class: "muted" }, "No parameter has values in this window.")); hbox.replaceChildren(); return; }
  const o = JSON.parse(opt.value);
  const [c, h] = await Promise.all([api("GET", "/api/v1/analytics/control-chart?" + paramQuery(o)),
                                    api("GET", "/api/v1/analytics/histogram?" + paramQuery(o))]);
  const lim = c.limits;
  cbox.replaceChildren(Charts.control({
    title: `control chart of ${o.name}`, yLabel: lim.unit || "", xLabel: "run, in time order",
    points: c.points.map(p => ({ y: p.value, label: `${p.serial} #${p.attempt} ${fmtTime(p.at)}`, ooc: p.out_of_control, ool: p.out_of_limits })),
    mean: c.mean, ucl: c.ucl, lcl: c.lcl, low: lim.low, high: lim.high }));
  hbox.replaceChildren(Charts.histogram({
    title: `histogram of ${o.name}`, edges: h.edges, counts: h.counts, yLabel: "runs", xLabel: lim.unit || "",
    vlines: [{ x: lim.low, label: "LSL", kind: "limit" }, { x: lim.high, label: "USL", kind: "limit" },
             { x: h.mean, label: "mean", kind: "mean" }] }));
  const bad = c.points.filter(p => p.out_of_limits).length, ooc = c.points.filter(p => p.out_of_control).length;
  document.getElementById("paramstats").replaceChildren(
    `n ${c.n}${c.truncated ? " (latest)" : ""}, mean ${fm(c.mean)}, σ ${fm(c.sigma)}, UCL ${fm(c.ucl)}, LCL ${fm(c.lcl)}, ` +
    (lim.low === null && lim.high === null ? "no limits" : `limits ${fm(lim.low)} … ${fm(lim.high)}${lim.limits_vary ? " (vary)" : ""}`) +
    `, Cpk ${fm(c.cpk)} `,
    bad ? el("span", { class: "fail" }, `${bad} outside the limits `) : "",
    ooc ? el("span", { class: "warnmark" }, `${ooc} out of control`) : "");
}

async function names() {
  const r = await api("GET", "/api/v1/analytics/names?" + win());
  const sel = document.getElementById("param");
  const keep = sel.value;
  const params = r.names.filter(n => n.table === "parameter"), meas = r.names.filter(n => n.table === "measurement");
  sel.replaceChildren(
    el("optgroup", { label: "Calibration parameters" }, params.map(n => el("option", { value: JSON.stringify(n) }, `${n.name} (${n.source})`))),
    el("optgroup", { label: "Measurements" }, meas.map(n => el("option", { value: JSON.stringify(n) }, n.name))));
  const first = [...sel.options].findIndex(o => { const v = JSON.parse(o.value); return v.name === "gyro.bias.x" && v.source === "unit"; });
  if (keep && [...sel.options].some(o => o.value === keep)) sel.value = keep;
  else if (first >= 0) sel.selectedIndex = first;
}

function cpkClass(v) { return v === null ? "" : v < 1 ? "fail" : v < 1.33 ? "warnmark" : ""; }

async function cpkTable() {
  const r = await api("GET", "/api/v1/analytics/cpk?" + win());
  const body = document.querySelector("#cpk tbody");
  // worst capability first; parameters without limits (no Cpk) last
  const rows = r.parameters.slice().sort((a, b) => (a.cpk === null) - (b.cpk === null) || (a.cpk ?? 0) - (b.cpk ?? 0)
                                                   || a.name.localeCompare(b.name));
  body.replaceChildren(...rows.map(p => el("tr", { class: "clickable", onclick: () => {
      const sel = document.getElementById("param");
      const i = [...sel.options].findIndex(o => { const v = JSON.parse(o.value); return v.table === "parameter" && v.name === p.name && v.source === p.source; });
      if (i >= 0) { sel.selectedIndex = i; paramCharts().catch(fail); }
      document.getElementById("param").scrollIntoView({ block: "center" });
    } },
    el("td", {}, p.name), el("td", {}, p.source), el("td", { class: "num" }, p.n), el("td", { class: "num" }, fm(p.mean)),
    el("td", { class: "num" }, fm(p.sigma)), el("td", { class: "num" }, fm(p.min)), el("td", { class: "num" }, fm(p.max)),
    el("td", { class: "num" }, p.low === null ? "" : fm(p.low)), el("td", { class: "num" }, p.high === null ? "" : fm(p.high)),
    el("td", { class: "num" }, p.cpk === null ? "–" : el("span", { class: cpkClass(p.cpk) }, fm(p.cpk))))));
}

async function all() {
  document.getElementById("message").hidden = true;
  try {
    await names();
    await Promise.all([yieldChart(), paretoChart(), paramCharts(), cpkTable()]);
  } catch (e) { fail(e); }
}

(async () => {
  await boot("/quality");
  const now = new Date(), from = new Date(now.getTime() - 6 * 86400e3);
  document.getElementById("until").value = now.toISOString().slice(0, 10);
  document.getElementById("since").value = from.toISOString().slice(0, 10);
  document.getElementById("window").addEventListener("submit", e => { e.preventDefault(); all(); });
  document.getElementById("param").addEventListener("change", () => paramCharts().catch(fail));
  all();
})();
