// Shared by the unit and run pages: one attempt's detail (facts, measurements against limits, parameters of
// the unit and the host, plots from the recording, the download, dispositions, the audit trail, the form).
"use strict";

const RV = (() => {
  const f = v => Charts.fmt(v);

  function badge(o) { return el("span", { class: "badge" + (o === "PASS" ? "" : " bad") }, o); }

  function facts(rec) {
    const rows = [
      ["Started", fmtTime(rec.started_at)], ["Ended", fmtTime(rec.ended_at)],
      ["Station / bay / slot", `${rec.station} / ${rec.bay} / ${rec.slot}`], ["Operator", rec.operator],
      ["Recipe", `${rec.recipe_name} ${rec.recipe_version}`], ["Software", rec.software_version],
      ["Fixture", rec.fixture_id], ["Recipe SHA-256", el("span", { class: "mono" }, rec.recipe_sha256.slice(0, 16) + "…")],
    ];
    if (rec.failure_code) rows.unshift(["Failure", failure(rec)]);
    if (rec.effective_outcome !== rec.outcome) {
      rows.unshift(["Effective outcome", el("span", {}, badge(rec.effective_outcome), " (by disposition; recorded ", badge(rec.outcome), ")")]);
    }
    return el("table", { class: "data facts" }, el("tbody", {}, rows.map(([k, v]) => el("tr", {}, el("th", {}, k), el("td", {}, v)))));
  }

  // The failure in plain words and what to do, the station's own message below it for a technician; the
  // message names the code itself ("noise.accel = 3025 ug/sqrtHz is outside …"), so it is not said twice.
  function failure(rec) {
    const w = rec.failure_words || {}, msg = rec.failure_message || "";
    const station = msg.startsWith(rec.failure_code) ? msg : `${rec.failure_code}${msg ? ": " + msg : ""}`;
    return el("span", { class: "failure" }, w.plain ? el("span", { class: "fail" }, w.plain) : null,
      w.action ? el("span", {}, ` — ${w.action}`) : null,
      el("span", { class: w.plain ? "muted mono station-msg" : "fail" }, w.plain ? ` (${station})` : station));
  }

  // What failed, first: each failing measurement in plain words with its numbers
  function failingList(rec) {
    if (!rec.failing_words || !rec.failing_words.length) return null;
    // the one that decided the verdict (the failure code) first
    const fs = [...rec.failing_words].sort((a, b) => (b.name === rec.failure_code) - (a.name === rec.failure_code));
    return el("div", { class: "failing-first" }, el("h3", {}, `Failing (${fs.length})`),
      el("ul", { class: "failing-list" }, fs.map(f => el("li", { "data-name": f.name },
        el("span", { class: "fail" }, f.plain || f.name), f.action ? ` — ${f.action}` : "",
        el("span", { class: "muted mono" }, ` ${f.name}`)))));
  }

  function measurements(ms, code) {
    // failing first, then in the station's order
    ms = [...ms.filter(m => m.outcome === "FAIL"), ...ms.filter(m => m.outcome !== "FAIL")];
    ms = [...ms.filter(m => m.name === code), ...ms.filter(m => m.name !== code)];
    const body = ms.map(m => {
      const failing = m.outcome === "FAIL";
      return el("tr", { class: failing ? "failing" : "", "data-name": m.name },
        el("td", {}, m.name),
        el("td", { class: "num" + (failing ? " fail" : "") }, f(m.value)),
        el("td", {}, Charts.unit(m.unit)),
        el("td", { class: "num" }, m.low === null ? "" : f(m.low)),
        el("td", { class: "num" }, m.high === null ? "" : f(m.high)),
        el("td", {}, failing ? el("span", { class: "fail" }, "FAIL") : el("span", { class: m.outcome === "SKIP" ? "muted" : "" }, m.outcome)));
    });
    return el("div", { class: "scroll" }, el("table", { class: "data measurements" },
      el("thead", {}, el("tr", {}, ["Measurement", "Value", "Unit", "Low", "High", "Result"].map((h, i) =>
        el("th", { class: [1, 3, 4].includes(i) ? "num" : "" }, h)))),
      el("tbody", {}, body)));
  }

  function parameters(pairs) {
    return el("div", { class: "scroll" }, el("table", { class: "data parameters" },
      el("thead", {}, el("tr", {}, ["Parameter", "Unit's value", "Host's value", "Host σ", "Host − unit"].map((h, i) =>
        el("th", { class: i ? "num" : "" }, h)))),
      el("tbody", {}, pairs.map(p => el("tr", {},
        el("td", {}, p.name, p.unit ? el("span", { class: "muted" }, ` ${Charts.unit(p.unit)}`) : null),
        el("td", { class: "num" }, f(p.unit_value)), el("td", { class: "num" }, f(p.host_value)),
        el("td", { class: "num" }, f(p.host_sigma)), el("td", { class: "num" }, f(p.difference)))))));
  }

  function plot(title, svg, note) {
    return el("figure", { class: "plot" }, el("h4", {}, title), svg, note ? el("p", { class: "note" }, note) : null);
  }

  function plotsFrom(p) {
    const out = [];
    if (p.faces.length) {
      const labels = p.faces.map(x => `${x.face} ${x.phase === "face-pass2" ? "2" : "1"}`);
      out.push(plot("Accelerometer mean per face (raw, g)", Charts.bars({
        labels, yLabel: "g", title: "accelerometer mean per face",
        groups: ["x", "y", "z"].map((a, i) => ({ label: a, values: p.faces.map(x => x.mean_g[i]) })),
        hlines: [{ y: 1, text: "+1 g", kind: "mean" }, { y: -1, text: "−1 g", kind: "mean" }],
      }), "Each face's capture, both passes: the face's axis reads about ±1 g, the others about 0."));
    }
    const turns = [...p.turns.map(t => ({ ...t, label: `${t.phase} (bias removed)` })),
                   ...p.verify_turns.map(t => ({ ...t, label: `verify ${t.name}` }))];
    if (turns.length) {
      out.push(plot("Gyro turn integrals (deg)", Charts.line({
        title: "gyro turn integrals", xLabel: "s from the turn's start", yLabel: "deg",
        series: turns.map(t => ({ x: t.curve.t, y: t.curve.angle, label: t.label })),
        hlines: [{ y: 360, text: "+360°", kind: "mean" }, { y: -360, text: "−360°", kind: "mean" }],
      }), turns.map(t => t.bias_corrected_deg !== undefined
        ? `${t.phase}: ${f(t.bias_corrected_deg)}° (raw ${f(t.integral_deg)}°, bias ${f(t.bias_dps)} °/s)`
        : `verify ${t.name}: ${f(t.integral_deg)}° for ${f(t.degrees)}° commanded`).join("; ")));
    }
    if (p.verify.length) {
      const poses = p.verify.map(v => v.pose);
      const get = (v, k) => (v.errors[k] || {});
      const lim = k => { const e = p.verify.map(v => get(v, k)).find(e => e.high !== undefined) || {}; return e; };
      const angle = lim("roll_err");
      out.push(plot("Verification errors per pose (deg)", Charts.bars({
        labels: poses, yLabel: "deg", title: "verification angle errors",
        groups: [{ label: "roll", values: p.verify.map(v => get(v, "roll_err").value) },
                 { label: "pitch", values: p.verify.map(v => get(v, "pitch_err").value) }],
        bad: (val, i, g) => get(p.verify[i], g ? "pitch_err" : "roll_err").outcome === "FAIL",
        hlines: [{ y: angle.high, label: "high", kind: "limit" }, { y: angle.low, label: "low", kind: "limit" }],
      })));
      const vec = lim("vector_err"), norm = lim("norm_err");
      out.push(plot("Verification errors per pose (mg)", Charts.bars({
        labels: poses, yLabel: "mg", title: "verification norm and vector errors",
        groups: [{ label: "norm", values: p.verify.map(v => get(v, "norm_err").value) },
                 { label: "vector", values: p.verify.map(v => get(v, "vector_err").value) }],
        bad: (val, i, g) => get(p.verify[i], g ? "vector_err" : "norm_err").outcome === "FAIL",
        hlines: [{ y: vec.high, label: "vector high", kind: "limit" }, { y: norm.high, label: "norm high", kind: "limit" },
                 { y: norm.low, label: "norm low", kind: "limit" }],
      })));
    }
    if (p.trace.t.length) {
      out.push(plot("Roll and pitch through the run (deg)", Charts.line({
        title: "roll and pitch", xLabel: "s", yLabel: "deg", breakJumps: 180,
        series: [{ x: p.trace.t, y: p.trace.roll, label: "roll" }, { x: p.trace.t, y: p.trace.pitch, label: "pitch" }],
      }), `${p.samples} samples recorded; every ${Math.max(1, Math.round(p.samples / p.trace.t.length))}th shown.`));
    }
    return out;
  }

  async function loadPlots(rec, box) {
    if (!rec.recording.plots) { box.replaceChildren(el("p", { class: "warnmark" }, `No plots: ${rec.recording.reason}`)); return; }
    box.replaceChildren(el("p", { class: "muted" }, "Reading the recording…"));
    try {
      const p = await api("GET", rec.recording.plots);
      const items = plotsFrom(p);
      if (p.truncated) items.unshift(el("p", { class: "warnmark" }, `The recording ends early (${p.error}); plotted up to its end.`));
      box.replaceChildren(...(items.length ? items : [el("p", { class: "muted" }, p.error || "Nothing to plot.")]));
    } catch (e) { box.replaceChildren(el("p", { class: "error" }, e.message)); }
  }

  function download(rec) {
    const r = rec.recording;
    // a recording the station's retention policy removed says so (the removal is audited), not a broken link
    if (r.removed) return el("p", { class: "muted retention" }, r.reason.charAt(0).toUpperCase() + r.reason.slice(1));
    if (!r.available) return el("p", { class: "warnmark" }, `Recording not available: ${r.reason}`);
    return el("p", {}, el("a", { href: r.download, class: "download", download: "" }, "Download this unit's MCAP recording"),
      el("span", { class: "muted" }, " (its channels and the plate's shared ones) · "),
      el("a", { href: r.plate_download, class: "download-plate", download: "" }, "the plate's whole file"),
      el("span", { class: "muted" }, ` ${(r.size / 1e6).toFixed(1)} MB, SHA-256 `), el("span", { class: "mono" }, (r.sha256 || "").slice(0, 16) + "…"));
  }

  function dispositions(ds) {
    if (!ds.length) return el("p", { class: "muted" }, "No dispositions.");
    return el("table", { class: "data dispositions" },
      el("thead", {}, el("tr", {}, ["When", "Who", "Kind", "New outcome", "Justification", "Details"].map(h => el("th", {}, h)))),
      el("tbody", {}, ds.map(d => el("tr", {}, el("td", {}, fmtTime(d.at)), el("td", {}, d.actor), el("td", {}, d.kind),
        el("td", {}, d.new_outcome ? badge(d.new_outcome) : ""), el("td", {}, d.justification),
        el("td", {}, d.details ? Object.entries(d.details).map(([k, v]) => `${k} → ${said(v)}`).join("; ") : "")))));
  }

  // An audit event in words: what changed, by whom, and why. A disposition's event carries the decision
  // itself; any other action lists the fields that changed, old → new.
  const KINDS = { override: "Overrode the outcome", retest: "Allowed one more attempt (retest)", scrap: "Scrapped the unit",
                  correction: "Corrected the record" };
  const said = v => v === null || v === undefined ? "nothing" : typeof v === "object" ? Object.entries(v).map(([k, x]) => `${k} ${said(x)}`).join(", ") : String(v);
  function auditWords(a) {
    const before = a.before || {}, after = a.after || {};
    if (a.action.startsWith("disposition.") && after.kind) {
      const what = [KINDS[after.kind] || `Disposition ${after.kind}`];
      if (after.kind === "override") what[0] += `: ${before.outcome || "?"} → ${after.new_outcome}`;
      if (after.kind === "correction" && after.details) {
        what[0] += ": " + Object.entries(after.details).map(([k, v]) => `${k} → ${said(v)}`).join("; ");
      }
      return [what[0] + ".", after.justification ? el("span", { class: "why" }, ` Why: “${after.justification}”`) : null];
    }
    const keys = [...new Set([...Object.keys(before), ...Object.keys(after)])]
      .filter(k => JSON.stringify(before[k]) !== JSON.stringify(after[k]));
    return [`${a.action.replace(/[._]/g, " ")}${keys.length ? ": " : ""}` +
            keys.map(k => `${k} ${k in before ? said(before[k]) + " → " : ""}${said(after[k])}`).join("; ")];
  }

  function audit(events) {
    if (!events) return null;
    return el("div", {}, el("h3", {}, "Audit trail"), events.length ? el("table", { class: "data audit" },
      el("thead", {}, el("tr", {}, ["When", "Who", "What"].map(h => el("th", {}, h)))),
      el("tbody", {}, events.map(a => el("tr", { "data-seq": a.seq, title: `audit event ${a.seq}, ${a.action}` },
        el("td", {}, fmtTime(a.at)), el("td", {}, a.actor), el("td", {}, auditWords(a))))))
      : el("p", { class: "muted" }, "No audit events for this run."));
  }

  // The server decides (disposition.add); the form is only offered to roles that have it.
  function form(rec, onDone) {
    const kind = el("select", { name: "kind", id: `kind-${rec.run_id}` },
      ["override", "retest", "scrap", "correction"].map(k => el("option", { value: k }, k)));
    const outcome = el("select", { name: "new_outcome", id: `new-outcome-${rec.run_id}` },
      ["PASS", "FAIL"].map(k => el("option", { value: k }, k)));
    const details = el("textarea", { name: "details", placeholder: '{"field": "corrected value"}', rows: 2 });
    const why = el("textarea", { name: "justification", required: true, minlength: 3, maxlength: 4000,
                                 placeholder: "Why (kept in the audit trail for good)" });
    const msg = el("span", { role: "status" });
    const outRow = [el("label", { for: outcome.id }, "New outcome"), outcome];
    const detRow = [el("label", {}, "Details (JSON)"), details];
    const sync = () => {
      outRow.forEach(e => { e.hidden = kind.value !== "override"; });
      detRow.forEach(e => { e.hidden = kind.value !== "correction"; });
    };
    kind.addEventListener("change", sync);
    const fm = el("form", { class: "disposition", "data-run": rec.run_id },
      el("label", { for: kind.id }, "Disposition"), kind, ...outRow, ...detRow,
      el("label", {}, "Justification"), why,
      el("div", { class: "actions" }, el("button", { type: "submit" }, "Append disposition"), msg));
    fm.addEventListener("submit", async e => {
      e.preventDefault();
      const body = { kind: kind.value, justification: why.value };
      if (kind.value === "override") body.new_outcome = outcome.value;
      if (kind.value === "correction") {
        try { body.details = JSON.parse(details.value || "{}"); } catch (err) { msg.className = "error"; msg.textContent = "Details must be JSON"; return; }
      }
      try {
        await api("POST", `/api/v1/runs/${rec.run_id}/dispositions`, body);
        msg.className = "ok-msg"; msg.textContent = "Appended.";
        if (onDone) onDone();
      } catch (err) { msg.className = "error"; msg.textContent = err.message; }
    });
    sync();
    return el("div", {}, el("h3", {}, "Append a disposition"), fm);
  }

  // The whole detail of one attempt; plots are read when `box` is shown (call the returned loader).
  function detail(rec, canDispose, onDone) {
    const plots = el("div", { class: "plots" });
    // what failed leads; the measurements (failing first) beside the run's facts, so both are above the fold
    const node = el("div", { class: "detail" }, failingList(rec),
      el("div", { class: "tables" },
        el("div", {}, el("h3", {}, `Measurements (${rec.measurements.length}${rec.failing.length ? `, ${rec.failing.length} failing` : ""})`), measurements(rec.measurements, rec.failure_code)),
        el("div", {}, facts(rec), download(rec))),
      el("h3", {}, "Parameters: unit and host"), parameters(rec.parameter_pairs),
      el("h3", {}, "Plots from the recording"), plots,
      el("h3", {}, "Dispositions"), dispositions(rec.dispositions),
      audit(rec.audit),
      canDispose ? form(rec, onDone) : null);
    let loaded = false;
    return { node, load: () => { if (!loaded) { loaded = true; loadPlots(rec, plots); } } };
  }

  return { badge, detail };
})();
