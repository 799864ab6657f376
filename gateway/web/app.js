// The fitting page: plain ES module, no build step. Everything it knows of the hand comes from
// the gateway (the dictionary's names, units and limits; the calibration's steps and
// proposal from the master library); live data from the gateway's event stream (SSE).

const $ = (id) => document.getElementById(id);
const el = (tag, attrs = {}, ...children) => {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v;
    else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else if (v !== undefined && v !== null) e.setAttribute(k, v);
  }
  for (const c of children) e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return e;
};

const HISTORY_S = 10;
const state = {
  node: 16,
  dict: null,
  params: new Map(), // name -> row
  thresholds: {},
  sim: false,
  lastEmg: { close: 0, open: 0, command: 0, flags: 0 },
  calibration: null,
  training: null,
  hand: { t: [], aperture: [], force: [], current: [] },
  emg: { t: [], close: [], open: [] },
  plots: {},
  tests: {}, // the last bench tests' results, by name
  patient: null, // the simulated patient (with --sim): its sites' rest and maximal levels
};

// ---------------------------------------------------------------- the API
class ApiError extends Error {
  constructor(status, message) { super(message); this.status = status; }
}

// The page signs in once (the gateway's one-time link, or its token in the form below) and
// holds an HttpOnly session cookie the browser sends by itself: no token in this script, its
// storage or an address. Every request says it is the page's own (X-Myohand-Request: a form
// or a no-cors request from another page cannot), and the gateway checks its Origin.
async function api(method, path, body, raw = false) {
  const headers = { "X-Myohand-Request": "1" };
  let payload;
  if (body !== undefined) {
    if (typeof body === "string") { payload = body; headers["Content-Type"] = "text/plain"; }
    else { payload = JSON.stringify(body); headers["Content-Type"] = "application/json"; }
  }
  const r = await fetch(path, { method, headers, body: payload, credentials: "same-origin" });
  if (r.status === 401) { showLogin(); throw new ApiError(401, "sign in to the gateway"); }
  if (raw && r.ok) return r.text();
  const text = await r.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch { data = { error: text }; }
  if (!r.ok) {
    const why = data && data.error ? data.error + (data.meaning ? ` (${data.meaning})` : "") : `HTTP ${r.status}`;
    throw new ApiError(r.status, why);
  }
  return data;
}

function showLogin() {
  $("login").hidden = false;
  $("connection").textContent = "signed out";
}

$("login").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  try {
    await api("POST", "/login", { token: $("token").value });
    $("token").value = "";
    $("login").hidden = true;
    $("login-error").textContent = "";
    start();
  } catch (e) {
    $("login-error").textContent = e.status === 401 ? "the gateway refused this token" : e.message;
  }
});

// ---------------------------------------------------------------- tabs (WAI-ARIA tabs pattern)
const tabs = [...document.querySelectorAll('[role="tab"]')];
function selectTab(tab, focus = true) {
  for (const t of tabs) {
    const on = t === tab;
    t.setAttribute("aria-selected", on);
    t.tabIndex = on ? 0 : -1;
    $(t.getAttribute("aria-controls")).hidden = !on;
  }
  if (focus) tab.focus();
  onView(tab.id.slice(4));
}
for (const t of tabs) {
  t.addEventListener("click", () => selectTab(t));
  t.addEventListener("keydown", (ev) => {
    const i = tabs.indexOf(t);
    const to = { ArrowRight: i + 1, ArrowLeft: i - 1, Home: 0, End: tabs.length - 1 }[ev.key];
    if (to === undefined) return;
    ev.preventDefault();
    selectTab(tabs[(to + tabs.length) % tabs.length]);
  });
}

let viewTimer = null;
function onView(name) {
  clearInterval(viewTimer);
  if (name === "hand") { readTemperatures(); viewTimer = setInterval(readTemperatures, 2000); }
  if (name === "emg") emgStream(true);
  if (name === "tuning") loadParams().then(renderTuning);
  if (name === "profiles") loadApproved();
  if (name === "report") renderReport();
  if (name === "bus") loadBus();
  for (const p of Object.values(state.plots)) p.setSize(plotSize(p.root.parentElement));
}

