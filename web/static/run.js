// One run's complete record: the attempt's detail plus its place in the hash chain.
"use strict";

const RUN_ID = location.pathname.split("/").pop();

async function load() {
  const msg = document.getElementById("message");
  let rec;
  try { rec = await api("GET", "/api/v1/runs/" + encodeURIComponent(RUN_ID)); }
  catch (e) { msg.textContent = e.message; msg.hidden = false; return; }
  document.title = `${rec.serial} attempt ${rec.attempt} · NT-ARS`;
  document.getElementById("title").textContent = `${rec.serial}, attempt ${rec.attempt}`;
  document.getElementById("unitlink").href = "/units/" + encodeURIComponent(rec.serial) + "?run=" + rec.run_id;
  document.getElementById("status").replaceChildren(...[
    el("span", { class: "big" }, RV.badge(rec.effective_outcome)),
    rec.effective_outcome !== rec.outcome ? el("span", { class: "muted" }, `recorded ${rec.outcome}`) : null,
    el("span", { class: "muted mono" }, `run ${rec.run_id}`),
    el("span", { class: "muted" }, "chain seq ", el("span", { class: "mono" }, `${rec.chain.seq}`), " hash ",
       el("span", { class: "mono" }, rec.chain.row_hash.slice(0, 16) + "…"))].filter(Boolean));
  const d = RV.detail(rec, rec.can_dispose, load);
  document.getElementById("detail").replaceChildren(d.node);
  d.load();
}

(async () => { await boot("/records"); await load(); })();
