// The operator's page: path editor, plan pictures, execution, live state and run history.
// Plain DOM and SVG, no framework and no build step. Talks only HTTP and WebSocket to the
// console (every call carries the token); the 3D view is the viser viewer in an iframe.
"use strict";

const $ = (selector, root = document) => root.querySelector(selector);
const $$ = (selector, root = document) => Array.from(root.querySelectorAll(selector));

const TOKEN_KEY = "stewart.token";
const LEG_COLORS = ["#4fb3ff", "#ff7b54", "#5ad17a", "#f6c945", "#c77dff", "#4dd6c9"];
// Longest path the service plans (server/planning.py MAX_DURATION_S).
const MAX_DURATION_S = 3600;
const COORD = 1e4;

const ui = {
  token: null,
  unit: "in",
  config: null,
  status: null,
  planners: [],
  plan: null, // the plan shown (PlanOut)
  caseLoaded: null, // a study case loaded and not edited since: plan it as the case
  run: null, // the run followed (RunOut-like, kept up to date by events)
  actual: { x: [], y: [] },
  history: [],
  socket: null,
  redrawPending: false,
  stateSeq: 0, // state events seen: an HTTP answer older than the last one is not applied
  loadingPlan: null,
};

// -- token and requests ----------------------------------------------------------------------

function initToken() {
  const params = new URLSearchParams(location.search);
  const given = params.get("token");
  if (given) {
    sessionStorage.setItem(TOKEN_KEY, given);
    // Out of the address bar (and out of screenshots); the session keeps it.
    params.delete("token");
    const rest = params.toString();
    history.replaceState(null, "", location.pathname + (rest ? `?${rest}` : "") + location.hash);
  }
  ui.token = sessionStorage.getItem(TOKEN_KEY);
}

function askToken() {
  const dialog = $("#token-dialog");
  if (dialog.open) return;
  dialog.showModal();
  dialog.addEventListener(
    "close",
    () => {
      const value = $("#token-input").value.trim();
      if (value) {
        sessionStorage.setItem(TOKEN_KEY, value);
        location.reload();
      }
    },
    { once: true },
  );
}

class ApiError extends Error {
  constructor(status, body) {
    super((body && body.detail) || `HTTP ${status}`);
    this.status = status;
    this.body = body || {};
  }
}

// At most this many ordinary calls are in flight: the browser keeps six connections per host,
// so the emergency stop (sent outside this queue) always finds one free.
const MAX_INFLIGHT = 3;
let inflight = 0;
const waiting = [];

function send(method, url, body, { keepalive = false } = {}) {
  const headers = { Authorization: `Bearer ${ui.token}` };
  const init = { method, headers, cache: "no-store", keepalive };
  if (body !== undefined) {
    headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  return fetch(url, init).then(async (response) => {
    const text = await response.text();
    let data = null;
    try {
      data = text ? JSON.parse(text) : null;
    } catch {
      data = { detail: text };
    }
    if (response.status === 401) askToken();
    if (!response.ok) throw new ApiError(response.status, data);
    return data;
  });
}

function pump() {
  while (inflight < MAX_INFLIGHT && waiting.length) {
    const job = waiting.shift();
    inflight += 1;
    send(job.method, job.url, job.body)
      .then(job.resolve, job.reject)
      .finally(() => {
        inflight -= 1;
        pump();
      });
  }
}

function api(method, url, body) {
  return new Promise((resolve, reject) => {
    waiting.push({ method, url, body, resolve, reject });
    pump();
  });
}

// Sent at once, never queued behind other calls; keepalive lets it finish even if the page
// is being closed.
function urgent(url) {
  return send("POST", url, undefined, { keepalive: true });
}

function estop() {
  const button = $("#btn-estop");
  button.classList.add("sent");
  const seq = ui.stateSeq;
  const attempt = (left) =>
    urgent("/api/estop")
      .then((status) => {
        applyAnswer(status, seq);
        notice("");
      })
      .catch((error) => {
        if (left > 0) return attempt(left - 1);
        notice(`E-STOP did not reach the console: ${error.message}. Cut power to the drives.`, true);
        return null;
      });
  attempt(1).finally(() => setTimeout(() => button.classList.remove("sent"), 600));
}

// -- formatting ------------------------------------------------------------------------------

function num(value, digits = 3) {
  if (value === null || value === undefined || !Number.isFinite(value)) return "—";
  return Number(value).toFixed(digits);
}

function small(value) {
  // Errors span 1e-5 … 1 in: three significant figures either way.
  if (value === null || value === undefined || !Number.isFinite(value)) return "—";
  const magnitude = Math.abs(value);
  if (magnitude !== 0 && magnitude < 0.01) return value.toExponential(2);
  return value.toPrecision(3);
}

function seconds(value) {
  if (!Number.isFinite(value)) return "—";
  if (value >= 120) return `${Math.floor(value / 60)} min ${Math.round(value % 60)} s`;
  return `${value.toFixed(value < 10 ? 1 : 0)} s`;
}

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (value === null || value === undefined || value === false) continue;
    if (key === "class") node.className = value;
    else if (key === "text") node.textContent = value;
    else node.setAttribute(key, value === true ? "" : value);
  }
  for (const child of children) {
    if (child !== null && child !== undefined) node.append(child);
  }
  return node;
}

function notice(text, bad = false) {
  const box = $("#notice");
  box.textContent = text;
  box.hidden = !text;
  box.classList.toggle("bad", bad);
}

// -- the path editor -------------------------------------------------------------------------

const LEN = "length"; // replaced by the geometry's unit when shown
const DURATION = {
  key: "duration_s",
  kind: "num",
  label: "duration",
  unit: "s",
  above: 0,
  max: MAX_DURATION_S,
};
const CENTER = { key: "center", kind: "xy", label: "centre x, y", unit: LEN, min: -COORD, max: COORD, def: [0, 0] };
const TURNS = { key: "turns", kind: "num", label: "turns", unit: "", min: -1000, max: 1000, nonzero: true, hint: "negative turns run clockwise" };
const START_ANGLE = { key: "start_angle_deg", kind: "num", label: "start angle", unit: "°", min: -360, max: 360, def: 0 };