// ---------------------------------------------------------------- the bus
async function loadBus() {
  const nodes = await api("GET", "/api/nodes");
  let ids = [];
  try { ids = await api("POST", "/api/scan?timeout_ms=200"); } catch { /* identity is optional */ }
  const body = $("nodes").tBodies[0];
  body.replaceChildren();
  for (const n of nodes) {
    const id = ids.find((i) => i.node === n.node) || {};
    const device = id.myohand ? "myohand" : id.vendor_id !== undefined ? `vendor 0x${(id.vendor_id ?? 0).toString(16)}` : "–";
    body.append(el("tr", {}, el("td", {}, n.node), el("td", {}, n.state + (n.held ? ` (held: ${n.held})` : "")),
      el("td", {}, device), el("td", {}, id.serial ?? "–"), el("td", {}, id.revision !== undefined && id.revision !== null ? `0x${id.revision.toString(16)}` : "–"), el("td", {}, n.boots)));
  }
  const sel = $("node");
  const hands = nodes.filter((n) => (ids.find((i) => i.node === n.node) || {}).myohand).map((n) => n.node);
  const options = hands.length ? hands : [state.node];
  sel.replaceChildren(...options.map((n) => el("option", { value: n }, `node ${n}`)));
  sel.value = String(state.node);
}
$("node").addEventListener("change", (ev) => { state.node = Number(ev.target.value); });

// ---------------------------------------------------------------- live data
async function connectEvents() {
  // Same-origin: the browser sends the session cookie with the stream's request.
  const es = new EventSource("/api/events");
  es.onopen = () => { $("connection").textContent = `connected · node ${state.node}`; };
  es.onerror = () => {
    $("connection").textContent = "the event stream was lost: reconnecting";
    es.close();
    setTimeout(connectEvents, 2000);
  };
  es.onmessage = (m) => {
    let e;
    try { e = JSON.parse(m.data); } catch { return; }
    onEvent(e);
  };
}

const signal = (e, name) => (e.signals.find((s) => s.name === name) || {}).value;

function push(series, t, values) {
  series.t.push(t);
  for (const [k, v] of Object.entries(values)) series[k].push(v);
  while (series.t.length && series.t[0] < t - HISTORY_S) for (const k of Object.keys(series)) series[k].shift();
}

function onEvent(e) {
  if (e.event === "pdo" && e.node === state.node) {
    const t = e.at_ms / 1000;
    if (e.pdo === 1) {
      const v = (n) => signal(e, `status.${n}`);
      $("r-state").textContent = state.dict ? state.dict.states[v("state")] ?? v("state") : v("state");
      $("r-mode").textContent = state.dict ? state.dict.grip_modes[v("grip-mode")] ?? v("grip-mode") : v("grip-mode");
      $("r-aperture").textContent = `${v("aperture").toFixed(1)} mm`;
      $("r-force").textContent = `${v("force").toFixed(1)} N`;
      $("r-current").textContent = `${(v("current") / 1000).toFixed(2)} A`;
      push(state.hand, t, { aperture: v("aperture"), force: v("force"), current: v("current") / 1000 });
      draw("hand");
    } else if (e.pdo === 2) {
      $("r-battery").textContent = `${(signal(e, "status.battery") / 1000).toFixed(2)} V`;
      $("r-faults").textContent = faultWords(signal(e, "status.faults"));
    } else if (e.pdo === 4) {
      const v = (n) => signal(e, `emg-levels.${n}`);
      state.lastEmg = { close: v("close"), open: v("open"), command: v("command"), flags: v("flags") };
      push(state.emg, t, { close: v("close"), open: v("open") });
      renderChannels();
      draw("emg");
    }
  } else if (e.event !== "pdo") {
    logEvent(e);
  }
}

function faultWords(bits) {
  if (!bits) return "none";
  const names = state.dict ? state.dict.faults : [];
  return names.filter((_, i) => bits & (1 << i)).join(", ") || `0x${bits.toString(16)}`;
}

async function readTemperatures() {
  try {
    const [rotor, stator] = await Promise.all([10, 11].map((s) => api("GET", `/api/nodes/${state.node}/sdo/0x2001/${s}`)));
    $("r-temps").textContent = `rotor ${rotor.text}, stator ${stator.text}`;
  } catch (e) { $("r-temps").textContent = e.message; }
}

