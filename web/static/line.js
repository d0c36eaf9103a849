// The big screen: every station and bay, live over server-sent events. Made for a wall TV (docs/dashboard.md,
// "The line screen"): grey while all is normal, colour only where a person is needed.
"use strict";

const IN_RUN = ["loading", "running", "paused", "stopping"];
const FIXTURE_WORDS = { FIXTURE_CHECK_DUE: "Fixture check due", FIXTURE_CHECK_FAILED: "Fixture check failed" };

// A tile's word: the outcome, or what the unit is doing. The word's length sets how far it may shrink to fit
// a narrow tile (--chars, line.css); on a 16:9 screen of up to three bays it never has to.
function tileOutcome(s, inRun) {
  if (s.outcome) {
    const e = outcomeBadge(s.outcome);
    e.style.setProperty("--chars", s.outcome.length);
    return e;
  }
  const word = inRun ? "Testing" : "\u2013";
  return el("span", { class: "outcome outcome-pending", style: `--chars:${word.length}` }, word);
}

function slotCell(s, inRun) {
  const abnormal = s.outcome && s.outcome !== "PASS";
  // plain words from the station's catalog (station/recipes/words.py); the code and message in the tooltip
  return el("div", { class: "slot" + (abnormal ? " abnormal" : ""), "data-slot": s.slot, title: failureDetail(s) },
    el("div", { class: "slot-line" }, el("span", { class: "slot-no" }, s.slot),
      el("span", { class: "serial" }, s.serial || "(empty)")),
    tileOutcome(s, inRun),
    abnormal && (s.plain || s.failure_code) ? el("span", { class: "code plain" }, s.plain || s.failure_code) : null,
    abnormal && s.action ? el("span", { class: "code action" }, `\u2192 ${s.action}`) : null);
}

// What the bay needs from a person besides its alarms: an aborted plate to unload. A finished plate waiting
// to be unloaded is normal work (grey).
function holdNote(b) {
  if (b.state !== "idle" || !b.holding) return null;
  return b.last_exit === "abort"
    ? el("span", { class: "hold hold-abort", "data-hold": "abort" }, "\u25A0 Aborted \u2014 unload")
    : el("span", { class: "hold", "data-hold": "done" }, "Plate done \u2014 unload");
}

// The fixture: in colour while its check stops production, else its name in grey.
function fixtureChip(b) {
  const a = (b.alarms || []).find(x => x.code in FIXTURE_WORDS);
  if (a) return el("span", { class: `fixture fixture-${a.code === "FIXTURE_CHECK_FAILED" ? "failed" : "due"}`,
    "data-fixture": a.code, title: b.fixture_id || "" }, `\u25B2 ${FIXTURE_WORDS[a.code]}`);
  if (!b.fixture_id) return null;
  return el("span", { class: "fixture fixture-ok", "data-fixture": b.fixture_check ? "gated" : "ungated",
    title: b.fixture_check ? "production needs a recent passing fixture check" : "" }, `Fixture ${b.fixture_id}`);
}

function figure(label, value, attrs = {}) {
  return el("div", { class: "fig", ...attrs }, el("span", { class: "fig-label" }, label), el("span", { class: "fig-value" }, value));
}

function deviation(actual, plan) {
  const d = Math.round(100 * (actual - plan) / plan);
  return d === 0 ? "on plan" : `${d > 0 ? "+" : "\u2212"}${Math.abs(d)} %`;
}

// Cycle time against the plan: the plate in hand (elapsed) or the last one; units/h and first-pass yield
// counted in units (a unit's first attempt, on this bay, today), as the line's own figures are.
function figures(b, f, inRun, over) {
  const exp = b.last_expected_s ?? b.expected_s;
  const cycle = inRun
    ? figure("Cycle", el("span", { class: "times" + (over ? " over" : "") },
        `Elapsed ${fmtDuration(b.elapsed_s)} / expected ${fmtDuration(b.expected_s)}`,
        over ? el("span", { class: "flag" }, " \u25B2 over time") : null), { "data-fig": "cycle" })
    : b.last_cycle_s
      ? figure("Cycle", el("span", { class: "times last-cycle", "data-cycle": b.last_cycle_s, "data-expected": exp ?? "" },
          `Last cycle ${fmtDuration(b.last_cycle_s)} / expected ${fmtDuration(exp)}`, exp ? ` (${deviation(b.last_cycle_s, exp)})` : ""),
          { "data-fig": "cycle" })
      : figure("Cycle", b.expected_s ? `plan ${fmtDuration(b.expected_s)}` : "\u2013", { "data-fig": "cycle" });
  return el("div", { class: "figs" }, cycle,
    figure("Units/h", f ? f.units_per_hour : 0, { "data-fig": "uph" }),
    figure("First pass", f && f.units ? `${fmtPercent(f.first_pass_yield, 0)} (${f.first_pass}/${f.units})` : "\u2013",
      { "data-fig": "fpy" }));
}