// Fields, units and bounds as stewart_core/paths.py checks them.
const PATHS = {
  line: {
    planner: "straight_line",
    fields: [
      { key: "start", kind: "xy", label: "start x, y", unit: LEN, min: -COORD, max: COORD, def: [0, 0] },
      { key: "end", kind: "xy", label: "end x, y", unit: LEN, min: -COORD, max: COORD, def: [4, 4] },
      { ...DURATION, def: 8 },
    ],
  },
  polyline: {
    planner: "straight_line",
    fields: [
      {
        key: "points",
        kind: "points",
        label: "corners",
        unit: LEN,
        def: [[0, 0], [4, 4], [-4, 4], [0, 0]],
        hint: "one corner a line: x, y (or x, y, z); at least 2",
      },
      {
        key: "durations",
        kind: "list",
        label: "side durations",
        unit: "s",
        above: 0,
        def: [8.17, 9.72, 7.54],
        hint: "one per side, comma separated, each > 0",
      },
    ],
  },
  circle: {
    planner: "arbitrary",
    fields: [
      CENTER,
      { key: "radius", kind: "num", label: "radius", unit: LEN, above: 0, max: COORD, def: 1.6 },
      { ...TURNS, def: 1 },
      START_ANGLE,
      { ...DURATION, def: 10 },
    ],
  },
  spiral: {
    planner: "gross",
    fields: [
      CENTER,
      { key: "r0", kind: "num", label: "start radius r₀", unit: LEN, above: 0, max: COORD, def: 0.16 },
      { key: "growth", kind: "num", label: "growth", unit: "", min: 0, max: 10, def: 1, hint: "R = r₀·e^(growth·√α)" },
      { ...TURNS, def: 3 },
      START_ANGLE,
      { ...DURATION, def: 45 },
    ],
  },
  waypoints: {
    planner: "arbitrary",
    planar: false,
    fields: [
      {
        key: "waypoints",
        kind: "csv",
        label: "waypoints",
        def: "t,x,y,z,roll_deg,pitch_deg,yaw_deg\n0,0,0,26,0,0,0\n3,2,0,26,0,0,0\n6,2,2,26.5,0,0,5\n9,0,0,26,0,0,0\n",
        hint: "CSV columns t (s), x, y, z, roll_deg, pitch_deg, yaw_deg; times increasing",
      },
      { key: "interpolation", kind: "choice", label: "interpolation", choices: ["linear", "cubic"], def: "linear" },
    ],
  },
};

// Height and orientation of the planar paths (the report's names: roll about z, pitch about y,
// yaw about x, SPEC §2).
const PLANAR = [
  { key: "z", kind: "num", label: "height z", unit: LEN, min: -COORD, max: COORD, def: 26, hint: "gripper height in {B}" },
  { key: "roll_deg", kind: "num", label: "roll α (about z)", unit: "°", min: -180, max: 180, def: 0 },
  { key: "pitch_deg", kind: "num", label: "pitch β (about y)", unit: "°", min: -90, max: 90, def: 0 },
  { key: "yaw_deg", kind: "num", label: "yaw γ (about x)", unit: "°", min: -180, max: 180, def: 0 },
];

function unitText(unit) {
  return unit === LEN ? ui.unit : unit;
}

function boundsText(spec) {
  const parts = [];
  if (spec.above !== undefined) parts.push(`> ${spec.above}`);
  if (spec.min !== undefined) parts.push(`≥ ${spec.min}`);
  if (spec.below !== undefined) parts.push(`< ${spec.below}`);
  if (spec.max !== undefined) parts.push(`≤ ${spec.max}`);
  if (spec.nonzero) parts.push("≠ 0");
  return parts.join(", ");
}

function fieldRow(prefix, spec, given) {
  const value = given === undefined ? spec.def : given;
  const id = `f-${prefix === "path" ? "" : "p-"}${spec.key}`;
  const label = el("label", { for: spec.kind === "xy" ? `${id}-0` : id, text: spec.label });
  let control;
  if (spec.kind === "xy") {
    const pair = value || [0, 0];
    control = el(
      "div",
      { class: "pair" },
      el("input", { id: `${id}-0`, "data-key": spec.key, "data-index": "0", type: "number", step: "any", value: pair[0], "aria-label": `${spec.label} x` }),
      el("input", { id: `${id}-1`, "data-key": spec.key, "data-index": "1", type: "number", step: "any", value: pair[1], "aria-label": `${spec.label} y` }),
    );
  } else if (spec.kind === "num") {
    control = el("input", {
      id,
      "data-key": spec.key,
      type: "number",
      step: spec.type === "int" ? "1" : "any",
      value: value === null || value === undefined ? "" : value,
      placeholder: spec.optional ? "default" : null,
    });
  } else if (spec.kind === "choice") {
    control = el("select", { id, "data-key": spec.key });
    for (const choice of spec.choices) control.append(el("option", { value: choice, text: choice }));
    control.value = value;
  } else if (spec.kind === "points") {
    const rows = value.map((p) => p.join(", ")).join("\n");
    control = el("textarea", { id, "data-key": spec.key, rows: "4" });
    control.value = rows;
  } else if (spec.kind === "list") {
    control = el("input", { id, "data-key": spec.key, type: "text", value: value.join(", ") });
  } else if (spec.kind === "csv") {
    const text = el("textarea", { id, "data-key": spec.key, rows: "6", spellcheck: "false" });
    text.value = value;
    const file = el("input", { id: `${id}-file`, type: "file", accept: ".csv,text/csv,text/plain" });
    file.addEventListener("change", () => {
      const chosen = file.files && file.files[0];
      if (!chosen) return;
      chosen.text().then((content) => {
        text.value = content;
        text.dispatchEvent(new Event("input", { bubbles: true }));
      });
    });
    control = el("div", {}, file, text);
  }
  const bounds = boundsText(spec);
  const hint = [spec.hint, bounds && `bounds: ${bounds}`].filter(Boolean).join(" · ");
  const wide = ["points", "csv"].includes(spec.kind);
  const row = el("div", { class: wide ? "row wide" : "row" }, label, control);
  if (!wide) row.append(el("span", { class: "unit", text: unitText(spec.unit || "") }));
  const wrap = el("div", { class: "field" }, row);
  if (hint) row.append(el("div", { class: "hint", text: hint }));
  wrap.append(el("div", { class: "field-error", "data-error-for": `${prefix}.${spec.key}` }));
  return wrap;
}