function logEvent(e) {
  const t = e.at_ms !== undefined ? `${(e.at_ms / 1000).toFixed(1)} s ` : "";
  let text;
  switch (e.event) {
    case "emcy": text = `EMCY node ${e.node}: ${e.code} ${e.meaning}`; break;
    case "state-changed": text = `node ${e.node}: ${e.from} → ${e.to}`; break;
    case "node-up": text = `node ${e.node} is up`; break;
    case "node-down": text = `node ${e.node} is silent`; break;
    default: text = `${e.event}: ${JSON.stringify(e)}`;
  }
  const list = $("events");
  list.prepend(el("li", { class: e.event === "emcy" ? "error" : "" }, t + text));
  while (list.children.length > 200) list.lastChild.remove();
}

// ---------------------------------------------------------------- plots (uPlot)
function plotSize(container) {
  return { width: Math.max(300, container.clientWidth || 600), height: 220 };
}

function makePlot(name, container, series, thresholds) {
  const opts = {
    ...plotSize(container),
    scales: { x: { time: false } },
    axes: [{ label: "s" }, {}],
    series: [{}, ...series],
    hooks: thresholds ? { draw: [(u) => drawThresholds(u)] } : {},
  };
  state.plots[name] = new uPlot(opts, [[], ...series.map(() => [])], container);
}

function drawThresholds(u) {
  const ctx = u.ctx;
  const marks = [
    [state.thresholds["emg.dead-zone.close"], "#1b6e20", [6, 4]], [state.thresholds["emg.full-scale.close"], "#1b6e20", []],
    [state.thresholds["emg.dead-zone.open"], "#0b5394", [6, 4]], [state.thresholds["emg.full-scale.open"], "#0b5394", []],
  ];
  ctx.save();
  for (const [v, colour, dash] of marks) {
    if (v === undefined) continue;
    const y = u.valToPos(v, "y", true);
    ctx.strokeStyle = colour; ctx.setLineDash(dash); ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(u.bbox.left, y); ctx.lineTo(u.bbox.left + u.bbox.width, y); ctx.stroke();
  }
  ctx.restore();
}

function draw(name) {
  const p = state.plots[name];
  if (!p || p.root.closest("[hidden]")) return;
  const s = name === "hand" ? state.hand : state.emg;
  const cols = name === "hand" ? [s.t, s.aperture, s.force, s.current] : [s.t, s.close, s.open];
  p.setData(cols);
}

// ---------------------------------------------------------------- the EMG channels
const SITES = [["close", "#ch-close"], ["open", "#ch-open"]];
const pct = (v) => `${(Math.min(1023, Math.max(0, v)) / 1023) * 100}%`;

function buildChannels() {
  for (const [site, sel] of SITES) {
    const box = document.querySelector(sel);
    box.replaceChildren(
      el("div", { class: "label" }, el("span", {}, `${site} channel`), el("span", { id: `lv-${site}` }, "–")),
      el("div", { class: "track", id: `track-${site}` },
        el("div", { class: "level", id: `level-${site}` }),
        el("div", { class: "band", id: `band-${site}`, hidden: "" }),
        mark(site, "dead-zone"), mark(site, "full-scale")));
  }
}

function mark(site, kind) {
  const name = `emg.${kind}.${site}`;
  const m = el("button", {
    class: `mark ${kind === "full-scale" ? "full" : "dead"}`, id: `mark-${kind}-${site}`, role: "slider", type: "button",
    "aria-label": `${site} ${kind.replace("-", " ")}`, "aria-valuemin": 0, "aria-valuemax": 1023, "data-name": name,
  }, el("span", {}, ""));
  m.addEventListener("pointerdown", (ev) => {
    ev.preventDefault();
    m.setPointerCapture(ev.pointerId);
    m.focus();
    const track = $(`track-${site}`).getBoundingClientRect();
    const at = (x) => Math.round(Math.min(1, Math.max(0, (x - track.left) / track.width)) * 1023);
    const move = (e) => showMark(m, at(e.clientX));
    const up = (e) => {
      m.removeEventListener("pointermove", move);
      m.removeEventListener("pointerup", up);
      commitThreshold(name, at(e.clientX));
    };
    m.addEventListener("pointermove", move);
    m.addEventListener("pointerup", up);
  });
  m.addEventListener("keydown", (ev) => {
    const step = { ArrowRight: 5, ArrowUp: 5, ArrowLeft: -5, ArrowDown: -5, PageUp: 25, PageDown: -25 }[ev.key];
    if (step === undefined) return;
    ev.preventDefault();
    commitThreshold(name, Math.min(1023, Math.max(0, (state.thresholds[name] ?? 0) + step)));
  });
  return m;
}

