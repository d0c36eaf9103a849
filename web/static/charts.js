// Small SVG charts for the records and quality pages: line, grouped bars, histogram, Pareto, control chart.
// ISA-101: grey ink on grey; limits are dashed black lines with their value written; a point out of limits or
// out of control is red *and* a different shape *and* labelled, never colour alone.
"use strict";

const Charts = (() => {
  const NS = "http://www.w3.org/2000/svg";
  const W = 640, H = 270, M = { l: 64, r: 96, t: 24, b: 40 };

  function s(tag, attrs, ...kids) {
    const e = document.createElementNS(NS, tag);
    for (const [k, v] of Object.entries(attrs || {})) if (v !== null && v !== undefined) e.setAttribute(k, v);
    for (const k of kids) if (k !== null && k !== undefined) e.append(k instanceof Node ? k : document.createTextNode(String(k)));
    return e;
  }

  function fmt(v) {
    if (v === null || v === undefined || !isFinite(v)) return "–";
    const a = Math.abs(v);
    if (a !== 0 && (a < 1e-3 || a >= 1e5)) return v.toExponential(2);
    return String(+v.toPrecision(4));
  }

  // "nice" ticks covering [lo, hi]
  function ticks(lo, hi, n) {
    if (!(hi > lo)) { const d = Math.abs(lo) * 0.1 || 1; lo -= d; hi += d; }
    const raw = (hi - lo) / (n || 5), p = Math.pow(10, Math.floor(Math.log10(raw)));
    const step = [1, 2, 2.5, 5, 10].map(m => m * p).find(x => x >= raw);
    const out = [];
    for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(+v.toPrecision(12));
    // labels with as many decimals as the step needs, so neighbouring ticks never read the same
    let dec = 0;
    while (dec < 12 && Math.abs(Math.round(step * 10 ** dec) - step * 10 ** dec) > 1e-6) dec++;
    const label = v => Math.abs(v) >= 1e5 || (dec > 6) ? v.toExponential(2) : v.toFixed(dec);
    return { lo: Math.min(lo, out[0]), hi: Math.max(hi, out[out.length - 1]), ticks: out, label };
  }

  // x ticks for a numeric range: [[value, label], ...] inside [lo, hi]
  function xticks(lo, hi, n) {
    const t = ticks(lo, hi, n);
    return t.ticks.filter(v => v >= lo - 1e-12 && v <= hi + 1e-12).map(v => [v, t.label(v)]);
  }

  function extent(values) {
    const v = values.filter(x => x !== null && x !== undefined && isFinite(x));
    return v.length ? [Math.min(...v), Math.max(...v)] : [0, 1];
  }

  // A frame: axes, grid, labels; returns {svg, x(v), y(v), plot group}
  function frame(opts, xr, yr, xTicks) {
    const w = opts.width || W, h = opts.height || H;
    const yt = ticks(yr[0], yr[1], 5);
    const svg = s("svg", { viewBox: `0 0 ${w} ${h}`, class: "chart " + (opts.cls || ""), role: "img",
                           "aria-label": opts.title || "chart" });
    const pw = w - M.l - M.r, ph = h - M.t - M.b;
    const x = v => M.l + (xr[1] === xr[0] ? pw / 2 : (v - xr[0]) / (xr[1] - xr[0]) * pw);
    const y = v => M.t + ph - (v - yt.lo) / (yt.hi - yt.lo) * ph;
    const g = s("g", { class: "axes" });
    for (const t of yt.ticks) {
      g.append(s("line", { x1: M.l, x2: M.l + pw, y1: y(t), y2: y(t), class: "grid" }));
      g.append(s("text", { x: M.l - 6, y: y(t) + 4, "text-anchor": "end", class: "tick" }, yt.label(t)));
    }
    for (const [v, label] of xTicks || []) {
      g.append(s("line", { x1: x(v), x2: x(v), y1: M.t + ph, y2: M.t + ph + 4, class: "axis" }));
      g.append(s("text", { x: x(v), y: M.t + ph + 17, "text-anchor": "middle", class: "tick" }, label));
    }
    g.append(s("rect", { x: M.l, y: M.t, width: pw, height: ph, class: "plotarea" }));
    if (opts.yLabel) g.append(s("text", { x: 12, y: M.t + ph / 2, class: "label", transform: `rotate(-90 12 ${M.t + ph / 2})`,
                                           "text-anchor": "middle" }, opts.yLabel));
    if (opts.xLabel) g.append(s("text", { x: M.l + pw / 2, y: h - 4, class: "label", "text-anchor": "middle" }, opts.xLabel));
    svg.append(g);
    return { svg, x, y, pw, ph, yt, w, h };
  }

  // horizontal reference lines with their label at the right: kind limit (dashed), control (dotted), mean (solid)
  function hlines(f, lines) {
    const used = [];
    for (const l of lines || []) {
      if (l.y === null || l.y === undefined || !isFinite(l.y) || l.y < f.yt.lo || l.y > f.yt.hi) continue;
      const yy = f.y(l.y);
      f.svg.append(s("line", { x1: M.l, x2: M.l + f.pw, y1: yy, y2: yy, class: "ref " + (l.kind || "limit") }));
      let ty = yy + 4;
      while (used.some(u => Math.abs(u - ty) < 12)) ty += 12;  // keep labels of close lines readable
      used.push(ty);
      f.svg.append(s("text", { x: M.l + f.pw + 4, y: ty, class: "reflabel " + (l.kind || "limit") },
                     l.text || `${l.label} ${fmt(l.y)}`));
    }
  }

  // series: [{x:[], y:[], label, cls}] ; opts: xLabel, yLabel, hlines
  function line(opts) {
    const xs = opts.series.flatMap(se => se.x), ys = opts.series.flatMap(se => se.y);
    const yr = extent([...ys, ...(opts.hlines || []).map(l => l.y).filter(v => v !== null && v !== undefined)]);
    const xr = extent(xs);
    const f = frame(opts, xr, yr, xticks(xr[0], xr[1], 6));
    opts.series.forEach((se, i) => {
      let d = "", pen = false;
      se.x.forEach((xv, j) => {
        const yv = se.y[j];
        if (yv === null || yv === undefined || !isFinite(yv)) { pen = false; return; }
        // an angle wrapping from +180 to -180 is not a movement: lift the pen rather than draw a cliff
        if (opts.breakJumps && j && Math.abs(yv - se.y[j - 1]) > opts.breakJumps) pen = false;
        d += (pen ? "L" : "M") + f.x(xv).toFixed(1) + " " + f.y(yv).toFixed(1);
        pen = true;
      });
      f.svg.append(s("path", { d, class: "series s" + i + " " + (se.cls || "") }));
    });
    hlines(f, opts.hlines);
    legend(f, opts.series.map((se, i) => [se.label, "s" + i]));
    return f.svg;
  }

  // the legend in a row above the plot area (the right margin is for the reference lines' labels)
  function legend(f, items) {
    let x = M.l;
    items.filter(it => it[0]).forEach(([label, cls]) => {
      f.svg.append(s("line", { x1: x, x2: x + 18, y1: 10, y2: 10, class: "series " + cls }));
      f.svg.append(s("text", { x: x + 22, y: 14, class: "tick" }, label));
      x += 34 + label.length * 6.5;
    });
  }

  // bars: labels [..], groups [{label, values:[..]}] (one bar per group per label), hlines
  function bars(opts) {
    const n = opts.labels.length, k = opts.groups.length;
    const vals = opts.groups.flatMap(g => g.values);
    const yr = extent([...vals, 0, ...(opts.hlines || []).map(l => l.y)]);
    const every = opts.labelEvery || 1;
    const f = frame(opts, [0, n], yr, opts.labels.map((l, i) => [i + 0.5, l]).filter((_, i) => i % every === 0));
    const bw = f.pw / n * 0.8 / k;
    opts.groups.forEach((g, gi) => g.values.forEach((v, i) => {
      if (v === null || v === undefined) return;
      const x0 = f.x(i + 0.1) + gi * bw, y0 = f.y(Math.max(0, v)), y1 = f.y(Math.min(0, v));
      const bad = opts.bad ? opts.bad(v, i, gi) : false;
      const r = s("rect", { x: x0, y: y0, width: Math.max(1, bw - 1), height: Math.max(1, y1 - y0),
                            class: "bar g" + gi + (bad ? " abnormal" : "") });
      r.append(s("title", {}, `${opts.labels[i]} ${g.label || ""}: ${fmt(v)}`));
      f.svg.append(r);
      if (bad) f.svg.append(s("text", { x: x0 + bw / 2, y: y0 - 4, "text-anchor": "middle", class: "flag" }, "▲"));
    }));
    hlines(f, opts.hlines);
    if (k > 1) legend(f, opts.groups.map((g, gi) => [g.label, "g" + gi + " bar-key"]));
    return f.svg;
  }

  // histogram: edges [n+1], counts [n], vlines [{x, label, kind}]
  function histogram(opts) {
    const e = opts.edges, c = opts.counts;
    const vl = (opts.vlines || []).filter(l => l.x !== null && l.x !== undefined && isFinite(l.x));
    const xr = extent([...e, ...vl.map(l => l.x)]);
    const f = frame(opts, xr, [0, Math.max(1, ...c)], xticks(xr[0], xr[1], 5));
    c.forEach((n, i) => {
      const r = s("rect", { x: f.x(e[i]), y: f.y(n), width: Math.max(1, f.x(e[i + 1]) - f.x(e[i]) - 1),
                            height: f.y(0) - f.y(n), class: "bar g0" });
      r.append(s("title", {}, `${fmt(e[i])} – ${fmt(e[i + 1])}: ${n}`));
      f.svg.append(r);
    });
    vl.forEach((l, i) => {
      f.svg.append(s("line", { x1: f.x(l.x), x2: f.x(l.x), y1: M.t, y2: M.t + f.ph, class: "ref " + (l.kind || "limit") }));
      f.svg.append(s("text", { x: f.x(l.x) + 3, y: M.t + 12 + (i % 3) * 12, class: "reflabel " + (l.kind || "limit") },
                     `${l.label} ${fmt(l.x)}`));
    });
    return f.svg;
  }

  // pareto: labels, counts (descending), cumulative share 0..1
  function pareto(opts) {
    const n = opts.labels.length;
    const f = frame({ ...opts, cls: "pareto" }, [0, n], [0, Math.max(1, ...opts.counts)],
                    opts.labels.map((l, i) => [i + 0.5, l.length > 14 ? l.slice(0, 13) + "…" : l]));
    opts.counts.forEach((v, i) => {
      const r = s("rect", { x: f.x(i + 0.15), y: f.y(v), width: f.pw / n * 0.7, height: f.y(0) - f.y(v), class: "bar g0" });
      r.append(s("title", {}, `${opts.labels[i]}: ${v}`));
      f.svg.append(r);
      f.svg.append(s("text", { x: f.x(i + 0.5), y: f.y(v) - 4, "text-anchor": "middle", class: "tick" }, v));
    });
    const top = f.yt.hi, cy = c => f.y(c * top);
    let d = "";
    opts.cumulative.forEach((c, i) => { d += (i ? "L" : "M") + f.x(i + 0.5) + " " + cy(c); });
    f.svg.append(s("path", { d, class: "series s1" }));
    opts.cumulative.forEach((c, i) => f.svg.append(s("circle", { cx: f.x(i + 0.5), cy: cy(c), r: 3, class: "dot" })));
    for (const p of [0, 0.5, 0.8, 1]) {
      f.svg.append(s("text", { x: M.l + f.pw + 4, y: cy(p) + 4, class: "tick" }, `${Math.round(p * 100)} %`));
    }
    return f.svg;
  }

  // control chart: points [{y, label, ooc, ool}], mean, ucl, lcl, low, high
  function control(opts) {
    const ys = opts.points.map(p => p.y);
    const refs = [opts.ucl, opts.lcl, opts.low, opts.high].filter(v => v !== null && v !== undefined);
    const yr = extent([...ys, ...refs]);
    const n = opts.points.length;
    const xt = ticks(1, n, 6).ticks.filter(v => v >= 1 && v <= n && Number.isInteger(v)).map(v => [v - 1, String(v)]);
    const f = frame(opts, [0, Math.max(1, n - 1)], yr, xt);
    let d = "";
    opts.points.forEach((p, i) => { d += (i ? "L" : "M") + f.x(i).toFixed(1) + " " + f.y(p.y).toFixed(1); });
    f.svg.append(s("path", { d, class: "series s0" }));
    hlines(f, [{ y: opts.high, label: "USL", kind: "limit" }, { y: opts.low, label: "LSL", kind: "limit" },
               { y: opts.ucl, label: "UCL", kind: "control" }, { y: opts.lcl, label: "LCL", kind: "control" },
               { y: opts.mean, label: "mean", kind: "mean" }]);
    opts.points.forEach((p, i) => {
      const cx = f.x(i), cy = f.y(p.y), bad = p.ool || p.ooc;
      const mark = bad
        ? s("path", { d: `M${cx} ${cy - 7}L${cx + 6} ${cy + 4}L${cx - 6} ${cy + 4}Z`, class: "dot abnormal" })
        : s("circle", { cx, cy, r: 3, class: "dot" });
      mark.append(s("title", {}, `${p.label}: ${fmt(p.y)}${p.ool ? " — outside the limits" : ""}${p.ooc ? " — out of control" : ""}`));
      f.svg.append(mark);
      if (bad) f.svg.append(s("text", { x: cx + 8, y: cy - 4, class: "flag" }, p.ool ? "out of limits" : "out of control"));
    });
    return f.svg;
  }

  return { line, bars, histogram, pareto, control, fmt };
})();
