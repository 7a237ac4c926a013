// The access token of a server run with --auth (docs/security.md). Kept in this tab's sessionStorage
// only (gone when the tab closes; never localStorage or a cookie, so no other page or tab sends it),
// sent as "Authorization: Bearer" by api.js and as the WebSocket subprotocol "bearer.<base64url>" by
// live.js (browsers cannot set headers on a WebSocket). When the server answers 401, api.js calls
// askToken(): one modal form, however many requests were refused at once, and they all retry once the
// operator has entered a token.

const KEY = "scoutmap.token";
export const WS_SUBPROTOCOL = "scoutmap.v1";

/** The stored token, "" without one (or when storage is disabled). */
export function token() {
  try { return sessionStorage.getItem(KEY) || ""; } catch (_) { return ""; }
}

function store(value) {
  try {
    if (value) sessionStorage.setItem(KEY, value); else sessionStorage.removeItem(KEY);
  } catch (_) { /* storage disabled: the token lives until the next 401 */ }
}

/** `init.headers` with the Authorization header added when a token is stored. */
export function withToken(headers = {}) {
  const t = token();
  return t ? { ...headers, Authorization: `Bearer ${t}` } : headers;
}

/** The token as a subprotocol entry: base64url of its UTF-8 bytes, without padding. */
export function wsTokenEntry(value) {
  const bytes = new TextEncoder().encode(value);
  let text = "";
  for (const b of bytes) text += String.fromCharCode(b);
  return "bearer." + btoa(text).replace(/\+/g, "-").replace(/\//g, "_").replace(/=+$/, "");
}

/** The subprotocols to offer on the live WebSocket: none without a token. */
export function wsProtocols() {
  const t = token();
  return t ? [WS_SUBPROTOCOL, wsTokenEntry(t)] : [];
}

let pending = null;

/**
 * Show the token form (once, however many callers ask) with the server's `message`; resolves when the
 * operator has entered a token, which is then stored. A token that was refused is forgotten first.
 */
export function askToken(message) {
  if (pending) return pending;
  const refused = token();
  if (refused) store("");
  pending = new Promise((resolve) => {
    const dialog = form(refused ? `The token was not accepted: ${message}` : message, (value) => {
      store(value);
      pending = null;
      resolve();
    });
    document.body.append(dialog);
    if (typeof dialog.showModal === "function") dialog.showModal(); else dialog.setAttribute("open", "");
    dialog.querySelector("input").focus();
  });
  return pending;
}

function form(message, done) {
  const dialog = document.createElement("dialog");
  dialog.id = "auth-dialog";
  dialog.dataset.testid = "auth-dialog";
  dialog.setAttribute("aria-labelledby", "auth-title");
  dialog.style.cssText = "max-width: 28rem; padding: 1rem 1.25rem; border-radius: 6px; border: 1px solid #888;";
  const f = document.createElement("form");
  f.method = "dialog";
  const title = Object.assign(document.createElement("h2"), { id: "auth-title", textContent: "Access token" });
  title.style.cssText = "margin: 0 0 0.5rem; font-size: 1.1rem;";
  const text = Object.assign(document.createElement("p"), {
    textContent: `This server needs an access token. ${message}`,
  });
  text.dataset.testid = "auth-message";
  const label = Object.assign(document.createElement("label"), { htmlFor: "auth-token", textContent: "Token" });
  const input = Object.assign(document.createElement("input"), {
    id: "auth-token", type: "password", autocomplete: "off", required: true, spellcheck: false,
  });
  input.dataset.testid = "auth-token";
  input.style.cssText = "display: block; width: 100%; margin: 0.25rem 0 0.75rem; box-sizing: border-box;";
  const use = Object.assign(document.createElement("button"), { type: "submit", textContent: "Use token" });
  use.dataset.testid = "auth-submit";
  const note = Object.assign(document.createElement("p"), {
    textContent: "Kept for this browser tab only (sessionStorage).",
  });
  note.style.cssText = "font-size: 0.85rem; opacity: 0.75;";
  f.append(title, text, label, input, use, note);
  f.addEventListener("submit", (ev) => {
    ev.preventDefault();
    const value = input.value.trim();
    if (!value) return;
    if (typeof dialog.close === "function") dialog.close();
    dialog.remove();
    done(value);
  });
  // Escape would close the modal with no token: keep asking, the page cannot work without one
  dialog.addEventListener("cancel", (ev) => ev.preventDefault());
  dialog.append(f);
  return dialog;
}
