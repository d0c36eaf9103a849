// Records search: by serial prefix (a scanner's Enter submits), outcome, station, dates; newest first, paged.
"use strict";

const PAGE = 50;
let offset = 0;

function outcomeBadge(o) {
  return el("span", { class: "badge" + (o === "PASS" ? "" : " bad") }, o);
}

function filters() {
  const p = new URLSearchParams();
  const serial = document.getElementById("serial").value.trim();
  if (serial) p.set("serial", serial);
  for (const k of ["outcome", "station"]) { const v = document.getElementById(k).value.trim(); if (v) p.set(k, v); }
  for (const k of ["since", "until"]) { const v = document.getElementById(k).value; if (v) p.set(k, v + "T00:00:00Z"); }
  return p;
}

function showError(msg) {
  const m = document.getElementById("message");
  m.textContent = msg; m.hidden = !msg;
}

async function search(fromScan) {
  showError("");
  const p = filters();
  document.getElementById("csv").href = "/api/v1/export.csv?" + p;
  document.getElementById("json").href = "/api/v1/export.json?" + p;
  history.replaceState(null, "", "/records?" + p + (offset ? "&offset=" + offset : ""));
  p.set("limit", PAGE); p.set("offset", offset);
  let page;
  try { page = await api("GET", "/api/v1/runs?" + p); } catch (e) { showError(e.message); return; }
  const onlySerial = [...filters().keys()].join() === "serial";
  if (fromScan && page.exact_unit && onlySerial) { location.href = "/units/" + encodeURIComponent(page.exact_unit); return; }
  const rows = document.getElementById("rows");
  rows.replaceChildren(...page.items.map(r => el("tr", { class: "clickable" + (r.outcome === "PASS" ? "" : " failing"),
      onclick: () => { location.href = "/runs/" + r.run_id; } },
    el("td", {}, fmtTime(r.started_at)),
    el("td", {}, el("a", { href: "/units/" + encodeURIComponent(r.serial), onclick: e => e.stopPropagation() }, r.serial)),
    el("td", { class: "num" }, r.attempt),
    el("td", {}, outcomeBadge(r.outcome)),
    el("td", {}, r.failure_code ? el("span", { title: r.failure_message || "" }, r.failure_code) : ""),
    el("td", {}, `${r.station} / ${r.bay} / ${r.slot}`),
    el("td", {}, r.operator),
    el("td", {}, `${r.recipe_name} ${r.recipe_version}`))));
  if (!page.items.length) rows.append(el("tr", {}, el("td", { colspan: 8, class: "muted" }, "No run matches.")));
  document.getElementById("prev").disabled = offset === 0;
  document.getElementById("next").disabled = !page.more;
  document.getElementById("pageinfo").textContent = page.items.length ?
    `runs ${offset + 1}–${offset + page.items.length}${page.more ? " (more older)" : ""}` : "";
}

(async () => {
  await boot("/records");
  const q = new URLSearchParams(location.search);
  for (const k of ["serial", "outcome", "station"]) if (q.get(k)) document.getElementById(k).value = q.get(k);
  for (const k of ["since", "until"]) if (q.get(k)) document.getElementById(k).value = q.get(k).slice(0, 10);
  offset = parseInt(q.get("offset") || "0", 10) || 0;
  document.getElementById("search").addEventListener("submit", e => { e.preventDefault(); offset = 0; search(true); });
  document.getElementById("prev").addEventListener("click", () => { offset = Math.max(0, offset - PAGE); search(false); });
  document.getElementById("next").addEventListener("click", () => { offset += PAGE; search(false); });
  search(false);
})();