function renderPathFields(type, values = {}) {
  const box = $("#path-fields");
  const kept = {};
  for (const spec of PLANAR) {
    const input = $(`#f-${spec.key}`);
    if (input) kept[spec.key] = input.value === "" ? spec.def : Number(input.value);
  }
  box.replaceChildren();
  const info = PATHS[type];
  for (const spec of info.fields) box.append(fieldRow("path", spec, values[spec.key]));
  if (info.planar !== false) {
    box.append(el("h2", { text: "Height and orientation" }));
    for (const spec of PLANAR) box.append(fieldRow("path", spec, values[spec.key] ?? kept[spec.key] ?? spec.def));
  }
}

function readNumber(input, spec, errors, key) {
  const text = input.value.trim();
  if (text === "") {
    if (spec.optional) return undefined;
    errors[key] = "a number is needed";
    return undefined;
  }
  const value = Number(text);
  if (!Number.isFinite(value)) {
    errors[key] = `${JSON.stringify(text)} is not a number`;
    return undefined;
  }
  if (spec.type === "int" && !Number.isInteger(value)) {
    errors[key] = "a whole number is needed";
    return undefined;
  }
  return value;
}

function parseRows(text, width, what) {
  const rows = [];
  const lines = text.split(/\r?\n/);
  for (let i = 0; i < lines.length; i += 1) {
    const line = lines[i].trim();
    if (!line) continue;
    const cells = line.split(/[,;\s]+/).filter(Boolean);
    if (i === 0 && cells.some((c) => Number.isNaN(Number(c)))) continue; // a header line
    const values = cells.map(Number);
    if (values.some((v) => !Number.isFinite(v))) throw new Error(`${what} line ${i + 1}: not all numbers`);
    if (!width.includes(values.length)) throw new Error(`${what} line ${i + 1}: expected ${width.join(" or ")} numbers, got ${values.length}`);
    rows.push(values);
  }
  return rows;
}

// The path as the API takes it, or field errors found before sending (unreadable input only:
// the bounds are the server's to check, and its refusals are shown at the field they name).
function readPath() {
  const type = $("#path-type").value;
  const info = PATHS[type];
  const path = { type };
  const errors = {};
  const specs = info.fields.concat(info.planar === false ? [] : PLANAR);
  for (const spec of specs) {
    const key = `path.${spec.key}`;
    if (spec.kind === "num") {
      const value = readNumber($(`#f-${spec.key}`), spec, errors, key);
      if (value !== undefined) path[spec.key] = value;
    } else if (spec.kind === "xy") {
      const pair = [0, 1].map((i) => readNumber($(`#f-${spec.key}-${i}`), spec, errors, key));
      if (pair.every((v) => v !== undefined)) path[spec.key] = pair;
    } else if (spec.kind === "choice") {
      path[spec.key] = $(`#f-${spec.key}`).value;
    } else if (spec.kind === "list") {
      const cells = $(`#f-${spec.key}`).value.split(/[,;\s]+/).filter(Boolean).map(Number);
      if (!cells.length || cells.some((v) => !Number.isFinite(v))) errors[key] = "give numbers separated by commas";
      else path[spec.key] = cells;
    } else if (spec.kind === "points" || spec.kind === "csv") {
      try {
        const width = spec.kind === "points" ? [2, 3] : [7];
        path[spec.key] = parseRows($(`#f-${spec.key}`).value, width, spec.kind === "csv" ? "CSV" : "corner");
      } catch (error) {
        errors[key] = error.message;
      }
    }
  }
  return { path, errors };
}

function fillPath(path) {
  $("#path-type").value = path.type;
  const values = { ...path };
  if (path.type === "waypoints") {
    values.waypoints = "t,x,y,z,roll_deg,pitch_deg,yaw_deg\n" + path.waypoints.map((r) => r.join(",")).join("\n") + "\n";
  }
  renderPathFields(path.type, values);
}

// -- the planner editor ----------------------------------------------------------------------

const PARAM_LABELS = {
  n: "segments n",
  rho: "ramp fraction ρ",
  timing: "timing",
  accel_fraction: "accel fraction tₐ/T",
  a_max_rev_s2: "a_max",
  v_max_rev_s: "v_max",
  travel_time_s: "travel time t_t",
  tolerance: "path tolerance",
  ramp_s: "ramp time",
  max_segment_s: "longest segment",
  sample_s: "sample spacing",
};

function paramUnit(name) {
  if (name.endsWith("_rev_s2")) return "rev/s²";
  if (name.endsWith("_rev_s")) return "rev/s";
  if (name.endsWith("_deg")) return "°";
  if (name.endsWith("_s")) return "s";
  if (name.includes("tolerance")) return LEN;
  return "";
}

function paramSpec(param) {
  const spec = {
    key: param.name,
    label: PARAM_LABELS[param.name] || param.name.replace(/_(rev_s2|rev_s|deg|s)$/, "").replaceAll("_", " "),
    unit: paramUnit(param.name),
    type: param.type,
    optional: param.optional,
    def: param.default,
  };
  if (param.choices) {
    spec.kind = "choice";
    spec.choices = param.choices;
  } else {
    spec.kind = "num";
    if (param.above !== null && param.above !== undefined) spec.above = param.above;
    if (param.below !== null && param.below !== undefined) spec.below = param.below;
    if (param.minval !== null && param.minval !== undefined) spec.min = param.minval;
    if (param.maxval !== null && param.maxval !== undefined) spec.max = param.maxval;
    if (param.optional) spec.hint = "blank: the planner's default";
  }
  return spec;
}

