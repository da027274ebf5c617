// The dashboard shell: hash routes, the API-key prompt, the error banner.
//
// Hash routes (#/, #/new, #/jobs/ID) keep every page on the one URL the
// server serves, so no server-side route has to know the dashboard's pages.

import { getApiKey, onAuthRequired, setApiKey } from "./api.js";
import { el } from "./format.js";
import { renderJobList } from "./jobs_list.js";
import { renderJobPage } from "./job_page.js";
import { renderSubmitForm } from "./submit_form.js";

const view = document.getElementById("view");
const banner = document.getElementById("banner");
const keyDialog = document.getElementById("key-dialog");
const keyForm = document.getElementById("key-form");
const keyInput = document.getElementById("key-input");
const keyButton = document.getElementById("key-button");
const keyReason = document.getElementById("key-reason");

let dispose = () => {};

// One message per source (list polling, stream, action...), so a recovered
// source clears its own message without hiding another's.
const errors = new Map();
function showError(message, source = "page") {
  if (message) errors.set(source, message);
  else errors.delete(source);
  banner.replaceChildren(...[...errors.values()].map((m) => el("div", { class: "banner-item" }, m)));
  banner.hidden = errors.size === 0;
}

function navigate(hash) {
  if (location.hash === hash) route();
  else location.hash = hash;
}

function route() {
  dispose();
  errors.clear();
  showError(null);
  const hash = location.hash.replace(/^#/, "") || "/";
  const [path, qs] = hash.split("?");
  const query = new URLSearchParams(qs || "");
  const ctx = { navigate, showError, query };
  const m = /^\/jobs\/([^/]+)$/.exec(path);
  document.querySelectorAll("nav a").forEach((a) => a.classList.toggle("current", a.getAttribute("href") === `#${path}`));
  if (m) dispose = renderJobPage(view, { ...ctx, id: decodeURIComponent(m[1]) });
  else if (path === "/new") dispose = renderSubmitForm(view, ctx);
  else dispose = renderJobList(view, ctx);
}

function updateKeyButton() {
  keyButton.textContent = getApiKey() ? "API key ✓" : "API key";
}

function askForKey(reason) {
  keyReason.textContent = reason || "";
  if (keyDialog.open) return; // polling keeps hitting 401: do not wipe what is being typed
  keyInput.value = getApiKey();
  keyDialog.showModal();
  keyInput.focus();
}

keyForm.addEventListener("submit", (e) => {
  e.preventDefault();
  const action = e.submitter?.value;
  if (action === "forget") setApiKey("");
  else if (action === "save") setApiKey(keyInput.value.trim());
  keyDialog.close();
  updateKeyButton();
  if (action !== "cancel") route();
});
keyButton.addEventListener("click", () => askForKey(""));

onAuthRequired((err) => askForKey(getApiKey() ? `The server refused this key: ${err.message}` : "This server needs an API key."));

window.addEventListener("hashchange", route);
updateKeyButton();
route();
