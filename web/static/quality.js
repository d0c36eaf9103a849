// Quality analytics: yield per bucket, failure Pareto, control chart + histogram of a chosen quantity, and
// Cpk of every quantity, worst first (the worst is charted first).
"use strict";

const fm = v => Charts.fmt(v);
const pct = v => v === null || v === undefined ? null : 100 * v;
const unitText = Charts.unit;

// Bars narrower than a few pixels and labels on top of each other tell nothing: at most MAX_BARS buckets are
// drawn, consecutive ones added up (the counts add exactly: each unit is in the bucket of its first attempt).
const MAX_BARS = 42;
function coarsen(buckets, hourly) {
  const steps = hourly ? [1, 2, 3, 4, 6, 8, 12, 24] : [1, 2, 3, 7, 14, 28, 56];
  const k = steps.find(n => buckets.length / n <= MAX_BARS) || Math.ceil(buckets.length / MAX_BARS);
  const out = [];
  for (let i = 0; i < buckets.length; i += k) {
    const part = buckets.slice(i, i + k), sum = key => part.reduce((a, b) => a + b[key], 0);
    const units = sum("units"), fp = sum("first_pass"), final = sum("final_pass");
    out.push({ start: part[0].start, units, first_pass: fp, final_pass: final,
               first_pass_yield: units ? fp / units : null, final_yield: units ? final / units : null });
  }
  return { k, buckets: out };
}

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
  const c = coarsen(y.buckets, hourly);
  const daily = !hourly || c.k % 24 === 0;
  const labels = c.buckets.map(b => daily ? b.start.slice(5, 10) : b.start.slice(5, 13).replace("T", " ") + "h");
  const box = document.getElementById("yield");
  box.replaceChildren(Charts.bars({
    title: "yield over time", labels, yLabel: "%",
    groups: [{ label: "first pass", values: c.buckets.map(b => pct(b.first_pass_yield)) },
             { label: "final", values: c.buckets.map(b => pct(b.final_yield)) }],
    hlines: [{ y: 100, text: "100 %", kind: "mean" }],
  }));
  box.dataset.buckets = c.buckets.length;
  const size = c.k === 1 ? "" : ` Each bar adds up ${c.k} ${hourly ? "hours" : "days"} (${y.buckets.length} ${hourly ? "hourly" : "daily"} buckets are too many to draw).`;
  const t = y.total;
  document.getElementById("yieldtotal").textContent = t.units
    ? `${t.units} units: first-pass yield ${fm(100 * t.first_pass_yield)} % (${t.first_pass}), final yield ${fm(100 * t.final_yield)} % (${t.final_pass}). Buckets are UTC; empty buckets have no bar.${size}`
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
  const lim = c.limits, unit = unitText(lim.unit);
  cbox.replaceChildren(Charts.control({
    title: `control chart of ${o.name}`, yLabel: unit, xLabel: "run, in time order",
    points: c.points.map(p => ({ y: p.value, label: `${p.serial} #${p.attempt} ${fmtTime(p.at)}`, ooc: p.out_of_control, ool: p.out_of_limits })),
    mean: c.mean, ucl: c.ucl, lcl: c.lcl, low: lim.low, high: lim.high }));
  hbox.replaceChildren(Charts.histogram({
    title: `histogram of ${o.name}`, edges: h.edges, counts: h.counts, yLabel: "runs", xLabel: unit,
    vlines: [{ x: lim.low, label: "LSL", kind: "limit" }, { x: lim.high, label: "USL", kind: "limit" },
             { x: h.mean, label: "mean", kind: "mean" }] }));
  const bad = c.points.filter(p => p.out_of_limits).length, ooc = c.points.filter(p => p.out_of_control).length;
  document.getElementById("paramstats").replaceChildren(
    `n ${c.n}${c.truncated ? " (latest)" : ""}, mean ${fm(c.mean)}, σ ${fm(c.sigma)}, UCL ${fm(c.ucl)}, LCL ${fm(c.lcl)}` +
    (c.bounds.lower !== null && c.lcl === c.bounds.lower ? " (the physical bound)" : "") + ", " +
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
  if (keep && [...sel.options].some(o => o.value === keep)) sel.value = keep;
  return !!keep && sel.value === keep;
}

// the option charting a Cpk row: its measurement, else the parameter of its source
function optionOf(q) {
  return [...document.getElementById("param").options].findIndex(o => {
    const v = JSON.parse(o.value);
    return v.name === q.name && (q.kind === "measurement" ? v.table === "measurement" : v.table === "parameter" && v.source === q.source);
  });
}

function cpkClass(v) { return v === null ? "" : v < 1 ? "fail" : v < 1.33 ? "warnmark" : ""; }

async function cpkTable() {
  const r = await api("GET", "/api/v1/analytics/cpk?" + win());
  const body = document.querySelector("#cpk tbody");
  const num = (v, cls) => el("td", { class: "num" + (cls ? " " + cls : "") }, v);
  const cpkCell = v => num(v === null ? "–" : el("span", { class: cpkClass(v) }, fm(v)));
  // the server ranks them: worst Cpk (the unit's or the host's) first, quantities without limits last
  body.replaceChildren(...r.quantities.map(q => el("tr", { class: "clickable", "data-name": q.name, onclick: () => {
      const i = optionOf(q);
      if (i >= 0) { document.getElementById("param").selectedIndex = i; paramCharts().catch(fail); }
      document.getElementById("param").scrollIntoView({ block: "center" });
    } },
    el("td", {}, q.name, q.kind === "parameter" ? el("span", { class: "muted" }, ` (${q.source}'s parameter)`) : null),
    el("td", { class: "unit" }, unitText(q.unit)), num(q.n), num(fm(q.mean)), num(fm(q.sigma)), num(fm(q.min)), num(fm(q.max)),
    num(q.low === null ? "" : fm(q.low)), num(q.high === null ? "" : fm(q.high)), cpkCell(q.cpk),
    num(q.host ? fm(q.host.mean) : ""), q.host ? cpkCell(q.host.cpk) : num(""),
    num(q.host_minus_unit === null ? "" : fm(q.host_minus_unit)))));
  return r.quantities;
}

async function all() {
  document.getElementById("message").hidden = true;
  try {
    const [kept, qs] = await Promise.all([names(), cpkTable()]);
    if (!kept) {  // chart what matters most: the worst capability
      const worst = qs.find(q => q.cpk !== null || (q.host && q.host.cpk !== null));
      const i = worst ? optionOf(worst) : -1;
      if (i >= 0) document.getElementById("param").selectedIndex = i;
    }
    await Promise.all([yieldChart(), paretoChart(), paramCharts()]);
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