function showMark(m, v) {
  m.style.left = pct(v);
  m.setAttribute("aria-valuenow", v);
  m.setAttribute("aria-valuetext", `${v} counts`);
  m.querySelector("span").textContent = `${v}`;
}

async function commitThreshold(name, v) {
  const msg = $("threshold-message");
  const row = state.dict && state.dict.entries.find((r) => r.name === name);
  if (row && (v < row.min || v > row.max)) {
    msg.className = "error";
    msg.textContent = `${name} = ${v} counts refused: its limits are ${row.min}..${row.max} counts`;
    renderChannels();
    return;
  }
  try {
    const back = await api("PUT", `/api/nodes/${state.node}/params/${name}`, { value: v });
    state.thresholds[name] = back.value;
    msg.className = "ok";
    msg.textContent = `${name} = ${back.value} counts (limits ${back.min}..${back.max} counts)`;
  } catch (e) {
    msg.className = "error";
    msg.textContent = `${name} = ${v} counts refused: ${e.message} (a dead zone stays below its full scale)`;
  }
  renderChannels();
}

function renderChannels() {
  const e = state.lastEmg;
  for (const [site] of SITES) {
    const level = e[site] ?? 0;
    $(`level-${site}`).style.width = pct(level);
    $(`lv-${site}`).textContent = `${level} counts`;
    for (const kind of ["dead-zone", "full-scale"]) {
      const v = state.thresholds[`emg.${kind}.${site}`];
      if (v !== undefined) showMark($(`mark-${kind}-${site}`), v);
    }
    const band = $(`band-${site}`);
    const t = state.training;
    if (t && t.running && t.running.site === site) {
      band.hidden = false;
      band.style.left = pct(t.running.low);
      band.style.width = `${((t.running.high - t.running.low) / 1023) * 100}%`;
    } else band.hidden = true;
  }
  const dir = e.command > 0 ? "closes" : e.command < 0 ? "opens" : "holds";
  const flags = ["close active", "open active", "co-contraction"].filter((_, i) => e.flags & (1 << i));
  $("command").textContent = `command ${e.command > 0 ? "+" : ""}${e.command} per mille (${dir}) · ${flags.join(", ") || "both at rest"}`;
}

async function loadThresholds() {
  for (const n of ["emg.dead-zone.close", "emg.full-scale.close", "emg.dead-zone.open", "emg.full-scale.open"]) {
    const row = state.params.get(n);
    if (row) state.thresholds[n] = row.value;
  }
  renderChannels();
}

async function emgStream(on) {
  try { await api("POST", `/api/nodes/${state.node}/emg`, { on }); } catch (e) { $("threshold-message").textContent = e.message; }
}

// ---------------------------------------------------------------- calibration and training
let pollTimer = null;
function poll(fn) { clearInterval(pollTimer); pollTimer = setInterval(fn, 250); fn(); }

$("cal-start").addEventListener("click", async () => {
  $("cal-result").replaceChildren();
  try {
    state.calibration = await api("POST", `/api/nodes/${state.node}/calibration`, {
      positions: Number($("cal-positions").value),
      rest_ms: Math.round(Number($("cal-rest").value) * 1000),
      contract_ms: Math.round(Number($("cal-contract").value) * 1000),
    });
    $("cal-cancel").hidden = false;
    poll(pollCalibration);
  } catch (e) { $("cal-step").replaceChildren(el("p", { class: "error", role: "alert" }, e.message)); }
});
$("cal-cancel").addEventListener("click", async () => {
  await api("DELETE", `/api/nodes/${state.node}/calibration`);
  clearInterval(pollTimer);
  $("cal-step").textContent = "stopped";
  $("cal-cancel").hidden = true;
  $("cal-progress").hidden = true;
});

