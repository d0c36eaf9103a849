// The login page: POST the credentials, then go where the user was headed (?next=), if that is on this site.
"use strict";

// Only a path on this site: "/x" but not "//evil.example" or "/\evil" (browsers read both as another host).
function safeNext(raw) {
  if (!raw || !raw.startsWith("/") || raw.startsWith("//") || raw.startsWith("/\\")) return "/";
  try {
    const u = new URL(raw, location.origin);
    return u.origin === location.origin ? u.pathname + u.search + u.hash : "/";
  } catch (e) { return "/"; }
}

document.getElementById("login").addEventListener("submit", async ev => {
  ev.preventDefault();
  const msg = document.getElementById("message"), button = document.getElementById("submit");
  msg.hidden = true;
  button.disabled = true;
  try {
    await api("POST", "/api/v1/session", {
      username: document.getElementById("username").value.trim(),
      password: document.getElementById("password").value,
    });
    location.href = safeNext(new URLSearchParams(location.search).get("next"));
  } catch (e) {
    msg.textContent = e.status === 429 ? e.detail : e.status === 401 ? "Wrong user name or password." : e.detail;
    msg.hidden = false;
    document.getElementById("password").select();
  } finally {
    button.disabled = false;
  }
});