function bayCard(st, b, f) {
  const over = b.elapsed_s !== null && b.expected_s && b.elapsed_s > b.expected_s * 1.1 && ["running", "paused", "stopping"].includes(b.state);
  const step = b.step ? `Step ${b.step.index + 1} of ${b.step.count}: ${b.step.label}` : (b.state === "idle" && !b.holding ? "Waiting for a plate" : "");
  const pct = Math.round(100 * (b.progress || 0));
  // progress and times belong to a plate in hand (an offline bay shows its last word about it)
  const inRun = IN_RUN.includes(b.reported_state) || b.step !== null && b.step !== undefined;
  const alarms = b.alarms || [];
  return el("article", { class: `bay bay-${b.state}`, id: `bay-${st.station}-${b.bay}`, "data-state": b.state },
    el("header", {},
      el("h3", {}, /^bay/i.test(b.bay) ? b.bay : `Bay ${b.bay}`), stateBadge(b.state),
      b.state === "offline" ? el("span", { class: "was" }, `last: ${b.reported_state}`) : null,
      holdNote(b), fixtureChip(b)),
    alarms.length ? el("ul", { class: "alarms" }, alarms.map(a =>
      el("li", { class: `alarm alarm-${a.severity}` }, el("span", { class: "shape", "aria-hidden": "true" }, a.severity === "fault" ? "\u25C6" : "\u25B2"),
        a.plain ? ` ${a.plain} \u2014 ${a.action} (${a.code})` : ` ${a.code}: ${a.message}`, el("span", { class: "since" }, ` since ${new Date(a.since * 1000).toLocaleTimeString()}`)))) : null,
    figures(b, f, inRun, over),
    el("div", { class: "step" }, step),
    inRun ? el("div", { class: "progress", role: "progressbar", "aria-valuemin": 0, "aria-valuemax": 100, "aria-valuenow": pct },
      el("div", { class: "bar", style: `width:${pct}%` }), el("span", { class: "pct" }, `${pct} %`)) : null,
    el("div", { class: "meta" },
      el("span", {}, b.recipe ? `Recipe ${b.recipe}` : ""), el("span", {}, operatorText(b.operator)),
      el("span", { class: "run" }, b.run_uid ? `Run ${b.run_uid}` : "")),
    el("div", { class: "slots" }, (b.slots || []).map(s => slotCell(s, inRun))));
}

// The batch dispatcher starts queued plates as "batch" (web/batches.py): no person to name.
function operatorText(who) { return who === "batch" ? "From the batch queue" : who ? `Operator ${who}` : ""; }

// Columns of bay cards for n bays on a wide screen: the cards fill it, a bay's tiles stay wide enough to read.
function columns(n) { return n <= 3 ? Math.max(1, n) : n <= 4 ? 2 : n <= 6 ? 3 : 4; }

function stationPanel(st, figs) {
  return el("section", { class: "station panel" + (st.online ? "" : " offline"), id: `station-${st.station}`, "data-online": String(st.online) },
    el("header", {}, el("h2", {}, st.station),
      st.online ? el("span", { class: "online" }, "\u25CF online")
                : el("span", { class: "offline-flag" }, `\u26A0 OFFLINE \u2013 no report for ${fmtDuration(st.age_s)}`),
      st.forward_pending ? el("span", { class: "forward" + (st.forward_error ? " abnormal" : "") },
        `${st.forward_pending} record(s) waiting for the central store` + (st.forward_error ? `: ${st.forward_error}` : "")) : null,
      st.recordings ? el("span", { class: "recordings-use" }, `recordings ${(st.recordings.bytes / 1e6).toFixed(0)} MB in ${st.recordings.files} files` +
        (st.recordings.max_total_mb ? ` (kept under ${st.recordings.max_total_mb} MB)` : "") +
        (st.recordings.max_age_days ? ` (kept ${st.recordings.max_age_days} days)` : "")) : null),
    el("div", { class: "bays", style: `--cols:${columns(st.bays.length)}` },
      st.bays.map(b => bayCard(st, b, figs[`${st.station}/${b.bay}`]))));
}

// On top of everything: each bay that needs a person, and why, in its colour.
function attention(stations) {
  const items = [];
  for (const st of stations) for (const b of st.bays) {
    const why = (b.alarms || []).map(a => [a.severity === "fault" ? "fault" : "warning", a.plain || a.code]);
    if (b.state === "idle" && b.holding && b.last_exit === "abort") why.push(["warning", "aborted \u2014 unload the plate"]);
    for (const [sev, text] of why) items.push(el("li", { class: `alarm alarm-${sev}` }, `${sev === "fault" ? "\u25C6" : "\u25B2"} ${st.station} bay ${b.bay}: ${text}`));
  }
  const box = document.getElementById("attention");
  box.replaceChildren(...items);
  box.hidden = items.length === 0;
}

function render(view) {
  const s = view.summary || {};  // null while the records store does not answer
  document.getElementById("units").textContent = s.units ?? "\u2013";
  document.getElementById("fpy").textContent = fmtPercent(s.first_pass_yield);
  document.getElementById("uph").textContent = s.units_per_hour ?? "\u2013";
  document.getElementById("summary").title = view.summary_error || "";
  const figs = Object.fromEntries((s.bays || []).map(f => [`${f.station}/${f.bay}`, f]));
  attention(view.stations);
  document.getElementById("stations").replaceChildren(...view.stations.map(st => stationPanel(st, figs)));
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