async function pollCalibration() {
  const c = await api("GET", `/api/nodes/${state.node}/calibration`);
  state.calibration = c;
  const prog = $("cal-progress");
  if (c.running) {
    prog.hidden = false; prog.max = c.running.steps; prog.value = c.running.done;
    $("cal-step").replaceChildren(
      el("p", { class: "instruction" }, c.running.instruction),
      el("p", {}, `step ${c.running.done + 1} of ${c.running.steps} · ${(c.running.remaining_ms / 1000).toFixed(1)} s left`));
    followPatient();
    return;
  }
  clearInterval(pollTimer);
  prog.hidden = true;
  $("cal-cancel").hidden = true;
  followPatient();
  if (c.failure) { $("cal-step").replaceChildren(el("p", { class: "error", role: "alert" }, `no proposal: ${c.failure}`)); return; }
  if (c.figures) { $("cal-step").textContent = "finished"; renderProposal(c.figures, c.written); }
}

function figuresTable(f) {
  const rows = f.positions.map((p) => el("tr", {}, el("th", { scope: "row" }, p.position),
    el("td", {}, p.rest_max_close), el("td", {}, p.working_close.map((x) => x.toFixed(0)).join(" ")),
    el("td", {}, p.rest_max_open), el("td", {}, p.working_open.map((x) => x.toFixed(0)).join(" "))));
  const site = (n, s) => el("tr", {}, el("th", { scope: "row" }, n), el("td", {}, s.rest_max), el("td", {}, s.working_mean.toFixed(0)),
    el("td", {}, s.working_weakest.toFixed(0)), el("td", {}, `${(s.variability * 100).toFixed(0)} %`), el("td", {}, `${(s.crosstalk * 100).toFixed(0)} %`));
  return [
    el("table", {}, el("caption", {}, "Levels per arm position (counts)"),
      el("thead", {}, el("tr", {}, el("th", { scope: "col" }, "Position"), el("th", { scope: "col" }, "Close at rest (max)"),
        el("th", { scope: "col" }, "Close contractions"), el("th", { scope: "col" }, "Open at rest (max)"), el("th", { scope: "col" }, "Open contractions"))),
      el("tbody", {}, ...rows)),
    el("table", {}, el("caption", {}, "Per site"),
      el("thead", {}, el("tr", {}, el("th", { scope: "col" }, "Site"), el("th", { scope: "col" }, "Rest max"), el("th", { scope: "col" }, "Working"),
        el("th", { scope: "col" }, "Weakest position"), el("th", { scope: "col" }, "Variability"), el("th", { scope: "col" }, "Crosstalk"))),
      el("tbody", {}, site("close", f.close), site("open", f.open))),
  ];
}

function renderProposal(f, written) {
  const p = f.proposal;
  const out = $("cal-result");
  out.replaceChildren(...figuresTable(f),
    el("p", { id: "proposal" }, `Proposal: close dead zone ${p.dead_zone_close}, full scale ${p.full_scale_close} counts; open dead zone ${p.dead_zone_open}, full scale ${p.full_scale_open} counts.`),
    ...f.warnings.map((w) => el("p", { class: "error" }, `Warning: ${w}`)));
  if (written) { out.append(el("p", { class: "ok", id: "proposal-written" }, "The proposal is written to the hand.")); return; }
  const write = el("button", { type: "button", id: "proposal-write" }, "Write the proposal to the hand");
  const discard = el("button", { type: "button", class: "secondary" }, "Discard");
  write.addEventListener("click", async () => {
    try {
      await api("POST", `/api/nodes/${state.node}/calibration/write`, {});
      await loadParams();
      loadThresholds();
      renderProposal(f, true);
    } catch (e) { out.append(el("p", { class: "error", role: "alert" }, e.message)); }
  });
  discard.addEventListener("click", () => { out.replaceChildren(el("p", {}, "The proposal was discarded; nothing was written.")); });
  out.append(el("p", {}, write, " ", discard));
}

