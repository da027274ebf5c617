// The submit form: a scan file plus the job parameters.
//
// The fields are generated from the server's parameter description
// (GET dashboard/params.json, built from the same pydantic model the API
// validates with), so a new engine option shows up here without a
// dashboard change. Validation is the API's: its messages are shown next
// to the fields they name.

import { api, submitJob } from "./api.js";
import { bytes, el } from "./format.js";

const ACCEPT = ".ply,.xyz,.txt,.pts,.csv,.las,.laz,.e57,.obj,.off";

function fieldInput(f) {
  const id = `param-${f.name}`;
  const common = { id, name: f.name, "aria-describedby": `${id}-help ${id}-error` };
  if (f.type === "boolean") {
    return el("input", { ...common, type: "checkbox", checked: !!f.default });
  }
  if (f.enum) {
    return el(
      "select",
      common,
      f.enum.map((v) => el("option", { value: v, selected: v === f.default }, v)),
    );
  }
  if (f.type === "integer" || f.type === "number") {
    return el("input", {
      ...common,
      type: "number",
      inputmode: f.type === "integer" ? "numeric" : "decimal",
      step: f.type === "integer" ? 1 : "any",
      min: f.minimum ?? f.exclusiveMinimum,
      max: f.maximum ?? f.exclusiveMaximum,
      value: f.default ?? "",
      placeholder: f.placeholder || "",
    });
  }
  return el("input", { ...common, type: "text", value: f.default ?? "", placeholder: f.placeholder || "", maxlength: f.maxLength });
}

// "auto" fields show what each mode would use, so the operator sees the
// effective value without reading the code.
function placeholderFor(f, mode) {
  if (f.mode_defaults && f.mode_defaults[mode] !== undefined) return `${f.mode_defaults[mode]} (${mode} default)`;
  if (f.default === null || f.default === undefined) return f.auto_text || "automatic";
  return "";
}

function fieldRow(f) {
  const input = fieldInput(f);
  const id = input.id;
  const help = el("div", { class: "help", id: `${id}-help` }, f.description || "");
  const err = el("div", { class: "field-error", id: `${id}-error`, role: "alert", dataset: { field: f.name } });
  const label = el("label", { for: id }, f.title || f.name);
  const wrap = el("div", { class: `field field-${f.type}`, dataset: { field: f.name } }, label, input, help, err);
  return { wrap, input, err, field: f };
}

