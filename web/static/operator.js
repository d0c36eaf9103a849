// The operator's screen: scan a plate's serial numbers, start, watch, see PASS/FAIL per slot, abort.
"use strict";

const KEY = "nt.operator.bay";  // the station/bay this screen drives, remembered across reloads
let VIEW = null, PATTERN = null, CHOSEN = null, LAST_STATE = null, PENDING = null, PENDING_RESET = null;
let lastTyped = 0;  // when a printable key last reached the Start button (a scanner typing into it)
let LET_GO = false;  // this screen has cleared the held plate: hide its verdicts until the station agrees

// The reason in plain words and what to do come with the station's report (station/recipes/words.py, one
// catalog for the screens, the CLI and the exports); the station's own message stays beside them as detail.
function plainReason(s) {
  return s.plain || s.reason || s.failure_code || "No reason given.";
}

function currentBay() {
  if (!VIEW || !CHOSEN) return null;
  const st = VIEW.stations.find(s => s.station === CHOSEN.station);
  return st ? st.bays.find(b => b.bay === CHOSEN.bay) || null : null;
}
const inputs = () => [...document.querySelectorAll("#slots input.serial")];
const say = (text, bad) => { const m = document.getElementById("message"); m.textContent = text; m.className = bad ? "error" : ""; };

// ---- choosing the bay -----------------------------------------------------------------------------------------
function fillPickers() {
  const sSel = document.getElementById("station"), bSel = document.getElementById("bay");
  const stations = VIEW.stations;
  if (!CHOSEN || !stations.some(s => s.station === CHOSEN.station && s.bays.some(b => b.bay === CHOSEN.bay))) {
    const saved = (localStorage.getItem(KEY) || "").split("/");
    const st = stations.find(s => s.station === saved[0]) || stations[0];
    const bay = st && (st.bays.find(b => b.bay === saved[1]) || st.bays[0]);
    CHOSEN = st && bay ? { station: st.station, bay: bay.bay } : null;
  }
  const names = stations.map(s => s.station).join("|"), bays = CHOSEN ? stations.find(s => s.station === CHOSEN.station).bays.map(b => b.bay).join("|") : "";
  if (sSel.dataset.names !== names) {
    sSel.replaceChildren(...stations.map(s => el("option", { value: s.station }, s.station)));
    sSel.dataset.names = names;
  }
  if (bSel.dataset.names !== bays || bSel.dataset.station !== (CHOSEN && CHOSEN.station)) {
    const st = CHOSEN && stations.find(s => s.station === CHOSEN.station);
    bSel.replaceChildren(...(st ? st.bays : []).map(b => el("option", { value: b.bay }, b.bay)));
    bSel.dataset.names = bays; bSel.dataset.station = CHOSEN ? CHOSEN.station : "";
  }
  if (CHOSEN) { sSel.value = CHOSEN.station; bSel.value = CHOSEN.bay; }
}
function choose(station, bay) {
  const st = VIEW.stations.find(s => s.station === station);
  CHOSEN = { station, bay: bay || (st && st.bays[0] ? st.bays[0].bay : "") };
  localStorage.setItem(KEY, `${CHOSEN.station}/${CHOSEN.bay}`);
  document.getElementById("slots").dataset.plate = "";  // rebuild the inputs for this bay
  LAST_STATE = null; PENDING = null; LET_GO = false;
  render(VIEW);
  if (inputs()[0]) inputs()[0].focus();  // ready for the scanner
}

// ---- the slot inputs ------------------------------------------------------------------------------------------
function buildSlots(n) {
  const box = document.getElementById("slots");
  const key = `${CHOSEN.station}/${CHOSEN.bay}/${n}`;
  if (box.dataset.plate === key) return;
  box.dataset.plate = key;
  box.replaceChildren(...Array.from({ length: n }, (_, i) => el("div", { class: "op-slot", id: `op-slot-${i + 1}` },
    el("label", { for: `serial-${i + 1}` }, `Slot ${i + 1}`),
    el("input", { id: `serial-${i + 1}`, class: "serial", "data-slot": i + 1, autocomplete: "off", spellcheck: "false",
                  maxlength: 64, onkeydown: onSlotKey, oninput: onSlotInput }),
    el("span", { class: "check", id: `check-${i + 1}` }),
    el("div", { class: "result", id: `result-${i + 1}` }))));
}