$("train-start").addEventListener("click", async () => {
  try {
    state.training = await api("POST", `/api/nodes/${state.node}/training`, {
      site: $("train-site").value,
      target: Number($("train-target").value) / 100,
      duration_ms: Math.round(Number($("train-duration").value) * 1000),
    });
    poll(pollTraining);
  } catch (e) { $("train-state").replaceChildren(el("p", { class: "error", role: "alert" }, e.message)); }
});

async function pollTraining() {
  const t = await api("GET", `/api/nodes/${state.node}/training`);
  state.training = t;
  renderChannels();
  followPatient();
  if (t.running) {
    $("train-state").textContent = `hold the ${t.running.site} level inside ${t.running.low}..${t.running.high} counts: ${(t.running.remaining_ms / 1000).toFixed(0)} s left, ${t.running.percent.toFixed(0)} % inside so far`;
    return;
  }
  clearInterval(pollTimer);
  const s = t.scores[t.scores.length - 1];
  if (s) $("train-state").textContent = `score: the ${s.site} site held inside ${s.low}..${s.high} counts ${s.percent.toFixed(0)} % of the time`;
}

// ---------------------------------------------------------------- the simulated patient
async function simPatient(close, open) {
  await api("POST", "/api/sim/patient/effort", { close, open, ramp_ms: 150 });
}
$("sim-close").addEventListener("input", (ev) => simPatient(ev.target.value / 100, $("sim-open").value / 100));
$("sim-open").addEventListener("input", (ev) => simPatient($("sim-close").value / 100, ev.target.value / 100));
$("sim-liftoff").addEventListener("change", (ev) => api("POST", "/api/sim/patient/lift-off", { close: false, open: ev.target.checked }));

let lastAsk = "";
function followPatient() {
  if (!state.sim || !$("sim-follow").checked) return;
  let close = 0, open = 0;
  const c = state.calibration && state.calibration.running;
  const t = state.training && state.training.running;
  if (c && c.step.kind === "contract") { if (c.step.site === "close") close = 0.5; else open = 0.5; }
  if (t && state.patient) {
    // The band's middle, through the simulated patient's own sites (GET /api/sim/patient).
    const mid = (t.low + t.high) / 2;
    const site = t.site === "close" ? state.patient.close_site : state.patient.open_site;
    const share = Math.min(1, Math.max(0, (mid - site.rest_counts) / site.mvc_counts));
    if (t.site === "close") close = share; else open = share;
  }
  const ask = `${close},${open}`;
  if (ask !== lastAsk) { lastAsk = ask; simPatient(close, open); }
}

// ---------------------------------------------------------------- tuning
async function loadParams() {
  const rows = await api("GET", `/api/nodes/${state.node}/params`);
  state.params = new Map(rows.map((r) => [r.name, r]));
  return rows;
}

function renderTuning() {
  const body = $("tuning").tBodies[0];
  body.replaceChildren();
  for (const r of state.params.values()) {
    if (r.access === "ro" || r.access === "const") continue;
    const id = `set-${r.name}`;
    const input = el("input", { id, type: typeof r.value === "number" ? "number" : "text", value: r.value,
      min: r.min ?? undefined, max: r.max ?? undefined, step: "any", "aria-describedby": `lim-${r.name}` });
    input.addEventListener("change", () => setParam(r, input));
    body.append(el("tr", {}, el("th", { scope: "row" }, el("label", { for: id }, r.name)), el("td", {}, input),
      el("td", {}, r.unit || "–"), el("td", { id: `lim-${r.name}` }, r.min !== null && r.max !== null ? `${r.min} .. ${r.max}` : "–"),
      el("td", {}, r.default), el("td", {}, r.description || "")));
  }
}

async function setParam(r, input) {
  const msg = $("tuning-message");
  const v = input.type === "number" ? Number(input.value) : input.value;
  if (input.type === "number" && (Number.isNaN(v) || (r.min !== null && v < r.min) || (r.max !== null && v > r.max))) {
    msg.className = "error";
    msg.textContent = `${r.name} = ${input.value} ${r.unit} refused: out of its limits ${r.min} .. ${r.max} ${r.unit}; nothing was changed`;
    input.value = r.value;
    input.setAttribute("aria-invalid", "true");
    return;
  }
  try {
    const back = await api("PUT", `/api/nodes/${state.node}/params/${r.name}`, { value: v });
    state.params.set(r.name, back);
    input.value = back.value;
    input.removeAttribute("aria-invalid");
    msg.className = "ok";
    msg.textContent = `${r.name} = ${back.value} ${back.unit}`;
    if (r.name.startsWith("emg.")) loadThresholds();
  } catch (e) {
    msg.className = "error";
    msg.textContent = `${r.name} = ${input.value} ${r.unit} refused: ${e.message}; nothing was changed`;
    input.value = r.value;
  }
}