function summaryLine(doc) {
  // The docstring's first paragraph, without its reStructuredText and Markdown marks.
  const first = doc.split(/\n\s*\n/)[0].replace(/\s+/g, " ");
  return first.replace(/\*\*|``|\[|\]/g, "").trim();
}

function plannerInfo(name) {
  return ui.planners.find((p) => p.name === name);
}

function renderPlannerFields(name, values = {}) {
  const info = plannerInfo(name);
  const box = $("#planner-fields");
  box.replaceChildren();
  $("#planner-doc").textContent = info ? summaryLine(info.description) : "";
  if (!info) return;
  for (const param of info.params) {
    const spec = paramSpec(param);
    const value = param.name in values ? values[param.name] : param.default;
    box.append(fieldRow("planner", spec, value));
  }
}

function readPlanner(errors) {
  const name = $("#planner-name").value;
  const planner = { name };
  const info = plannerInfo(name);
  for (const param of info ? info.params : []) {
    const spec = paramSpec(param);
    const input = $(`#f-p-${param.name}`);
    if (spec.kind === "choice") planner[param.name] = input.value;
    else {
      const value = readNumber(input, spec, errors, `planner.${param.name}`);
      if (value !== undefined) planner[param.name] = value;
    }
  }
  return planner;
}

function fillPlanner(params) {
  if (!params || !params.name) return;
  $("#planner-name").value = params.name;
  renderPlannerFields(params.name, params);
}

// -- planning and refusals -------------------------------------------------------------------

function clearErrors() {
  for (const slot of $$("[data-error-for]")) slot.textContent = "";
  for (const input of $$("#plan-form [aria-invalid]")) input.removeAttribute("aria-invalid");
  const box = $("#plan-error");
  box.hidden = true;
  box.textContent = "";
}

function showFieldError(key, message) {
  let slot = $(`[data-error-for="${key}"]`);
  if (!slot) slot = $(`[data-error-for="${key.split(".")[0]}"]`);
  if (!slot) return false;
  slot.textContent = message;
  const field = slot.closest(".field");
  if (field) for (const input of $$("input, textarea, select", field)) input.setAttribute("aria-invalid", "true");
  return true;
}

// Which editor field a refusal names: "path.circle.radius = 0 must be > 0" → path.radius,
// "planner.arbitrary.n = …" → planner.n, "path duration … longer" → the duration field.
function refusalField(message) {
  const durationKey = $("#f-duration_s") ? "path.duration_s" : "path.durations";
  if (/\bpath duration\b/.test(message)) return durationKey;
  let match = message.match(/\bpath\.([a-z_]+)(?:\.([a-z_0-9]+))?/);
  if (match) return match[2] ? `path.${match[2]}` : "path";
  match = message.match(/\bplanner\.([a-z_]+)(?:\.([a-z_0-9]+))?/);
  if (match) {
    if (match[2]) return `planner.${match[2]}`;
    return match[1] === "name" ? "planner" : `planner.${match[1]}`;
  }
  return null;
}

function showRefusal(error) {
  const message = error.message;
  const key = refusalField(message);
  const box = $("#plan-error");
  if (key && showFieldError(key, message)) {
    box.textContent = "Refused: see the marked field.";
  } else {
    const info = error.body && error.body.info;
    let text = message;
    if (info && info.leg !== undefined) {
      text += `\n(leg ${info.leg}, ${info.limit}: ${num(info.value, 3)} against ${num(info.bound, 3)}`;
      text += info.time !== undefined && info.time !== null ? ` at t = ${num(info.time, 2)} s)` : ")";
    }
    box.textContent = text;
  }
  box.hidden = false;
}

async function plan(request) {
  clearErrors();
  $("#plan-busy").hidden = false;
  $("#btn-plan").disabled = true;
  try {
    const result = await api("POST", "/api/plans", request);
    showPlan(result, { fill: Boolean(request.case) });
    return result;
  } catch (error) {
    if (error instanceof ApiError && error.status === 422) showRefusal(error);
    else {
      $("#plan-error").textContent = error.message;
      $("#plan-error").hidden = false;
    }
    return null;
  } finally {
    $("#plan-busy").hidden = true;
    $("#btn-plan").disabled = false;
  }
}

function planFromEditor(event) {
  event.preventDefault();
  clearErrors();
  if (ui.caseLoaded) {
    plan({ case: ui.caseLoaded });
    return;
  }
  const { path, errors } = readPath();
  const planner = readPlanner(errors);
  const keys = Object.keys(errors);
  if (keys.length) {
    for (const key of keys) showFieldError(key, errors[key]);
    $("#plan-error").textContent = "Not sent: fix the marked fields.";
    $("#plan-error").hidden = false;
    return;
  }
  plan({ path, planner });
}

function loadCase(name) {
  ui.caseLoaded = name;
  for (const button of $$(".cases button")) button.classList.toggle("active", button.dataset.case === name);
  plan({ case: name });
}

function editorChanged() {
  // An edited case is no longer the report's case: plan it as the path it now is.
  if (ui.caseLoaded) {
    ui.caseLoaded = null;
    for (const button of $$(".cases button")) button.classList.remove("active");
  }
}

// -- the plan summary ------------------------------------------------------------------------

function kvRows(table, rows) {
  table.replaceChildren();
  for (const [label, value, cls] of rows) {
    table.append(el("tr", { class: cls || null }, el("td", { text: label }), el("td", { text: value })));
  }
}