// The plate on the bay is the operator's until she lets go: "New plate" or the first scan of the next plate
// clears its verdicts here and on the station, which then takes queued work again.
async function letGo() {
  const bay = currentBay();
  if (!bay || !bay.holding || LET_GO) return;
  LET_GO = true;
  renderResults(bay);
  try {
    await api("POST", `/api/v1/stations/${encodeURIComponent(CHOSEN.station)}/bays/${encodeURIComponent(CHOSEN.bay)}/commands`,
              { type: "clear" });
  } catch (err) { LET_GO = false; say(`The last plate is not cleared: ${err.detail}`, true); render(VIEW); }
}
function onSlotInput() { checkSlots(); letGo(); }

// A keyboard-wedge scanner ends each code with Enter: move on, never submit.
function onSlotKey(e) {
  if (e.key !== "Enter") return;
  e.preventDefault();
  const all = inputs(), i = all.indexOf(e.target);
  e.target.value = e.target.value.trim().toUpperCase();
  checkSlots();
  if (i + 1 < all.length) { all[i + 1].focus(); all[i + 1].select(); } else document.getElementById("start").focus();
}

function serialProblems() {
  const re = PATTERN ? new RegExp(`^(?:${PATTERN})$`) : null, seen = {}, problems = {};
  inputs().forEach((inp, i) => {
    const v = inp.value.trim();
    if (!v) return;
    if (re && !re.test(v)) problems[i + 1] = "not a valid serial number";
    else if (seen[v]) problems[i + 1] = `also in slot ${seen[v]}`;
    else seen[v] = i + 1;
  });
  return problems;
}
function checkSlots() {
  const problems = serialProblems();
  inputs().forEach((inp, i) => {
    const p = problems[i + 1], mark = document.getElementById(`check-${i + 1}`);
    inp.classList.toggle("invalid", !!p);
    mark.textContent = p ? `\u2716 ${p}` : (inp.value.trim() ? "\u2714" : "");
    mark.className = "check" + (p ? " bad" : "");
  });
  return problems;
}

// ---- start and abort ------------------------------------------------------------------------------------------
async function start() {
  const bay = currentBay();
  if (!bay) return;
  const problems = checkSlots();
  if (Object.keys(problems).length) {
    const [slot, p] = Object.entries(problems)[0];
    say(`Slot ${slot}: ${p}. Fix it before starting.`, true);
    document.getElementById(`serial-${slot}`).focus();
    return;
  }
  const serials = inputs().map(inp => inp.value.trim().toUpperCase() || null);
  if (!serials.some(s => s)) { say("Scan at least one unit first.", true); inputs()[0].focus(); return; }
  try {
    const c = await api("POST", `/api/v1/stations/${encodeURIComponent(CHOSEN.station)}/bays/${encodeURIComponent(CHOSEN.bay)}/commands`,
                        { type: "start", serials });
    PENDING = c.id;
    say(`Start sent to bay ${CHOSEN.bay}; waiting for the station\u2026`);
  } catch (err) { say(`Not started: ${err.detail}`, true); }
}

function askAbort() {
  document.getElementById("abort-bay").textContent = `${CHOSEN.station} / bay ${CHOSEN.bay}`;
  document.getElementById("abort-reason").value = "";
  document.getElementById("confirm-abort").showModal();
  document.getElementById("abort-no").focus();  // the safe choice has the focus
}
async function abort() {
  document.getElementById("confirm-abort").close();
  const reason = document.getElementById("abort-reason").value.trim() || null;
  try {
    await api("POST", `/api/v1/stations/${encodeURIComponent(CHOSEN.station)}/bays/${encodeURIComponent(CHOSEN.bay)}/commands`,
              { type: "abort", reason });
    say("Abort sent.");
  } catch (err) { say(`Not aborted: ${err.detail}`, true); }
}

