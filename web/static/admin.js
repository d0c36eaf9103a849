// The admin page: users (add, change role, disable, set a password) and API tokens (issue, revoke).
// Every action is an API call; the server checks "users.manage" and refuses what would lock admins out.
"use strict";

const ROLES = ["operator", "technician", "quality", "admin"];

function show(id, text) {
  const m = document.getElementById(id);
  m.textContent = text || "";
  m.hidden = !text;
}
const fail = e => { show("notice", ""); show("message", e.detail || String(e)); };
const done = text => { show("message", ""); show("notice", text); };

async function act(fn, okText) {
  try { await fn(); done(okText); await refresh(); } catch (e) { fail(e); }
}

function userRow(u) {
  const self = ME && u.username === ME.username;  // the server refuses both for oneself; do not offer them
  const role = el("select", { "aria-label": `role of ${u.username}`, disabled: u.disabled || self,
    onchange: ev => act(() => api("PUT", `/api/v1/users/${u.username}/role`, { role: ev.target.value }),
                        `${u.username} is now ${ev.target.value}; their sessions ended.`) },
    ROLES.map(r => el("option", { value: r, selected: r === u.role }, r)));
  const state = u.disabled ? el("span", { class: "state-disabled" }, "⊘ disabled ", fmtTime(u.disabled_at))
                           : el("span", {}, "active");
  const actions = el("span", { class: "actions" });
  if (u.disabled) {
    actions.append(el("button", { onclick: () => act(() => api("POST", `/api/v1/users/${u.username}/enable`),
      `${u.username} is enabled; tokens from before the disable stay revoked.`) }, "Enable"));
  } else {
    if (!self) actions.append(
      el("button", { onclick: () => {
        if (confirm(`Disable ${u.username}? Their sessions end and their tokens stop working.`))
          act(() => api("POST", `/api/v1/users/${u.username}/disable`), `${u.username} is disabled.`);
      } }, "Disable"));
    actions.append(
      el("button", { onclick: () => {
        const pw = prompt(`New password for ${u.username} (at least 10 characters):`);
        if (pw !== null) act(() => api("PUT", `/api/v1/users/${u.username}/password`, { password: pw }),
                             `${u.username}'s password is set; their sessions ended.`);
      } }, "Set password"));
  }
  return el("tr", { "data-user": u.username, class: u.disabled ? "disabled" : "" },
    el("td", {}, u.username, u.role === "station"
      ? el("span", { class: "service-account", title: "a station's service account, not a person" },
           ` service account · station ${u.station}`) : ""), el("td", {}, role), el("td", {}, state), el("td", {}, fmtTime(u.created_at)),
    el("td", {}, actions));
}

function tokenRow(t) {
  const state = t.active ? "active" : t.revoked_at ? `⊘ revoked ${fmtTime(t.revoked_at)}` : "⊘ expired";
  return el("tr", { "data-token": t.id, class: t.active ? "" : "disabled" },
    el("td", {}, el("code", {}, t.id)), el("td", {}, t.username), el("td", {}, t.label),
    el("td", {}, fmtTime(t.created_at)), el("td", {}, t.expires_at ? fmtTime(t.expires_at) : "never"),
    el("td", {}, state),
    el("td", {}, t.active ? el("button", { onclick: () => {
      if (confirm(`Revoke the token "${t.label}" of ${t.username}?`))
        act(() => api("DELETE", `/api/v1/tokens/${t.id}`), `Token ${t.label} revoked.`);
    } }, "Revoke") : ""));
}

async function refresh() {
  const [users, tokens] = await Promise.all([api("GET", "/api/v1/users"), api("GET", "/api/v1/tokens")]);
  document.querySelector("#users tbody").replaceChildren(...users.map(userRow));
  document.querySelector("#tokens tbody").replaceChildren(...tokens.map(tokenRow));
  const pick = document.getElementById("token-user"), keep = pick.value;
  pick.replaceChildren(...users.filter(u => !u.disabled).map(u => el("option", { value: u.username }, u.username)));
  if (keep) pick.value = keep;
}

document.getElementById("add-user").addEventListener("submit", ev => {
  ev.preventDefault();
  const username = document.getElementById("new-username").value.trim();
  act(async () => {
    await api("POST", "/api/v1/users", { username, role: document.getElementById("new-role").value,
                                         password: document.getElementById("new-password").value });
    ev.target.reset();
  }, `${username} added.`);
});

document.getElementById("add-token").addEventListener("submit", ev => {
  ev.preventDefault();
  const days = document.getElementById("token-days").value;
  const body = { label: document.getElementById("token-label").value.trim() };
  if (days) body.expires_in_days = Number(days);
  const user = document.getElementById("token-user").value;
  act(async () => {
    const t = await api("POST", `/api/v1/users/${user}/tokens`, body);
    const box = document.getElementById("new-token");
    document.getElementById("new-token-value").value = t.token;
    box.hidden = false;
    document.getElementById("new-token-value").select();
  }, `Token issued to ${user}.`);
});

(async () => {
  try {
    const me = await boot("/admin");
    if (!me.permissions.includes("users.manage")) {
      show("message", `The ${me.role} role may not manage users.`);
      document.querySelectorAll("main section").forEach(s => { s.hidden = true; });
      return;
    }
    document.getElementById("new-role").replaceChildren(...ROLES.map(r => el("option", { value: r }, r)));
    await refresh();
  } catch (e) { fail(e); }
})();
