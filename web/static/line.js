// The big screen: every station and bay, live over server-sent events.
"use strict";

function slotCell(s) {
  const abnormal = s.outcome && s.outcome !== "PASS";
  // plain words from the station's catalog (station/recipes/words.py); the code and message in the tooltip
  return el("div", { class: "slot" + (abnormal ? " abnormal" : ""), "data-slot": s.slot, title: failureDetail(s) },
    el("span", { class: "slot-no" }, s.slot),
    el("span", { class: "serial" }, s.serial || "(empty)"),
    outcomeBadge(s.outcome),
    abnormal && (s.plain || s.failure_code) ? el("span", { class: "code plain" }, s.plain || s.failure_code) : null,
    abnormal && s.action ? el("span", { class: "code action" }, `\u2192 ${s.action}`) : null);
}

function bayCard(st, b) {
  const over = b.elapsed_s !== null && b.expected_s && b.elapsed_s > b.expected_s * 1.1 && ["running", "paused", "stopping"].includes(b.state);
  const step = b.step ? `Step ${b.step.index + 1} of ${b.step.count}: ${b.step.label}` : (b.state === "idle" ? "Waiting for a plate" : "");
  const pct = Math.round(100 * (b.progress || 0));
  // progress and times belong to a plate in hand (an offline bay shows its last word about it)
  const inRun = ["loading", "running", "paused", "stopping"].includes(b.reported_state) || b.step !== null && b.step !== undefined;
  return el("article", { class: `bay bay-${b.state}`, id: `bay-${st.station}-${b.bay}`, "data-state": b.state },
    el("header", {},
      el("h3", {}, `Bay ${b.bay}`), stateBadge(b.state),
      b.state === "offline" ? el("span", { class: "was" }, `last: ${b.reported_state}`) : null),
    el("div", { class: "meta" },
      el("span", {}, b.recipe ? `Recipe ${b.recipe}` : ""), el("span", {}, b.operator ? `Operator ${b.operator}` : ""),
      el("span", { class: "run" }, b.run_uid ? `Run ${b.run_uid}` : "")),
    el("div", { class: "step" }, step),
    inRun ? el("div", { class: "progress", role: "progressbar", "aria-valuemin": 0, "aria-valuemax": 100, "aria-valuenow": pct },
      el("div", { class: "bar", style: `width:${pct}%` }), el("span", { class: "pct" }, `${pct} %`)) : null,
    inRun ? el("div", { class: "times" + (over ? " over" : "") },
      `Elapsed ${fmtDuration(b.elapsed_s)} / expected ${fmtDuration(b.expected_s)}`,
      over ? el("span", { class: "flag" }, " \u25B2 over time") : null) : null,
    // between plates: how long the last one took against the recipe's prediction
    !inRun && b.last_cycle_s ? el("div", { class: "times last-cycle", "data-cycle": b.last_cycle_s, "data-expected": b.last_expected_s ?? b.expected_s ?? "" },
      `Last cycle ${fmtDuration(b.last_cycle_s)} / expected ${fmtDuration(b.last_expected_s ?? b.expected_s)}`) : null,
    el("div", { class: "slots" }, (b.slots || []).map(slotCell)),
    (b.alarms && b.alarms.length) ? el("ul", { class: "alarms" }, b.alarms.map(a =>
      el("li", { class: `alarm alarm-${a.severity}` }, el("span", { class: "shape", "aria-hidden": "true" }, a.severity === "fault" ? "\u25C6" : "\u25B2"),
        a.plain ? ` ${a.plain} \u2014 ${a.action} (${a.code})` : ` ${a.code}: ${a.message}`, el("span", { class: "since" }, ` since ${new Date(a.since * 1000).toLocaleTimeString()}`)))) : null);
}

function stationPanel(st) {
  return el("section", { class: "station panel" + (st.online ? "" : " offline"), id: `station-${st.station}`, "data-online": String(st.online) },
    el("header", {}, el("h2", {}, st.station),
      st.online ? el("span", { class: "online" }, "\u25CF online")
                : el("span", { class: "offline-flag" }, `\u26A0 OFFLINE \u2013 no report for ${fmtDuration(st.age_s)}`),
      st.forward_pending ? el("span", { class: "forward" + (st.forward_error ? " abnormal" : "") },
        `${st.forward_pending} record(s) waiting for the central store` + (st.forward_error ? `: ${st.forward_error}` : "")) : null,
      st.recordings ? el("span", { class: "recordings-use" }, `recordings ${(st.recordings.bytes / 1e6).toFixed(0)} MB in ${st.recordings.files} files` +
        (st.recordings.max_total_mb ? ` (kept under ${st.recordings.max_total_mb} MB)` : "") +
        (st.recordings.max_age_days ? ` (kept ${st.recordings.max_age_days} days)` : "")) : null),
    el("div", { class: "bays" }, st.bays.map(b => bayCard(st, b))));
}

function render(view) {
  const s = view.summary || {};  // null while the records store does not answer
  document.getElementById("units").textContent = s.units ?? "\u2013";
  document.getElementById("fpy").textContent = fmtPercent(s.first_pass_yield);
  document.getElementById("uph").textContent = s.units_per_hour ?? "\u2013";
  document.getElementById("summary").title = view.summary_error || "";
  document.getElementById("stations").replaceChildren(...view.stations.map(stationPanel));
  document.getElementById("none").hidden = view.stations.length > 0;
  document.body.dataset.version = view.version;
}

function setLive(up) {
  const e = document.getElementById("live");
  e.textContent = up ? "\u25CF live" : "\u26A0 connection lost \u2013 reconnecting";
  e.classList.toggle("abnormal", !up);
}

(async () => {
  await boot("/");
  render(await api("GET", "/api/v1/line"));
  lineStream(render, setLive);
  const clock = document.getElementById("clock");
  const tick = () => { clock.textContent = new Date().toLocaleTimeString(); };
  tick();
  setInterval(tick, 1000);
})();