export function renderSubmitForm(root, { navigate, showError }) {
  let file = null;
  let rows = new Map();
  let busy = false;

  const fileInput = el("input", { type: "file", id: "file-input", name: "file", accept: ACCEPT, class: "visually-hidden" });
  const fileName = el("div", { class: "file-name", id: "file-name" }, "No file chosen");
  const fileError = el("div", { class: "field-error", id: "file-error", role: "alert", dataset: { field: "file" } });
  const drop = el(
    "label",
    { class: "dropzone", for: "file-input", id: "dropzone", tabindex: 0 },
    el("strong", {}, "Drop a scan here (PLY, XYZ, LAS/LAZ, E57, OBJ/OFF)"),
    el("span", { class: "muted" }, " or click to choose a file"),
    fileName,
  );
  drop.append(fileInput);
  const formError = el("div", { class: "form-error", id: "form-error", role: "alert", hidden: true });
  const basic = el("div", { class: "fields" });
  const advanced = el("div", { class: "fields" });
  const advDetails = el("details", { class: "advanced" }, el("summary", {}, "Advanced parameters"), advanced);
  const submit = el("button", { type: "submit", id: "submit-job" }, "Submit job");
  const uploadBar = el("div", { class: "progress upload", hidden: true }, el("div", { class: "progress-fill", style: "width:0%" }));
  const form = el(
    "form",
    { id: "submit-form", novalidate: true },
    el("div", { class: "field field-file" }, drop, fileError),
    basic,
    advDetails,
    formError,
    el("div", { class: "actions" }, submit, el("a", { class: "button secondary", href: "#/" }, "Back to jobs")),
    uploadBar,
  );
  root.replaceChildren(el("section", { class: "card" }, el("h2", {}, "New job"), form));

  function setFile(f) {
    file = f || null;
    fileError.textContent = "";
    fileName.textContent = file ? `${file.name} (${bytes(file.size)})` : "No file chosen";
    drop.classList.toggle("has-file", !!file);
  }
  fileInput.addEventListener("change", () => setFile(fileInput.files[0]));
  for (const ev of ["dragenter", "dragover"]) {
    drop.addEventListener(ev, (e) => {
      e.preventDefault();
      drop.classList.add("dragging");
    });
  }
  for (const ev of ["dragleave", "drop"]) drop.addEventListener(ev, () => drop.classList.remove("dragging"));
  drop.addEventListener("drop", (e) => {
    e.preventDefault();
    if (e.dataTransfer.files.length) setFile(e.dataTransfer.files[0]);
  });

  function refreshPlaceholders() {
    const mode = rows.get("mode")?.input.value || "sharp";
    for (const { input, field } of rows.values()) {
      if (input.type === "number" || input.type === "text") input.placeholder = placeholderFor(field, mode);
    }
  }

  function clearErrors() {
    formError.hidden = true;
    formError.textContent = "";
    fileError.textContent = "";
    for (const r of rows.values()) {
      r.err.textContent = "";
      r.wrap.classList.remove("invalid");
    }
  }

  function showErrors(e) {
    let placed = false;
    const leftovers = [];
    for (const [name, msg] of Object.entries(e.fields || {})) {
      const r = rows.get(name);
      if (r) {
        r.err.textContent = msg;
        r.wrap.classList.add("invalid");
        if (advanced.contains(r.wrap)) advDetails.open = true;
        placed = true;
      } else if (name === "file" || name === "upload") {
        fileError.textContent = msg;
        placed = true;
      } else leftovers.push(name === "_form" ? msg : `${name}: ${msg}`);
    }
    // A rejected file (bad format, too large, too few points) has no field
    // of its own in the error body: show it by the file picker.
    if (!placed && [400, 413, 415, 422].includes(e.status)) {
      fileError.textContent = e.message;
      return;
    }
    if (!placed || leftovers.length) {
      formError.hidden = false;
      formError.textContent = leftovers.length ? leftovers.join("; ") : e.message;
    }
  }

  function formData() {
    const fd = new FormData();
    fd.append("file", file, file.name);
    for (const [name, { input, field }] of rows) {
      if (field.type === "boolean") {
        if (input.checked !== !!field.default) fd.append(name, input.checked ? "true" : "false");
      } else if (input.value !== "" && String(input.value) !== String(field.default ?? "")) {
        fd.append(name, input.value);
      }
    }
    return fd;
  }

  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    if (busy) return;
    clearErrors();
    if (!file) {
      fileError.textContent = "Choose a scan file first.";
      return;
    }
    busy = true;
    submit.disabled = true;
    submit.textContent = "Uploading…";
    uploadBar.hidden = false;
    const fill = uploadBar.firstChild;
    try {
      const job = await submitJob(formData(), { onProgress: (f) => (fill.style.width = `${Math.round(f * 100)}%`) });
      navigate(`#/jobs/${encodeURIComponent(job.id)}`);
    } catch (err) {
      showErrors(err);
    } finally {
      busy = false;
      submit.disabled = false;
      submit.textContent = "Submit job";
      uploadBar.hidden = true;
    }
  });

  api
    .paramSchema()
    .then((schema) => {
      const basicNames = new Set(schema.basic || []);
      for (const f of schema.fields) {
        const r = fieldRow(f);
        rows.set(f.name, r);
        (basicNames.has(f.name) ? basic : advanced).append(r.wrap);
      }
      rows.get("mode")?.input.addEventListener("change", refreshPlaceholders);
      refreshPlaceholders();
      form.dataset.ready = "1";
    })
    .catch((err) => showError(`Cannot load the job parameters: ${err.message}`, "form"));

  return () => {};
}