// A faulted bay (an e-stop, a gimbal alarm) takes plates again only after a technician's reset: the station
// clears the drives' latch and reads them again; the command's answer says whether it really cleared.
function askReset() {
  const bay = currentBay();
  document.getElementById("reset-bay").textContent = `${CHOSEN.station} / bay ${CHOSEN.bay}`;
  document.getElementById("reset-alarms").textContent = ((bay && bay.alarms) || []).map(a => `${a.code}: ${a.message}`).join("; ");
  document.getElementById("reset-reason").value = "";
  document.getElementById("confirm-reset").showModal();
  document.getElementById("reset-no").focus();  // the safe choice has the focus
}
async function reset() {
  document.getElementById("confirm-reset").close();
  const reason = document.getElementById("reset-reason").value.trim() || null;
  try {
    const c = await api("POST", `/api/v1/stations/${encodeURIComponent(CHOSEN.station)}/bays/${encodeURIComponent(CHOSEN.bay)}/commands`,
                        { type: "reset", reason });
    PENDING_RESET = c.id;
    say("Reset sent; the station is clearing and re-reading the drives\u2026");
  } catch (err) { say(`Not reset: ${err.detail}`, true); }
}

// ---- drawing --------------------------------------------------------------------------------------------------
function renderResults(bay) {
  const bySlot = Object.fromEntries((bay.slots || []).map(s => [s.slot, s]));
  const gone = LET_GO && bay.holding;  // cleared here, the station's next report will say so
  inputs().forEach((inp, i) => {
    const s = gone ? null : bySlot[i + 1], box = document.getElementById(`result-${i + 1}`);
    if (!s || !s.outcome) {
      box.replaceChildren(s && s.serial && bay.state !== "idle" ? el("span", { class: "testing" }, "testing\u2026") : "");
      box.className = "result";
      return;
    }
    const bad = s.outcome !== "PASS";
    box.className = `result big result-${s.outcome}` + (bad ? " abnormal" : "");
    box.replaceChildren(...[outcomeBadge(s.outcome), el("span", { class: "res-serial" }, s.serial || ""),
      bad ? el("span", { class: "reason" }, plainReason(s)) : null,
      bad && s.action ? el("span", { class: "action" }, `\u2192 ${s.action}`) : null,
      bad && s.reason && plainReason(s) !== s.reason ? el("span", { class: "detail" }, failureDetail(s)) : null].filter(Boolean));
  });
}