function showPlan(result, { fill = false } = {}) {
  ui.plan = result;
  if (fill) {
    // The case's path and planner, so the operator sees (and may edit) what was planned.
    fillPath(result.path);
    fillPlanner(result.planner_params);
  }
  const s = result.summary;
  const unit = ui.unit;
  const lead = ui.config ? ui.config.indexer.lead : null;
  const geometry = ui.config ? ui.config.geometry : null;
  const peak = Math.max(...s.peak_speed);
  const e = result.errors || {};
  const r = result.report_errors;
  $("#plan-title").textContent = `#${result.id} · ${result.case ? `case ${result.case}` : result.path.type} · ${result.planner}`;
  const rows = [
    ["duration", `${num(s.duration_s, 2)} s`],
    ["segments", String(s.segments)],
    ["commands", `${result.command_count} (${s.total_bytes} bytes)`],
    ["line utilization", `${num(100 * s.peak_line_utilization, 1)} % peak at ${s.baud} baud`, s.peak_line_utilization > 0.9 ? "bad" : null],
    [
      "leg stroke used",
      `${num(Math.min(...s.leg_min), 3)} … ${num(Math.max(...s.leg_max), 3)} ${unit}` + (geometry ? ` of ${geometry.leg_min} … ${geometry.leg_max}` : ""),
    ],
    ["peak leg speed", `${num(peak, 3)} ${unit}/s` + (lead ? ` (${num(peak / lead, 2)} rev/s)` : "")],
    ["path error avg / max", `${small(e.path_error_avg)} / ${small(e.path_error_max)} ${unit}`],
    ["timing error avg / max", `${small(e.timing_error_avg)} / ${small(e.timing_error_max)} ${unit}`],
  ];
  if (r) {
    rows.push(["report's avg / max", `${small(r.path_error_avg)} / ${small(r.path_error_max)} ${unit}`, "report"]);
    if (e.path_error_avg && r.path_error_avg) {
      rows.push(["ours ÷ report's (avg)", `${num(e.path_error_avg / r.path_error_avg, 2)} ×`, "report"]);
    }
  }
  kvRows($("#summary"), rows);
  if (!ui.run || !isActive(ui.run.state) || ui.run.plan_id !== result.id) resetActual();
  drawPlots();
  updateControls();
}

// -- plots -----------------------------------------------------------------------------------

const SVG_NS = "http://www.w3.org/2000/svg";

function svg(tag, attrs = {}, text) {
  const node = document.createElementNS(SVG_NS, tag);
  for (const [key, value] of Object.entries(attrs)) node.setAttribute(key, value);
  if (text !== undefined) node.textContent = text;
  return node;
}

function niceStep(span, count) {
  const raw = span / Math.max(count, 1);
  const power = 10 ** Math.floor(Math.log10(raw));
  for (const m of [1, 2, 2.5, 5, 10]) if (raw <= m * power) return m * power;
  return 10 * power;
}

function ticks(lo, hi, count) {
  const step = niceStep(hi - lo, count);
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  return { values: out, step };
}

function tickLabel(value, step) {
  const digits = Math.max(0, -Math.floor(Math.log10(step) + 1e-9));
  return value.toFixed(Math.min(digits, 6));
}

function extent(series, axis) {
  let lo = Infinity;
  let hi = -Infinity;
  for (const s of series) {
    for (const v of s[axis]) {
      if (v === null || !Number.isFinite(v)) continue;
      if (v < lo) lo = v;
      if (v > hi) hi = v;
    }
  }
  if (!Number.isFinite(lo)) return null;
  if (hi - lo < 1e-9) {
    const pad = Math.max(Math.abs(lo) * 0.1, 1e-3);
    return [lo - pad, hi + pad];
  }
  const pad = (hi - lo) * 0.04;
  return [lo - pad, hi + pad];
}

// One plot: series {name, label, x[], y[], color, width, dash}; nulls break a line.
function drawPlot(node, { series, xLabel, yLabel, equal = false, cursor = null, empty = "no plan yet" }) {
  // Drawn at the element's own size in pixels, so text stays readable at any panel size.
  const W = Math.max(node.clientWidth, 200);
  const H = Math.max(node.clientHeight, 150);
  node.setAttribute("viewBox", `0 0 ${W} ${H}`);
  const m = { l: 54, r: 10, t: 24, b: 34 };
  node.replaceChildren();
  node.plot = null;
  const drawn = series.filter((s) => s.x.length > 0);
  let xr = extent(drawn, "x");
  let yr = extent(drawn, "y");
  if (!xr || !yr) {
    node.append(svg("text", { x: W / 2, y: H / 2, "text-anchor": "middle", class: "empty" }, empty));
    return;
  }
  const pw = W - m.l - m.r;
  const ph = H - m.t - m.b;
  if (equal) {
    // Same scale on both axes, so a circle looks round.
    const scale = Math.max((xr[1] - xr[0]) / pw, (yr[1] - yr[0]) / ph);
    const cx = (xr[0] + xr[1]) / 2;
    const cy = (yr[0] + yr[1]) / 2;
    xr = [cx - (scale * pw) / 2, cx + (scale * pw) / 2];
    yr = [cy - (scale * ph) / 2, cy + (scale * ph) / 2];
  }
  const sx = (v) => m.l + ((v - xr[0]) / (xr[1] - xr[0])) * pw;
  const sy = (v) => m.t + ph - ((v - yr[0]) / (yr[1] - yr[0])) * ph;
  const grid = svg("g", { class: "grid" });
  const xt = ticks(xr[0], xr[1], 7);
  for (const v of xt.values) {
    grid.append(svg("line", { class: "gridline", x1: sx(v), x2: sx(v), y1: m.t, y2: m.t + ph }));
    grid.append(svg("text", { x: sx(v), y: m.t + ph + 14, "text-anchor": "middle" }, tickLabel(v, xt.step)));
  }
  const yt = ticks(yr[0], yr[1], 6);
  for (const v of yt.values) {
    grid.append(svg("line", { class: "gridline", x1: m.l, x2: m.l + pw, y1: sy(v), y2: sy(v) }));
    grid.append(svg("text", { x: m.l - 5, y: sy(v) + 4, "text-anchor": "end" }, tickLabel(v, yt.step)));
  }
  node.append(grid);
  node.append(svg("rect", { class: "axis", x: m.l, y: m.t, width: pw, height: ph, fill: "none" }));
  node.append(svg("text", { x: m.l + pw / 2, y: H - 4, "text-anchor": "middle" }, xLabel));
  node.append(svg("text", { x: 12, y: m.t + ph / 2, "text-anchor": "middle", transform: `rotate(-90 12 ${m.t + ph / 2})` }, yLabel));
  const clipId = `clip-${node.id}`;
  const defs = svg("defs");
  const clip = svg("clipPath", { id: clipId });
  clip.append(svg("rect", { x: m.l, y: m.t, width: pw, height: ph }));
  defs.append(clip);
  node.append(defs);
  const lines = svg("g", { "clip-path": `url(#${clipId})` });
  const paths = {};
  for (const s of series) {
    const { d, count } = pathData(s, sx, sy);
    const attrs = { class: "series", d, stroke: s.color, "stroke-width": s.width || 1.5, "data-series": s.name, "data-points": count };
    if (s.dash) attrs["stroke-dasharray"] = s.dash;
    paths[s.name] = svg("path", attrs);
    lines.append(paths[s.name]);
  }
  const marker = svg("line", { class: "cursor", y1: m.t, y2: m.t + ph, visibility: "hidden" });
  lines.append(marker);
  node.append(lines);
  // Kept so live updates move the cursor and extend a series without drawing it all again.
  node.plot = { sx, sy, xr, paths, marker };
  moveCursor(node, cursor);
  const legend = svg("g", { class: "legend" });
  let lx = m.l + 8;
  for (const s of series) {
    if (!s.label) continue;
    legend.append(svg("line", { x1: lx, x2: lx + 16, y1: 11, y2: 11, stroke: s.color, "stroke-width": 2.5, "stroke-dasharray": s.dash || "" }));
    legend.append(svg("text", { x: lx + 20, y: 15 }, s.label));
    lx += 28 + 7 * s.label.length;
  }
  node.append(legend);
}

