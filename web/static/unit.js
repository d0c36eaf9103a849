// A unit's whole history: its status, then every attempt (latest open), each expandable into its detail.
"use strict";

const SERIAL = decodeURIComponent(location.pathname.split("/").pop());

async function load(openRun) {
  const msg = document.getElementById("message");
  let h;
  try { h = await api("GET", "/api/v1/units/" + encodeURIComponent(SERIAL)); }
  catch (e) { msg.textContent = e.message; msg.hidden = false; document.getElementById("title").textContent = SERIAL; return; }
  msg.hidden = true;
  document.title = `${h.serial} · NT-ARS`;
  document.getElementById("title").textContent = `${h.serial} (${h.product})`;
  const st = h.status;
  document.getElementById("status").replaceChildren(
    el("span", { class: "big" }, RV.badge(st.status)),
    el("span", {}, `${st.attempts} attempt${st.attempts === 1 ? "" : "s"}`),
    el("span", { class: st.can_test ? "" : "warnmark" }, st.can_test ? `may be tested again: ${st.reason}` : `may not be tested again: ${st.reason}`),
    el("span", { class: "muted" }, `${h.dispositions.length} disposition${h.dispositions.length === 1 ? "" : "s"}`));
  const latest = h.attempts[h.attempts.length - 1].run_id;
  const want = openRun || new URLSearchParams(location.search).get("run") || latest;
  const box = document.getElementById("attempts");
  box.replaceChildren(...h.attempts.slice().reverse().map(rec => {
    const d = RV.detail(rec, h.can_dispose, () => load(rec.run_id));
    const det = el("details", { class: "attempt", id: "run-" + rec.run_id, "data-attempt": rec.attempt },
      el("summary", {},
        el("strong", {}, `Attempt ${rec.attempt}`), RV.badge(rec.effective_outcome),
        rec.effective_outcome !== rec.outcome ? el("span", { class: "muted" }, `(recorded ${rec.outcome})`) : null,
        rec.failure_code ? el("span", { class: "fail" }, rec.failure_code) : null,
        el("span", {}, fmtTime(rec.started_at)),
        el("span", { class: "muted" }, `${rec.station} / ${rec.bay} / slot ${rec.slot}, ${rec.operator}`),
        el("a", { href: "/runs/" + rec.run_id, onclick: e => e.stopPropagation() }, "run record")),
      el("div", { class: "body" }, d.node));
    det.addEventListener("toggle", () => { if (det.open) d.load(); });
    if (rec.run_id === want) { det.open = true; d.load(); }
    return det;
  }));
}

(async () => { await boot("/records"); await load(null); })();