function render(view) {
  VIEW = view;
  PATTERN = view.serial_pattern;
  fillPickers();
  const bay = currentBay();
  const startBtn = document.getElementById("start"), abortBtn = document.getElementById("abort");
  if (!bay) {
    document.getElementById("bay-state").replaceChildren(el("span", { class: "muted" }, "no station has reported"));
    startBtn.disabled = true; abortBtn.hidden = true;
    return;
  }
  buildSlots(bay.plate_size);
  if (!bay.holding) LET_GO = false;
  document.getElementById("bay-state").replaceChildren(stateBadge(bay.state));
  const busy = ["loading", "running", "paused", "stopping"].includes(bay.state);
  // a plate that has just finished is unloaded next: clear the scans and wait for the first of the next plate
  if (LAST_STATE && LAST_STATE !== "idle" && LAST_STATE !== "offline" && bay.state === "idle") {
    inputs().forEach(inp => { inp.value = ""; });
    checkSlots();
    inputs()[0].focus();
    say(bay.last_exit === "abort" ? "Aborted \u2014 unload the plate." : "Plate finished. Unload it, then scan the next one.");
  }
  if (busy) {  // the inputs show what is on the plate in hand
    const bySlot = Object.fromEntries((bay.slots || []).map(s => [s.slot, s]));
    inputs().forEach((inp, i) => { inp.value = (bySlot[i + 1] && bySlot[i + 1].serial) || ""; });
  }
  inputs().forEach(inp => { inp.readOnly = busy; });
  LAST_STATE = bay.state;
  startBtn.disabled = bay.state !== "idle" || !ME.permissions.includes("run.start");
  abortBtn.hidden = !busy || !ME.permissions.includes("run.control");
  document.getElementById("reset").hidden = bay.state !== "faulted" || !ME.permissions.includes("run.pause");

  const held = bay.state === "idle" && bay.holding && !LET_GO;
  const step = bay.step ? `Step ${bay.step.index + 1} of ${bay.step.count}: ${bay.step.label}`
    : held ? (bay.last_exit === "abort" ? "Aborted \u2014 unload the plate" : "Plate done \u2014 unload it, then scan the next plate")
    : bay.state === "idle" ? "Ready for a plate"
    : bay.state === "loading" ? "Loading the plate\u2026" : ["running", "paused"].includes(bay.state) ? "Starting\u2026" : "";
  document.getElementById("step").dataset.held = held ? (bay.last_exit === "abort" ? "aborted" : "done") : "";
  document.getElementById("step").textContent = step;
  const pct = Math.round(100 * (bay.progress || 0));
  document.getElementById("bar").style.width = `${pct}%`;
  document.getElementById("pct").textContent = `${pct} %`;
  document.getElementById("progress").setAttribute("aria-valuenow", pct);
  const inRun = busy || bay.state === "faulted";  // an idle bay's bar would only repeat the last plate's 100 %
  document.getElementById("progress").hidden = !inRun;
  document.getElementById("times").textContent = inRun && bay.elapsed_s !== null && bay.elapsed_s !== undefined
    ? `Elapsed ${fmtDuration(bay.elapsed_s)} / expected ${fmtDuration(bay.expected_s)}` : "";
  document.getElementById("alarms").replaceChildren(...(bay.alarms || []).map(a =>
    el("li", { class: `alarm alarm-${a.severity}` }, el("span", { class: "shape", "aria-hidden": "true" }, "\u25C6"),
      a.plain ? ` ${a.plain} \u2014 ${a.action}` : ` ${a.code}: ${a.message}`,
      a.plain ? el("span", { class: "detail" }, ` (${a.code}: ${a.message})`) : null)));
  renderResults(bay);

  if (PENDING) {  // what became of our start
    const c = (bay.commands || []).find(x => x.id === PENDING);
    if (c && c.status === "failed") { say(`The station did not start: ${c.message}`, true); PENDING = null; }
    else if (c && c.status === "ok") { say(`Running: started by ${c.operator}.`); PENDING = null; }
  }
  if (PENDING_RESET) {
    const c = (bay.commands || []).find(x => x.id === PENDING_RESET);
    if (c && c.status === "failed") { say(`Not reset: ${c.message}`, true); PENDING_RESET = null; }
    else if (c && c.status === "ok") { say(c.message || "Reset."); PENDING_RESET = null; }
  }
}

(async () => {
  await boot("/operator");
  document.getElementById("operator-name").textContent = `Operator: ${ME.username}`;
  document.getElementById("station").addEventListener("change", e => choose(e.target.value, null));
  document.getElementById("bay").addEventListener("change", e => choose(CHOSEN.station, e.target.value));
  const startBtn = document.getElementById("start");
  startBtn.addEventListener("click", start);
  // a scanner that keeps typing after the last slot must not press Start with its Enter
  startBtn.addEventListener("keydown", e => {
    if (e.key.length === 1) { lastTyped = Date.now(); e.preventDefault(); say("The plate is full: press Start when ready.", true); }
    else if (e.key === "Enter" && Date.now() - lastTyped < 1500) e.preventDefault();
  });
  document.getElementById("clear").addEventListener("click", () => {
    inputs().forEach(inp => { inp.value = ""; }); checkSlots(); say(""); letGo(); if (inputs()[0]) inputs()[0].focus();
  });
  document.getElementById("abort").addEventListener("click", askAbort);
  document.getElementById("abort-yes").addEventListener("click", abort);
  document.getElementById("abort-no").addEventListener("click", () => document.getElementById("confirm-abort").close());
  document.getElementById("reset").addEventListener("click", askReset);
  document.getElementById("reset-yes").addEventListener("click", reset);
  document.getElementById("reset-no").addEventListener("click", () => document.getElementById("confirm-reset").close());
  render(await api("GET", "/api/v1/line"));
  if (inputs()[0]) inputs()[0].focus();
  lineStream(render, up => document.body.classList.toggle("link-down", !up));
})();