function pathData(s, sx, sy) {
  let d = "";
  let pen = false;
  let count = 0;
  for (let i = 0; i < s.x.length; i += 1) {
    const x = s.x[i];
    const y = s.y[i];
    if (x === null || y === null || !Number.isFinite(x) || !Number.isFinite(y)) {
      pen = false;
      continue;
    }
    d += `${pen ? "L" : "M"}${sx(x).toFixed(1)},${sy(y).toFixed(1)}`;
    pen = true;
    count += 1;
  }
  return { d, count };
}

function moveCursor(node, at) {
  const plot = node.plot;
  if (!plot) return;
  const shown = at !== null && at >= plot.xr[0] && at <= plot.xr[1];
  plot.marker.setAttribute("visibility", shown ? "visible" : "hidden");
  if (shown) {
    const x = plot.sx(at).toFixed(1);
    plot.marker.setAttribute("x1", x);
    plot.marker.setAttribute("x2", x);
  }
}

function runTime() {
  const p = ui.plan;
  return ui.run && isActive(ui.run.state) && p && ui.run.plan_id === p.id ? ui.run.t : null;
}

// While a run goes on only the time cursor and the actual path change.
function updateLive() {
  moveCursor($("#plot-velocity"), runTime());
  const xy = $("#plot-xy");
  const path = xy.plot && xy.plot.paths.actual;
  if (!path || (ui.actual.x.length && path.getAttribute("data-points") === "0")) {
    drawPlots(); // the first actual points: the legend gains its entry
    return;
  }
  const { d, count } = pathData(ui.actual, xy.plot.sx, xy.plot.sy);
  path.setAttribute("d", d);
  path.setAttribute("data-points", count);
}

function drawPlots() {
  const p = ui.plan;
  const unit = ui.unit;
  const velocity = p
    ? p.velocity.legs.map((values, leg) => ({ name: `leg${leg + 1}`, label: `${leg + 1}`, x: p.velocity.t, y: values, color: LEG_COLORS[leg], width: 1.4 }))
    : [];
  drawPlot($("#plot-velocity"), { series: velocity, xLabel: "t (s)", yLabel: "leg velocity (rev/s)", cursor: runTime() });
  const xy = [];
  if (p) {
    xy.push({ name: "desired", label: "desired", x: p.desired.x, y: p.desired.y, color: "#9aa6b8", width: 1.2, dash: "5 4" });
    xy.push({ name: "predicted", label: "predicted", x: p.predicted.x, y: p.predicted.y, color: "#4fb3ff", width: 1.6 });
  }
  xy.push({ name: "actual", label: ui.actual.x.length ? "actual" : "", x: ui.actual.x, y: ui.actual.y, color: "#ff8a3d", width: 2 });
  drawPlot($("#plot-xy"), { series: xy, xLabel: `x (${unit})`, yLabel: `y (${unit})`, equal: true });
}

function scheduleLive() {
  // Samples arrive far faster than anyone reads a plot: update a few times a second.
  if (ui.redrawPending) return;
  ui.redrawPending = true;
  setTimeout(() => {
    ui.redrawPending = false;
    renderProgress();
    updateLive();
  }, 200);
}

function resetActual() {
  ui.actual = { x: [], y: [] };
}

// -- state, progress and controls ------------------------------------------------------------

function isActive(state) {
  return state === "running" || state === "stopping";
}

function applyStatus(status) {
  if (!status || !status.state) return;
  ui.status = status;
  ui.unit = status.unit || ui.unit;
  const badge = $("#state");
  badge.textContent = status.state;
  badge.dataset.state = status.state;
  const detail = $("#state-detail");
  detail.classList.toggle("bad", Boolean(status.fault) || status.state === "estopped");
  if (status.fault) detail.textContent = `${status.fault.reason}: ${status.fault.message}`;
  else if (status.state === "estopped") detail.textContent = "emergency stop engaged: Reset, then Home";
  else if (status.run) detail.textContent = `run ${status.run.id} · plan ${status.run.plan_id} · ${status.run.phase === "approach" ? "moving to the start" : "on the path"}`;
  else if (status.activity === "homing") detail.textContent = "homing…";
  else if (status.state === "unhomed") detail.textContent = "position unknown: Home first";
  else if (status.state === "disconnected") detail.textContent = "indexers not connected";
  else if (status.gripper) detail.textContent = `gripper at ${num(status.gripper.x, 3)}, ${num(status.gripper.y, 3)}, ${num(status.gripper.z, 3)} ${ui.unit}`;
  else detail.textContent = "";
  if (status.run) {
    followProgress(status.run);
    // A run already under way when the page opened: show the plan it runs.
    if (!ui.plan || ui.plan.id !== status.run.plan_id) loadPlanOnce(status.run.plan_id);
  }
  renderMachine();
  updateControls();
}