// ---------------------------------------------------------------- profiles
$("profile-download").addEventListener("click", async () => {
  const text = await api("GET", `/api/nodes/${state.node}/profile`, undefined, true);
  const a = el("a", { href: URL.createObjectURL(new Blob([text], { type: "application/toml" })), download: `myohand-node-${state.node}.toml` });
  document.body.append(a);
  a.click();
  a.remove();
  $("profile-message").className = "ok";
  $("profile-message").textContent = "downloaded the profile";
});

let uploaded = null;
$("profile-file").addEventListener("change", async (ev) => {
  const f = ev.target.files[0];
  if (!f) return;
  uploaded = await f.text();
  const out = $("profile-diff");
  try {
    const d = await api("POST", `/api/nodes/${state.node}/profile/diff`, uploaded);
    if (!d.changes.length) { out.replaceChildren(el("p", {}, "The hand already has every setting of this profile.")); $("profile-import").hidden = true; return; }
    out.replaceChildren(el("table", {}, el("caption", {}, "What importing it changes"),
      el("thead", {}, el("tr", {}, el("th", { scope: "col" }, "Setting"), el("th", { scope: "col" }, "Now"), el("th", { scope: "col" }, "From the profile"))),
      el("tbody", {}, ...d.changes.map((c) => el("tr", {}, el("td", {}, c.name), el("td", {}, c.from), el("td", {}, c.to))))));
    $("profile-import").hidden = false;
  } catch (e) { out.replaceChildren(el("p", { class: "error", role: "alert" }, e.message)); $("profile-import").hidden = true; }
});
$("profile-import").addEventListener("click", async () => {
  const msg = $("profile-message");
  try {
    const r = await api("PUT", `/api/nodes/${state.node}/profile`, uploaded);
    msg.className = "ok";
    msg.textContent = `imported ${r.changes.length} settings, stored and verified`;
    $("profile-import").hidden = true;
    await loadParams();
    loadThresholds();
  } catch (e) { msg.className = "error"; msg.textContent = e.message; }
});

async function loadApproved() {
  try { $("profile-approved").textContent = await api("GET", `/api/nodes/${state.node}/profile/approved`, undefined, true); }
  catch (e) { $("profile-approved").textContent = e.message; }
}

// ---------------------------------------------------------------- bench tests
function strokePlot(container, xLabel, series, data) {
  container.replaceChildren();
  new uPlot({ ...plotSize(container), scales: { x: { time: false } }, axes: [{ label: xLabel }, {}], series: [{}, ...series] }, data, container);
}

async function runTest(name) {
  const out = $(`${name}-result`);
  const button = $(`test-${name}`);
  button.disabled = true;
  out.className = "";
  out.textContent = "measuring…";
  try {
    // The simulated prosthetist holds a force gauge (40 mm, 10 N/mm) for the grip force only.
    if (state.sim) await api("POST", "/api/sim/object", name === "grip-force" ? { size_mm: 40, stiffness_n_per_mm: 10 } : {});
    const r = await api("POST", `/api/nodes/${state.node}/tests/${name}`, {});
    state.tests[name] = r;
    if (name === "closing-time") {
      out.textContent = `closing time ${r.closing_time_s.toFixed(3)} s from ${r.from_aperture_mm.toFixed(0)} mm to contact (${r.meets_paper ? "meets" : "misses"} the paper's < ${r.paper_target_s} s)`;
      strokePlot($("closing-time-plot"), "s since the command", [{ label: "aperture (mm)", stroke: "#0b5394" }],
        [r.stroke.map((p) => p[0]), r.stroke.map((p) => p[1])]);
    } else {
      out.textContent = `peak force ${r.peak_force_n.toFixed(1)} N, held ${r.held_force_n.toFixed(1)} N, peak current ${r.peak_current_a.toFixed(2)} A (${r.samples} samples, ${r.final_state})`;
      const sorted = [...r.stroke].sort((a, b) => a[0] - b[0]);
      strokePlot($("grip-force-plot"), "aperture (mm)", [{ label: "force (N)", stroke: "#a4000f" }, { label: "current (A)", stroke: "#1b6e20" }],
        [sorted.map((p) => p[0]), sorted.map((p) => p[1]), sorted.map((p) => p[2])]);
    }
  } catch (e) {
    out.className = "error";
    out.textContent = e.message;
  } finally {
    if (state.sim) api("POST", "/api/sim/object", {}).catch(() => {});
    button.disabled = false;
  }
}
$("test-closing-time").addEventListener("click", () => runTest("closing-time"));
$("test-grip-force").addEventListener("click", () => runTest("grip-force"));

