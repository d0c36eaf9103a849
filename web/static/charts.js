// Small SVG charts for the records, quality and fixture pages: line, grouped bars, histogram, Pareto, control chart.
// ISA-101: grey ink on grey; limits are dashed black lines with their value written; a point out of limits or
// out of control is red *and* a different shape, never colour alone.
// No two labels overlap: every text is measured (in the chart's own units, so the result holds at any zoom)
// and placed only where it is free; tick labels are thinned, a label with no free place is left out (its
// value is in the tooltip, the legend or the table beside the chart).
"use strict";

const Charts = (() => {
  const NS = "http://www.w3.org/2000/svg";
  const W = 640, H = 270, M = { r: 96, t: 24, b: 40 };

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

  // A text's box relative to its anchor point, measured by the browser in an off-screen chart with the same
  // classes (user units: the charts scale as a whole, so the layout holds at any width).
  let ruler = null;
  const sizes = new Map();
  function size(text, cls) {
    const key = cls + "\u0000" + text;
    if (!sizes.has(key)) {
      if (!ruler || !ruler.isConnected) {
        ruler = s("svg", { class: "chart", "aria-hidden": "true",
                           style: "position:absolute;left:-10000px;top:0;width:2000px;height:100px;visibility:hidden" });
        document.body.append(ruler);
      }
      const t = s("text", { x: 0, y: 50, class: cls }, text);
      ruler.append(t);
      const b = t.getBBox();
      sizes.set(key, { w: b.width, up: 50 - b.y, down: b.y + b.height - 50 });
      t.remove();
    }
    return sizes.get(key);
  }

  // The labels placed so far in one chart; `put` appends a text only where it overlaps none of them.
  function placer(svg, w, h) {
    const boxes = [];
    const box = (x, y, text, cls, anchor) => {
      const z = size(text, cls);
      const x0 = anchor === "end" ? x - z.w : anchor === "middle" ? x - z.w / 2 : x;
      return { x0, x1: x0 + z.w, y0: y - z.up, y1: y + z.down };
    };
    const free = b => b.x0 >= -0.5 && b.x1 <= w + 0.5 && b.y0 >= -0.5 && b.y1 <= h + 0.5 &&
      !boxes.some(o => b.x0 < o.x1 + 0.5 && o.x0 < b.x1 + 0.5 && b.y0 < o.y1 + 0.5 && o.y0 < b.y1 + 0.5);
    // tries each [x, y, anchor] in turn; returns the text element, or null when none is free
    function put(text, cls, tries, extra) {
      for (const [x, y, anchor] of tries) {
        const b = box(x, y, text, cls, anchor || "start");
        if (!free(b)) continue;
        boxes.push(b);
        const t = s("text", { x, y, class: cls, "text-anchor": anchor || "start", ...(extra || {}) }, text);
        svg.append(t);
        return t;
      }
      return null;
    }
    function reserve(b) { boxes.push(b); }
    return { put, reserve, box };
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

  // A frame: axes, grid, tick labels (thinned to every k-th so they never touch), axis labels; returns
  // {svg, x(v), y(v), pw, ph, yt, w, h, l (left margin), labels (the chart's placer)}
  function frame(opts, xr, yr, xTicks) {
    const w = opts.width || W, h = opts.height || H;
    const yt = ticks(yr[0], yr[1], 5);
    // the left margin fits the widest y tick label and the axis label beside it
    const l = Math.max(44, Math.ceil(Math.max(...yt.ticks.map(t => size(yt.label(t), "tick").w)) + 8 + (opts.yLabel ? 20 : 4)));
    const svg = s("svg", { viewBox: `0 0 ${w} ${h}`, class: "chart " + (opts.cls || ""), role: "img",
                           "aria-label": opts.title || "chart" });
    const pw = w - l - M.r, ph = h - M.t - M.b;
    const x = v => l + (xr[1] === xr[0] ? pw / 2 : (v - xr[0]) / (xr[1] - xr[0]) * pw);
    const y = v => M.t + ph - (v - yt.lo) / (yt.hi - yt.lo) * ph;
    const labels = placer(svg, w, h);
    const g = s("g", { class: "axes" });
    svg.append(g);
    for (const t of yt.ticks) g.append(s("line", { x1: l, x2: l + pw, y1: y(t), y2: y(t), class: "grid" }));
    for (const t of yt.ticks) labels.put(yt.label(t), "tick", [[l - 6, y(t) + 4, "end"]]);
    const xt = xTicks || [];
    // regular thinning: every k-th tick, k the smallest that leaves room between the widest labels
    const widest = Math.max(0, ...xt.map(([, lab]) => size(lab, "tick").w));
    const gap = xt.length > 1 ? Math.abs(x(xt[1][0]) - x(xt[0][0])) : Infinity;
    const every = Math.max(1, Math.ceil((widest + 8) / gap));
    xt.forEach(([v, lab], i) => {
      if (i % every) return;
      g.append(s("line", { x1: x(v), x2: x(v), y1: M.t + ph, y2: M.t + ph + 4, class: "axis" }));
      labels.put(lab, "tick", [[x(v), M.t + ph + 18, "middle"]]);
    });
    g.append(s("rect", { x: l, y: M.t, width: pw, height: ph, class: "plotarea" }));
    if (opts.yLabel) {
      const z = size(opts.yLabel, "label"), cy = M.t + ph / 2;
      // rotated a quarter turn: its box is the text's box turned about (12, cy)
      labels.reserve({ x0: 12 - z.up, x1: 12 + z.down, y0: cy - z.w / 2, y1: cy + z.w / 2 });
      svg.append(s("text", { x: 12, y: cy, class: "label", transform: `rotate(-90 12 ${cy})`, "text-anchor": "middle" }, opts.yLabel));
    }
    if (opts.xLabel) labels.put(opts.xLabel, "label", [[l + pw / 2, h - 4, "middle"]]);
    return { svg, x, y, pw, ph, yt, w, h, l, labels };
  }

  // horizontal reference lines with their label at the right, moved up or down to a free place: kind limit
  // (dashed), control (dotted), mean (solid)
  function hlines(f, lines) {
    for (const l of lines || []) {
      if (l.y === null || l.y === undefined || !isFinite(l.y) || l.y < f.yt.lo || l.y > f.yt.hi) continue;
      const yy = f.y(l.y), x = f.l + f.pw + 4;
      f.svg.append(s("line", { x1: f.l, x2: f.l + f.pw, y1: yy, y2: yy, class: "ref " + (l.kind || "limit") }));
      const tries = [0, 1, -1, 2, -2, 3, -3].map(k => [x, yy + 4 + 12 * k]);
      f.labels.put(l.text || `${l.label} ${fmt(l.y)}`, "reflabel " + (l.kind || "limit"), tries);
    }
  }

  // the legend in a row above the plot area (the right margin is for the reference lines' labels); items
  // [label, cls] draw a line key, [label, cls, glyph] a point key
  function legend(f, items) {
    let x = f.l;
    for (const [label, cls, glyph] of items.filter(it => it[0])) {
      if (glyph === "circle") f.svg.append(s("circle", { cx: x + 6, cy: 10, r: 3, class: "dot" }));
      else if (glyph) f.svg.append(s("path", { d: mark(glyph, x + 6, 11), class: "dot abnormal" }));
      else f.svg.append(s("line", { x1: x, x2: x + 18, y1: 10, y2: 10, class: "series " + cls }));
      const t = f.labels.put(label, "tick", [[x + (glyph ? 14 : 22), 14]]);
      if (!t) break;
      x += (glyph ? 14 : 22) + size(label, "tick").w + 14;
    }
  }

  // point shapes: "tri" out of limits, "dia" out of control only
  function mark(shape, cx, cy) {
    return shape === "tri" ? `M${cx} ${cy - 7}L${cx + 6} ${cy + 4}L${cx - 6} ${cy + 4}Z`
                           : `M${cx} ${cy - 6}L${cx + 5} ${cy}L${cx} ${cy + 6}L${cx - 5} ${cy}Z`;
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
    legend(f, opts.series.map((se, i) => [se.label, "s" + i]));
    hlines(f, opts.hlines);
    return f.svg;
  }

  // bars: labels [..], groups [{label, values:[..]}] (one bar per group per label), hlines
  function bars(opts) {
    const n = opts.labels.length, k = opts.groups.length;
    const vals = opts.groups.flatMap(g => g.values);
    const yr = extent([...vals, 0, ...(opts.hlines || []).map(l => l.y)]);
    const f = frame(opts, [0, n], yr, opts.labels.map((l, i) => [i + 0.5, l]));
    if (k > 1) legend(f, opts.groups.map((g, gi) => [g.label, "g" + gi + " bar-key"]));
    hlines(f, opts.hlines);
    const bw = f.pw / n * 0.8 / k;
    opts.groups.forEach((g, gi) => g.values.forEach((v, i) => {
      if (v === null || v === undefined) return;
      const x0 = f.x(i + 0.1) + gi * bw, y0 = f.y(Math.max(0, v)), y1 = f.y(Math.min(0, v));
      const bad = opts.bad ? opts.bad(v, i, gi) : false;
      const r = s("rect", { x: x0, y: y0, width: Math.max(1, bw - 1), height: Math.max(1, y1 - y0),
                            class: "bar g" + gi + (bad ? " abnormal" : "") });
      r.append(s("title", {}, `${opts.labels[i]} ${g.label || ""}: ${fmt(v)}`));
      f.svg.append(r);
      if (bad) f.labels.put("▲", "flag", [[x0 + bw / 2, y0 - 4, "middle"], [x0 + bw / 2, y1 + 14, "middle"]]);
    }));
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
    vl.forEach(l => {
      const xx = f.x(l.x);
      f.svg.append(s("line", { x1: xx, x2: xx, y1: M.t, y2: M.t + f.ph, class: "ref " + (l.kind || "limit") }));
      const tries = [0, 1, 2, 3, 4, 5].flatMap(k => [[xx + 3, M.t + 12 + 12 * k], [xx - 3, M.t + 12 + 12 * k, "end"]]);
      f.labels.put(`${l.label} ${fmt(l.x)}`, "reflabel " + (l.kind || "limit"), tries);
    });
    return f.svg;
  }

  // a label cut to fit `room` (user units), ending in "…"; "" when not even one character fits
  function fit(label, cls, room) {
    if (size(label, cls).w <= room) return label;
    for (let n = label.length - 1; n > 0; n--) if (size(label.slice(0, n) + "…", cls).w <= room) return label.slice(0, n) + "…";
    return "";
  }

  // pareto: labels, counts (descending), cumulative share 0..1
  function pareto(opts) {
    const n = opts.labels.length;
    const slot = (W - 60 - M.r) / Math.max(1, n) - 6;  // about the frame's slot width, minus a gap
    const f = frame({ ...opts, cls: "pareto" }, [0, n], [0, Math.max(1, ...opts.counts)],
                    opts.labels.map((l, i) => [i + 0.5, fit(l, "tick", slot)]));
    const top = f.yt.hi, cy = c => f.y(c * top);
    for (const p of [0, 0.5, 0.8, 1]) f.labels.put(`${Math.round(p * 100)} %`, "tick", [[f.l + f.pw + 4, cy(p) + 4]]);
    opts.counts.forEach((v, i) => {
      const r = s("rect", { x: f.x(i + 0.15), y: f.y(v), width: f.pw / n * 0.7, height: f.y(0) - f.y(v), class: "bar g0" });
      r.append(s("title", {}, `${opts.labels[i]}: ${v}`));
      f.svg.append(r);
      f.labels.put(String(v), "tick", [[f.x(i + 0.5), f.y(v) - 4, "middle"], [f.x(i + 0.5), f.y(v) + 14, "middle"]]);
    });
    let d = "";
    opts.cumulative.forEach((c, i) => { d += (i ? "L" : "M") + f.x(i + 0.5) + " " + cy(c); });
    f.svg.append(s("path", { d, class: "series s1" }));
    opts.cumulative.forEach((c, i) => f.svg.append(s("circle", { cx: f.x(i + 0.5), cy: cy(c), r: 3, class: "dot" })));
    return f.svg;
  }

  // control chart: points [{y, label, ooc, ool}], mean, ucl, lcl, low, high. The shapes say which point is
  // abnormal and the legend counts them; a few are also named beside the point when there is room.
  function control(opts) {
    const ys = opts.points.map(p => p.y);
    const refs = [opts.ucl, opts.lcl, opts.low, opts.high].filter(v => v !== null && v !== undefined);
    const yr = extent([...ys, ...refs]);
    const n = opts.points.length;
    const xt = ticks(1, n, 6).ticks.filter(v => v >= 1 && v <= n && Number.isInteger(v)).map(v => [v - 1, String(v)]);
    const f = frame(opts, [0, Math.max(1, n - 1)], yr, xt);
    const ool = opts.points.filter(p => p.ool).length, ooc = opts.points.filter(p => p.ooc && !p.ool).length;
    legend(f, [["value", "", "circle"], ool ? [`outside the limits (${ool})`, "", "tri"] : [],
               ooc ? [`out of control (${ooc})`, "", "dia"] : []]);
    let d = "";
    opts.points.forEach((p, i) => { d += (i ? "L" : "M") + f.x(i).toFixed(1) + " " + f.y(p.y).toFixed(1); });
    f.svg.append(s("path", { d, class: "series s0" }));
    hlines(f, [{ y: opts.high, label: "USL", kind: "limit" }, { y: opts.low, label: "LSL", kind: "limit" },
               { y: opts.ucl, label: "UCL", kind: "control" }, { y: opts.lcl, label: "LCL", kind: "control" },
               { y: opts.mean, label: "mean", kind: "mean" }]);
    const named = ool + ooc <= 5;  // more than a few: the legend's count, and each point's tooltip
    opts.points.forEach((p, i) => {
      const cx = f.x(i), cy = f.y(p.y), bad = p.ool || p.ooc;
      const m = bad ? s("path", { d: mark(p.ool ? "tri" : "dia", cx, cy), class: "dot abnormal" })
                    : s("circle", { cx, cy, r: 3, class: "dot" });
      m.append(s("title", {}, `${p.label}: ${fmt(p.y)}${p.ool ? " — outside the limits" : ""}${p.ooc ? " — out of control" : ""}`));
      f.svg.append(m);
      if (bad && named) {
        f.labels.put(p.ool ? "out of limits" : "out of control", "flag",
                     [[cx + 8, cy - 4], [cx - 8, cy - 4, "end"], [cx + 8, cy + 14], [cx - 8, cy + 14, "end"]]);
      }
    });
    return f.svg;
  }

  // the catalog's units as people write them (station/recipes/words.py writes them the same way)
  const UNITS = { "ug/sqrtHz": "µg/√Hz", "deg/s/sqrtHz": "°/s/√Hz", deg: "°", "deg/s": "°/s", degC: "°C", z: "σ (z-score)" };
  const unit = u => u === null || u === undefined ? "" : UNITS[u] || u;

  return { line, bars, histogram, pareto, control, fmt, unit };
})();