function renderMachine() {
  const s = ui.status;
  if (!s) return;
  const rows = [];
  const g = s.gripper;
  if (g) {
    rows.push(["gripper x, y, z", `${num(g.x)}, ${num(g.y)}, ${num(g.z)} ${ui.unit}`]);
    rows.push(["roll, pitch, yaw", `${num(g.roll_deg, 2)}, ${num(g.pitch_deg, 2)}, ${num(g.yaw_deg, 2)} °`]);
  }
  if (s.lengths) rows.push(["leg lengths", s.lengths.map((v) => num(v, 3)).join(" ")]);
  rows.push(["homed", s.homed ? "yes" : "no"]);
  if (s.line) rows.push(["line", s.line.emulator ? `emulator ×${s.line.time_scale} (${s.line.port || "starting"})` : s.line.port || "—"]);
  if (s.link) {
    const late = s.link.g_late_ms;
    rows.push(["link", `tx ${s.link.tx_bytes ?? 0} B · rx ${s.link.rx_bytes ?? 0} B · util ${num(100 * (s.link.utilization || 0), 1)} %`]);
    if (late) rows.push(["G lateness p99 / max", `${num(late.p99, 2)} / ${num(late.max, 2)} ms`]);
    if (s.link.deadline_misses) rows.push(["deadline misses", String(s.link.deadline_misses), "bad"]);
  }
  rows.push(["worker", s.worker ? `${s.worker.alive ? "alive" : "down"} · pid ${s.worker.pid ?? "—"} · restarts ${s.worker.restarts}` : "—"]);
  if (s.estop_latency_ms !== null && s.estop_latency_ms !== undefined) rows.push(["last E-STOP to K", `${num(s.estop_latency_ms, 1)} ms`]);
  kvRows($("#machine"), rows);
}

function updateControls() {
  const state = ui.status ? ui.status.state : "disconnected";
  $("#btn-execute").disabled = !(ui.plan && state === "idle");
  $("#btn-stop").disabled = !(state === "executing" || state === "stopping");
  $("#btn-home").disabled = !(state === "unhomed" || state === "idle");
  $("#btn-reset").hidden = !["fault", "estopped", "disconnected"].includes(state);
}

function followProgress(progress) {
  // A progress message or a status' run: the active run, as far as it has come.
  if (!ui.run || ui.run.id !== progress.id) {
    ui.run = { id: progress.id, plan_id: progress.plan_id, state: "running" };
  }
  Object.assign(ui.run, {
    t: progress.t,
    duration_s: progress.duration_s,
    approach_s: progress.approach_s,
    progress: progress.progress,
  });
  scheduleLive();
}

function renderProgress() {
  const run = ui.run;
  const bar = $("#progress");
  const fill = $("#progress-fill");
  const text = $("#progress-text");
  if (!run) {
    fill.style.width = "0%";
    text.textContent = "no run";
    bar.dataset.state = "";
    return;
  }
  const fraction = run.state === "completed" ? 1 : Math.min(Math.max(run.progress || 0, 0), 1);
  const percent = Math.round(fraction * 100);
  fill.style.width = `${fraction * 100}%`;
  bar.setAttribute("aria-valuenow", String(percent));
  bar.dataset.state = run.state;
  const scale = ui.status && ui.status.line ? ui.status.line.time_scale || 1 : 1;
  if (isActive(run.state)) {
    const left = Math.max((run.duration_s || 0) - (run.t || 0), 0) / scale;
    const phase = run.t < 0 ? "to the start · " : "";
    text.textContent = `run ${run.id} · ${phase}${percent}% · ${seconds(left)} left`;
  } else {
    text.textContent = `run ${run.id} · ${run.state} · ${percent}%`;
  }
}

// A status from an HTTP answer, unless the live events have said something newer since the
// call was made (the event may overtake the answer).
function applyAnswer(status, seqAtCall) {
  if (ui.stateSeq === seqAtCall) applyStatus(status);
}

async function control(path, body, { urgentCall = false } = {}) {
  notice("");
  const seq = ui.stateSeq;
  try {
    const status = urgentCall ? await urgent(path) : await api("POST", path, body);
    applyAnswer(status, seq);
    return status;
  } catch (error) {
    notice(error.message, true);
    return null;
  }
}

async function execute() {
  if (!ui.plan) return;
  notice("");
  $("#btn-execute").disabled = true;
  try {
    const run = await api("POST", `/api/plans/${ui.plan.id}/execute`);
    startFollowing(run);
  } catch (error) {
    notice(error.message, true);
  } finally {
    updateControls();
  }
}

function startFollowing(run) {
  const fresh = !ui.run || ui.run.id !== run.id;
  ui.run = { ...(fresh ? {} : ui.run), ...run };
  if (fresh) resetActual();
  if (!ui.plan || ui.plan.id !== run.plan_id) loadPlanOnce(run.plan_id);
  renderProgress();
  refreshHistory();
}

function loadPlanOnce(planId) {
  if (ui.loadingPlan === planId) return;
  ui.loadingPlan = planId;
  loadPlan(planId).finally(() => {
    ui.loadingPlan = null;
  });
}

async function loadPlan(planId) {
  try {
    const result = await api("GET", `/api/plans/${planId}`);
    showPlan(result);
  } catch (error) {
    notice(error.message, true);
  }
}

// -- runs ------------------------------------------------------------------------------------