// ---------------------------------------------------------------- the report
async function renderReport() {
  const [rows, fit] = await Promise.all([loadParams(), api("GET", `/api/nodes/${state.node}/fitting`)]);
  const get = (n) => (state.params.get(n) || {}).value ?? "–";
  const r = $("report");
  const settings = rows.filter((x) => x.access === "rw" || x.access === "wo");
  r.replaceChildren(
    el("h3", {}, "myohand fitting report"),
    el("p", {}, `Date ${new Date().toISOString().slice(0, 10)} · node ${state.node} · serial ${get("identity.serial")} · firmware ${get("software-version")}`),
    el("h4", {}, "Calibration"),
    ...(fit.figures ? [...figuresTable(fit.figures), el("p", {}, fit.record && fit.record.written ? `Calibrated ${fit.record.date}; the proposal was written.` : "The proposal was not written.")]
      : [el("p", {}, "No calibration in this session.")]),
    el("h4", {}, "Training"),
    el("p", {}, fit.scores.length ? fit.scores.map((s) => `${s.site} ${s.percent.toFixed(0)} % inside ${s.low}..${s.high}`).join("; ") : "No training in this session."),
    el("h4", {}, "Tests"),
    el("p", { id: "report-tests" }, [
      fit.tests["closing-time"] ? `closing time ${fit.tests["closing-time"].closing_time_s.toFixed(3)} s (the paper: under 0.4 s)` : null,
      fit.tests["grip-force"] ? `grip force: peak ${fit.tests["grip-force"].peak_force_n.toFixed(1)} N, held ${fit.tests["grip-force"].held_force_n.toFixed(1)} N (limit ${get("grip.max-force.opposed")} N)` : null,
    ].filter(Boolean).join("; ") || "No test in this session."),
    el("h4", {}, "Settings"),
    el("table", {}, el("thead", {}, el("tr", {}, el("th", { scope: "col" }, "Setting"), el("th", { scope: "col" }, "Value"), el("th", { scope: "col" }, "Default"))),
      el("tbody", {}, ...settings.map((s) => el("tr", {}, el("td", {}, s.name), el("td", {}, `${s.value} ${s.unit}`), el("td", {}, `${s.default} ${s.unit}`))))),
  );
}
$("report-refresh").addEventListener("click", renderReport);
$("report-print").addEventListener("click", () => window.print());

// ---------------------------------------------------------------- start
async function start() {
  try {
    state.dict = await api("GET", "/api/dictionary");
  } catch (e) { $("connection").textContent = e.message; return; }
  try { state.patient = await api("GET", "/api/sim/patient"); state.sim = true; $("sim-panel").hidden = false; } catch { state.sim = false; }
  buildChannels();
  makePlot("hand", $("hand-plot"), [
    { label: "aperture (mm)", stroke: "#0b5394" }, { label: "force (N)", stroke: "#a4000f" }, { label: "current (A)", stroke: "#1b6e20" }]);
  makePlot("emg", $("emg-plot"), [{ label: "close (counts)", stroke: "#1b6e20" }, { label: "open (counts)", stroke: "#0b5394" }], true);
  await loadBus().catch((e) => { $("connection").textContent = e.message; });
  await loadParams().then(loadThresholds).catch(() => {});
  connectEvents();
  document.body.dataset.ready = "1";
}

window.addEventListener("load", start);