async function refreshHistory() {
  try {
    ui.history = await api("GET", "/api/runs?limit=50");
  } catch {
    return;
  }
  const body = $("#history tbody");
  body.replaceChildren();
  for (const run of ui.history) {
    const elapsed = run.ended_at ? run.ended_at - run.created_at : null;
    const errors = run.errors;
    const csv = `/api/runs/${run.id}/samples.csv?token=${encodeURIComponent(ui.token)}`;
    const row = el(
      "tr",
      { "data-run": run.id, "data-state": run.state, class: ui.run && ui.run.id === run.id ? "current" : null, title: run.fault ? run.fault.message : "show this run's path" },
      el("td", { text: `#${run.id}` }),
      el("td", { text: `#${run.plan_id}` }),
      el("td", {}, el("span", { class: `tag ${run.state}`, text: run.state })),
      el("td", { text: elapsed === null ? "…" : seconds(elapsed) }),
      el("td", { class: "errors", text: errors ? `${small(errors.path_error_avg)} / ${small(errors.path_error_max)}` : "—" }),
      el("td", { text: String(run.sample_count) }),
      el("td", {}, el("a", { href: csv, download: `run-${run.id}-samples.csv`, title: "samples as CSV", text: "csv" })),
    );
    row.addEventListener("click", (event) => {
      if (event.target.tagName !== "A") showRun(run.id);
    });
    body.append(row);
  }
}

async function showRun(runId) {
  try {
    const run = await api("GET", `/api/runs/${runId}`);
    if (!ui.plan || ui.plan.id !== run.plan_id) await loadPlan(run.plan_id);
    ui.run = run;
    const keep = run.samples.t.map((t) => t >= 0);
    ui.actual = { x: run.samples.x.filter((_, i) => keep[i]), y: run.samples.y.filter((_, i) => keep[i]) };
    renderProgress();
    drawPlots();
    for (const row of $$("#history tbody tr")) row.classList.toggle("current", Number(row.dataset.run) === runId);
  } catch (error) {
    notice(error.message, true);
  }
}

function onRunEvent(run) {
  const followed = ui.run && ui.run.id === run.id;
  if (isActive(run.state)) {
    if (!followed) startFollowing(run);
  } else if (followed) {
    Object.assign(ui.run, run);
    renderProgress();
    // The finished run as stored: every sample, and the errors once computed.
    showRun(run.id);
  }
  refreshHistory();
}

function onSample(message) {
  if (!ui.run || ui.run.id !== message.run_id || message.t < 0 || !message.gripper) return;
  ui.actual.x.push(message.gripper[0]);
  ui.actual.y.push(message.gripper[1]);
  if (ui.status) ui.status.lengths = message.lengths;
  scheduleLive();
}

// -- live events -----------------------------------------------------------------------------

let backoff = 500;

function connectEvents() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const socket = new WebSocket(`${scheme}://${location.host}/api/events?token=${encodeURIComponent(ui.token)}`);
  ui.socket = socket;
  socket.addEventListener("open", () => {
    backoff = 500;
    notice("");
  });
  socket.addEventListener("message", (event) => {
    let message;
    try {
      message = JSON.parse(event.data);
    } catch {
      return;
    }
    handleEvent(message);
  });
  socket.addEventListener("close", (event) => {
    if (event.code === 1008) {
      askToken();
      return;
    }
    notice("Live connection lost; reconnecting…", true);
    setTimeout(connectEvents, backoff);
    backoff = Math.min(backoff * 2, 5000);
  });
}

function handleEvent(message) {
  switch (message.type) {
    case "state":
      ui.stateSeq += 1;
      applyStatus(message);
      break;
    case "progress":
      followProgress(message);
      break;
    case "sample":
      onSample(message);
      break;
    case "run":
      onRunEvent(message.run);
      break;
    case "fault":
      notice(`Fault: ${message.fault.reason}: ${message.fault.message}`, true);
      break;
    case "stats":
      if (ui.status) {
        ui.status.link = message.link;
        renderMachine();
      }
      break;
    default:
      break;
  }
}

// -- the 3D view -----------------------------------------------------------------------------

async function setupScene() {
  try {
    const scene = await api("GET", "/api/scene");
    if (!scene.enabled) throw new Error("no scene");
    const url = `${location.protocol}//${location.hostname}:${scene.port}/`;
    $("#scene").src = url;
    $("#scene-link").href = url;
    $("#scene-note").textContent = "live pose solid, plan preview translucent";
  } catch {
    $("#scene").hidden = true;
    $("#scene-link").hidden = true;
    $("#scene-off").hidden = false;
  }
}

// -- start -----------------------------------------------------------------------------------

async function start() {
  initToken();
  if (!ui.token) {
    askToken();
    return;
  }
  $("#btn-estop").addEventListener("click", estop);
  document.addEventListener("keydown", (event) => {
    if (event.key === "Escape") estop();
  });
  $("#btn-stop").addEventListener("click", () => control("/api/stop", undefined, { urgentCall: true }));
  $("#btn-home").addEventListener("click", () => control("/api/home", { mode: $("#home-mode").value }));
  $("#btn-reset").addEventListener("click", () => control("/api/reset"));
  $("#btn-execute").addEventListener("click", execute);
  $("#plan-form").addEventListener("submit", planFromEditor);
  $("#plan-form").addEventListener("input", editorChanged);
  $("#path-type").addEventListener("change", () => {
    const type = $("#path-type").value;
    renderPathFields(type);
    $("#planner-name").value = PATHS[type].planner;
    renderPlannerFields(PATHS[type].planner);
  });
  $("#planner-name").addEventListener("change", () => renderPlannerFields($("#planner-name").value));
  for (const button of $$(".cases button")) button.addEventListener("click", () => loadCase(button.dataset.case));

  connectEvents();
  const [config, planners] = await Promise.all([api("GET", "/api/config").catch(() => null), api("GET", "/api/planners").catch(() => [])]);
  ui.config = config;
  if (config) ui.unit = config.geometry.unit;
  ui.planners = planners;
  const select = $("#planner-name");
  for (const p of planners) select.append(el("option", { value: p.name, text: p.name.replaceAll("_", " ") }));
  $("#path-type").value = "circle";
  renderPathFields("circle");
  select.value = PATHS.circle.planner;
  renderPlannerFields(select.value);
  drawPlots();
  window.addEventListener("resize", () => {
    clearTimeout(ui.resizeTimer);
    ui.resizeTimer = setTimeout(drawPlots, 150);
  });
  setupScene();
  refreshHistory();
}

start();
