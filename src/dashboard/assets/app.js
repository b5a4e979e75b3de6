// rehab-ilc dashboard script, written for this project (no third-party code, no build step).
// Pages: data-page="overview" | "station" | "admin" | "login" on <body>.
"use strict";

const SVG = "http://www.w3.org/2000/svg";
let me = null; // {user, role, csrf}

function el(tag, attrs, text) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}

function fmt(v, digits) {
  return v === null || v === undefined || !isFinite(v) ? "–" : Number(v).toFixed(digits);
}

async function api(method, path, body) {
  const headers = { "Content-Type": "application/json" };
  if (me && method !== "GET") headers["X-CSRF-Token"] = me.csrf;
  const r = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body), credentials: "same-origin" });
  if (r.status === 401) { location.href = "/login"; throw new Error("log in first"); }
  const text = await r.text();
  const data = text ? JSON.parse(text) : null;
  if (!r.ok) throw new Error((data && data.field ? data.field + ": " : "") + (data ? data.message : r.statusText));
  return data;
}

// ---- plots (SVG, drawn here) ----------------------------------------------------------------

function niceTicks(lo, hi, n) {
  const span = hi - lo || 1;
  const raw = span / n;
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const step = [1, 2, 2.5, 5, 10].map((m) => m * mag).find((s) => s >= raw) || raw;
  const ticks = [];
  for (let t = Math.ceil(lo / step) * step; t <= hi + step * 1e-9; t += step) ticks.push(+t.toPrecision(12));
  return ticks;
}

// spec: {title, xlabel, ylabel, integerX, series: [{x, y, color, opacity, width, dash, label}],
//        hlines: [{y, color, dash, label}]}
function plot(svg, spec) {
  while (svg.firstChild) svg.removeChild(svg.firstChild);
  const W = svg.clientWidth || 480, H = svg.clientHeight || 260;
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
  const xs = [], ys = [];
  for (const s of spec.series) { s.x.forEach((v) => Number.isFinite(v) && xs.push(v)); s.y.forEach((v) => Number.isFinite(v) && ys.push(v)); }
  // a line marked `edge` (an alarm threshold) never stretches the scale: the data decide it
  for (const h of spec.hlines || []) if (Number.isFinite(h.y) && !h.edge) ys.push(h.y);
  const add = (tag, attrs, text) => { const e = document.createElementNS(SVG, tag); for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v); if (text !== undefined) e.textContent = text; svg.appendChild(e); return e; };
  add("text", { x: 58, y: 15, class: "title" }, spec.title);
  if (!xs.length) { add("text", { x: W / 2 - 40, y: H / 2 }, "no data yet"); return; }
  let [x0, x1] = [Math.min(...xs), Math.max(...xs)], [y0, y1] = [Math.min(...ys), Math.max(...ys)];
  // spec.yFloor [lo, hi]: the axis spans at least this (a little noise is not full height);
  // spec.yZero: the axis starts at 0 (figures that are never negative)
  if (spec.yFloor) { y0 = Math.min(y0, spec.yFloor[0]); y1 = Math.max(y1, spec.yFloor[1]); }
  if (spec.yZero) { y0 = Math.min(0, y0); }
  if (x0 === x1) { x0 -= 1; x1 += 1; }
  // room at both ends: a cycle's first and last samples (an end-of-cycle step in alpha or y)
  // are drawn inside the frame, not on its border
  const xpad = (x1 - x0) * 0.015; x0 -= xpad; x1 += xpad;
  if (y0 === y1) { y0 -= 1; y1 += 1; }
  const pad = (y1 - y0) * 0.06; y0 -= spec.yZero && y0 === 0 ? 0 : pad; y1 += pad;
  // the legend (labelled series and lines) gets a band of its own between the title and the
  // plot frame, so it never covers data
  for (const h of spec.hlines || []) {
    const off = h.y > y1 ? "above" : h.y < y0 ? "below" : null;
    if (off && h.label) h.label = `${h.label} (${off} the scale)`;
  }
  const items = spec.series.filter((s) => s.label).concat((spec.hlines || []).filter((h) => h.label)).concat(spec.band && spec.band.label ? [{ label: spec.band.label, color: spec.band.color }] : []);
  const itemWidth = (it) => 30 + 6.2 * it.label.length;
  const place = [];
  let row = 0, cx = 58;
  for (const it of items) {
    if (cx + itemWidth(it) > W - 12 && cx > 58) { row += 1; cx = 58; }
    place.push({ x: cx, row });
    cx += itemWidth(it) + 8;
  }
  const bands = items.length ? row + 1 : 0;
  const m = { l: 58, r: 12, t: 24 + 16 * bands + (bands ? 4 : 0), b: 40 };
  const X = (v) => m.l + ((v - x0) / (x1 - x0)) * (W - m.l - m.r);
  const Y = (v) => H - m.b - ((v - y0) / (y1 - y0)) * (H - m.t - m.b);
  const g = add("g", { class: "grid" });
  // spec.integerX: a count on the x axis (sessions) gets whole ticks only
  for (const t of niceTicks(x0, x1, 7).filter((v) => !spec.integerX || Number.isInteger(v))) {
    const l = document.createElementNS(SVG, "line"); l.setAttribute("x1", X(t)); l.setAttribute("x2", X(t)); l.setAttribute("y1", m.t); l.setAttribute("y2", H - m.b); g.appendChild(l);
    add("text", { x: X(t), y: H - m.b + 14, "text-anchor": "middle" }, String(t));
  }
  for (const t of niceTicks(y0, y1, 5)) {
    const l = document.createElementNS(SVG, "line"); l.setAttribute("x1", m.l); l.setAttribute("x2", W - m.r); l.setAttribute("y1", Y(t)); l.setAttribute("y2", Y(t)); g.appendChild(l);
    add("text", { x: m.l - 5, y: Y(t) + 4, "text-anchor": "end" }, String(t));
  }
  add("rect", { x: m.l, y: m.t, width: W - m.l - m.r, height: H - m.t - m.b, fill: "none", stroke: "#888" });
  add("text", { x: (W + m.l) / 2, y: H - 6, "text-anchor": "middle" }, spec.xlabel);
  add("text", { x: 12, y: (H - m.b + m.t) / 2, transform: `rotate(-90 12 ${(H - m.b + m.t) / 2})`, "text-anchor": "middle" }, spec.ylabel);
  for (const h of spec.hlines || []) {
    if (!isFinite(h.y)) continue;
    const off = h.y > y1 ? "above" : h.y < y0 ? "below" : null;
    const at = off === "above" ? y1 : off === "below" ? y0 : h.y;
    add("line", { x1: m.l, x2: W - m.r, y1: Y(at), y2: Y(at), stroke: h.color, "stroke-dasharray": off ? "2 3" : (h.dash || "6 4"), "stroke-width": off ? 3 : 1.5, class: off ? "off-scale" : "" });
  }
  for (const s of spec.series) {
    const pts = s.x.map((x, i) => (Number.isFinite(x) && Number.isFinite(s.y[i]) ? `${X(x).toFixed(1)},${Y(s.y[i]).toFixed(1)}` : null)).filter(Boolean);
    add("polyline", { points: pts.join(" "), fill: "none", stroke: s.color, "stroke-width": s.width || 1.5, "stroke-opacity": s.opacity === undefined ? 1 : s.opacity, "stroke-dasharray": s.dash || "none" });
    // a lone point (one session, a first cycle) is drawn as a dot, not lost
    if (pts.length === 1 && s.color !== "none") { const [px, py] = pts[0].split(","); add("circle", { cx: px, cy: py, r: 3.5, fill: s.color, class: "point" }); }
  }
  // spec.band {lo, hi, color, label}: a shaded band (the moment criterion)
  if (spec.band && spec.band.hi > y0 && spec.band.lo < y1) {
    const top = Y(Math.min(spec.band.hi, y1)), bottom = Y(Math.max(spec.band.lo, y0));
    const r = add("rect", { x: m.l, y: top, width: W - m.l - m.r, height: Math.max(0, bottom - top), fill: spec.band.color, "fill-opacity": 0.12, class: "band" });
    svg.insertBefore(r, g.nextSibling);
  }
  // legend: in its band above the frame
  items.forEach((it, i) => {
    const lx = place[i].x, ly = 24 + 12 + place[i].row * 16;
    add("line", { x1: lx, x2: lx + 18, y1: ly - 4, y2: ly - 4, stroke: it.color, "stroke-width": 2, "stroke-dasharray": it.dash || "none", class: "legend" });
    add("text", { x: lx + 22, y: ly, class: "legend" }, it.label);
  });
}

// ---- overview ---------------------------------------------------------------------------

// A card takes the colour of its alarm signal (the highest unacknowledged priority: IEC
// 60601-1-8 red, yellow, cyan) while an alarm's condition is present; alarms whose condition
// ended (shown until acknowledged) leave it in a muted "past" style, acknowledged ones grey.
function alarmClass(status) {
  const open = status.alarms.filter((a) => !a.acknowledged_by);
  const live = open.filter((a) => a.active);
  if (live.length) return "alarm-" + live[0].priority;
  if (open.length) return "alarm-past";
  return status.alarms.length ? "alarm-acknowledged" : "";
}

// A therapist's words for the laws (the technical name on hover).
const LAW_WORDS = {
  ptype: "simple learning (P-type)", hoilc: "learning from several cycles (HOILC)", noilc: "optimal learning (NOILC)",
  roilc: "robust learning (ROILC)", aoilc: "self-tuning robust learning (AOILC)", "aoilc-n": "self-tuning robust learning per channel (AOILC-N)",
};

// A therapist's words for the states and the alarms (the codes stay in the API and on hover).
const STATE_WORDS = { learning: "adapting", converged: "stable", paused: "paused", halted: "halted", idle: "free" };
const ALARM_WORDS = {
  moment_above_threshold: "knee moment above its limit",
  theta_out_of_range: "knee angle outside its safe range",
  implausible_jump: "a reading jumped more than a leg can",
  implausible_measurement: "a sensor reading that cannot be right",
  input_deviation: "the robot ran another trajectory than the one sent",
  robot_offline: "the robot is not connected",
  overrides_dropped: "the therapist's settings no longer apply (configuration changed)",
  trajectory_reissued: "the planned movement was adjusted to new limits",
  law_failed: "the learning step failed", law_panicked: "the learning step crashed",
  law_deadline: "the learning step took too long",
  unsafe_trajectory: "the learning step proposed an unsafe movement",
  no_safe_trajectory: "no safe movement can be sent",
  station_busy: "a second robot controller announced itself",
  learning_backed_off: "the moment grew after a step: learning went back to the best movement",
  repeated_aborts: "the patient broke off several repetitions in a row",
  calibration_unusable: "the calibration gave no usable result",
  storage_failed: "cycles cannot be stored (disk full or database gone): nothing new is accepted",
};
function ago(at) {
  const s = Math.max(0, Date.now() / 1000 - at);
  if (s < 60) return `${Math.round(s)} s ago`;
  if (s < 3600) return `${Math.round(s / 60)} min ago`;
  return `${Math.round(s / 3600)} h ago`;
}
// "max |M| 14.20 Nm exceeds the alarm threshold 5.00 Nm" -> the figures in plain words
function alarmDetail(a) {
  const m = /max \|M\| ([\d.]+) Nm exceeds the alarm threshold ([\d.]+) Nm/.exec(a.message);
  if (m) return `knee moment ${Number(m[1]).toFixed(1)} Nm, above its ${Number(m[2]).toFixed(0)} Nm limit`;
  return ALARM_WORDS[a.code] || a.code;
}
function alarmText(a) {
  return alarmDetail(a) + (a.active ? "" : " (over)") + (a.acknowledged_by ? ` · seen by ${a.acknowledged_by}` : "") + ` · ${ago(a.raised_at)}`;
}

// Why a card needs a therapist, in words, and how urgently (0 first): halted with a present
// alarm, unacknowledged alarms, the prescription complete, running, free.
function need(s) {
  const open = s.alarms.filter((a) => !a.acknowledged_by);
  if (s.state === "halted") {
    const live = s.alarms.find((a) => a.active && a.priority === "high") || s.alarms.find((a) => a.active);
    return { rank: live ? 0 : 1, reason: live ? `Halted: ${alarmDetail(live)} · ${ago(live.raised_at)}` : "Halted: Resume when the patient is ready" };
  }
  if (open.length) return { rank: 1, reason: `${open.length === 1 ? "Alarm" : open.length + " alarms"}: ${alarmDetail(open[0])} · ${ago(open[0].raised_at)}` };
  if (s.hold && s.hold.reason === "complete") return { rank: 2, reason: "Prescription complete: end the session or add a set" };
  if (s.hold && s.hold.reason === "rest") return { rank: 3, reason: `Rest between sets: ${restLeft(s.hold.until)} left` };
  if (s.state === "idle") return { rank: 4, reason: "" };
  return { rank: 3, reason: "" };
}
function restLeft(until) {
  const left = Math.max(0, Math.ceil(until - Date.now() / 1000));
  return `${Math.floor(left / 60)}:${String(left % 60).padStart(2, "0")}`;
}

function progressText(s) {
  if (!s.patient) return "idle: no session";
  const p = s.progress;
  if (!p) return `cycle ${s.cycle}`;
  if (s.hold && s.hold.reason === "complete") return `prescription complete: ${p.sets} of ${p.sets} sets`;
  if (s.hold && s.hold.reason === "rest") return `rest: ${restLeft(s.hold.until)} left · then set ${p.set} of ${p.sets}`;
  if (p.done) return `done: ${p.sets} of ${p.sets} sets`;
  return `set ${p.set} of ${p.sets} · repetition ${p.repetition} of ${p.repetitions}`;
}

// A small plot of M: the running cycle as its robot publishes it (live), over the last
// finished cycle (faded); the finished cycle alone between cycles.
function trace(svg, d) {
  const span = { x: [0, (d.samples - 1) * d.ts], y: [null, null], color: "none" };
  const hlines = [{ y: d.moment_alarm, color: "#a4161a", edge: true, label: `alarm ±${d.moment_alarm} Nm` }, { y: -d.moment_alarm, color: "#a4161a", edge: true }];
  if (!d.live && !(d.m && d.m.length)) { plot(svg, { title: "M: no cycle yet", xlabel: "t [s]", ylabel: "M [Nm]", series: [] }); return; }
  const series = [span];
  if (d.m && d.m.length) series.push({ x: d.m.map((_, k) => k * d.ts), y: d.m, color: COLORS.m, width: d.live ? 1 : 2, opacity: d.live ? 0.3 : 1 });
  let title = "M: no cycle yet";
  if (d.live) {
    series.push({ x: d.live.m.map((_, k) => k * d.ts), y: d.live.m, color: COLORS.m, width: 2 });
    title = `M, cycle ${d.live.cycle} (running)`;
  } else if (d.m && d.m.length) title = `M, cycle ${d.m_cycle}` + (d.m_aborted ? " (aborted)" : "");
  plot(svg, { title, xlabel: "t [s]", ylabel: "M [Nm]", series, hlines, yFloor: [-2, 2], band: MOMENT_BAND });
}

// The moment criterion (|M| < 1 Nm), drawn as a band on every plot of M.
const MOMENT_BAND = { lo: -1, hi: 1, color: "#2a9d8f", label: "criterion ±1 Nm" };

// One card per station: patient, session progress, the M trace of the running cycle, state
// and alarms in colour (a halt as visible as a high alarm), and the controls. A card is built
// once (`overviewCard`, which keeps references to its parts) and then updated in place
// (`updateCard`): a live update changes texts, classes and disabled states only, never an
// element a person may be pressing (a click counts only when press and release land on the
// same element, and the cards update dozens of times a second; issue #30).
function overviewCard(station) {
  const p = { station, controls: [], actions: [] };
  p.card = el("div", { id: "card-" + station, class: "card" });
  const head = p.card.appendChild(el("div", { class: "card-head" }));
  head.appendChild(el("a", { href: "/stations/" + encodeURIComponent(station), class: "station" }, station));
  p.state = head.appendChild(el("span", { class: "state badge" }));
  p.robot = head.appendChild(el("span", { class: "robot badge" }));
  // why the station needs a therapist, in words
  p.reason = p.card.appendChild(el("p", { class: "reason", role: "status" }));
  // Halt first, in view at the top of the card; then what a therapist does next
  if (me && me.role !== "viewer") {
    for (const spec of CARD_CONTROLS) {
      const b = p.card.appendChild(el("button", { type: "button", class: spec.class, "data-station": station }, spec.label({ state: "" })));
      p.controls.push(cardControl(p, b, spec));
    }
    // what became of the last press, at once (role status: read out by screen readers)
    p.pressStatus = p.card.appendChild(el("p", { class: "press-status", role: "status", "aria-live": "assertive" }));
    const row = p.card.appendChild(el("div", { class: "card-actions" }));
    for (const a of CARD_ACTIONS) {
      const b = row.appendChild(el("button", { type: "button", class: "card-action " + a.class, hidden: "" }, a.label));
      b.addEventListener("click", () => a.run(p, b));
      p.actions.push({ spec: a, button: b });
    }
  }
  // the patient's link and the idle text: one shows, the other is hidden and empty
  p.patient = p.card.appendChild(el("div", { class: "patient" }));
  p.patientLink = p.patient.appendChild(el("a", { href: "/patients" }));
  p.idle = p.patient.appendChild(el("span", {}));
  p.progress = p.card.appendChild(el("div", { class: "progress" }));
  const figures = p.card.appendChild(el("div", { class: "figures" }));
  figures.appendChild(el("span", {}, "cycle "));
  p.cycle = figures.appendChild(el("span", { class: "cycle" }));
  figures.appendChild(el("span", {}, " · "));
  p.law = figures.appendChild(el("span", { class: "law" }));
  figures.appendChild(el("span", {}, " · max |M| "));
  p.maxM = figures.appendChild(el("span", { class: "max-m" }));
  figures.appendChild(el("span", {}, " Nm"));
  p.svg = p.card.appendChild(document.createElementNS(SVG, "svg"));
  p.svg.setAttribute("class", "plot trace");
  p.alarms = p.card.appendChild(el("ul", { class: "alarms" }));
  return p;
}

// What a therapist does next from a card (acts on click: none of these is an emergency).
// `shown(s)` says when the button is offered.
const CARD_ACTIONS = [
  { action: "resume", class: "resume", label: "Resume", shown: (s) => s.state === "halted" || s.state === "paused",
    run: (p) => cardCommand(p, { action: "resume" }, "Resumed") },
  { action: "acknowledge", class: "acknowledge", label: "Acknowledge alarms", shown: (s) => s.alarms.some((a) => !a.acknowledged_by),
    run: async (p) => {
      for (const a of p.data.status.alarms.filter((x) => !x.acknowledged_by)) await cardCommand(p, { action: "acknowledge", alarm: a.id }, "Acknowledged");
    } },
  { action: "go_on", class: "go-on", label: "Go on now", shown: (s) => !!(s.hold && s.hold.reason === "rest"),
    run: (p) => cardCommand(p, { action: "go_on" }, "The rest is over") },
  { action: "add_set", class: "add-set", label: "Add a set", shown: (s) => !!(s.hold && s.hold.reason === "complete"),
    run: (p) => cardCommand(p, { action: "add_set" }, "A set was added") },
  { action: "end", class: "end-session", label: "End session", shown: (s) => !!(s.hold && s.hold.reason === "complete"),
    run: async (p) => {
      if (!confirm(`End the session on station ${p.station}? The station becomes free.`)) return;
      try { await api("POST", `/api/stations/${encodeURIComponent(p.station)}/session/end`); say(p, "delivered", "Session ended"); }
      catch (e) { say(p, "refused", `End session refused: ${e.message}`); }
    } },
];
function say(p, kind, text) { setClass(p.pressStatus, "press-status " + kind); setText(p.pressStatus, text); }
async function cardCommand(p, body, done) {
  try {
    await api("POST", `/api/stations/${encodeURIComponent(p.station)}/control`, body);
    say(p, "delivered", done);
  } catch (e) { say(p, "refused", `${body.action} refused: ${e.message}`); }
}

// Writes only what changed: the same text is not set again (no node churn under a pointer).
function setText(e, text) { if (e.textContent !== text) e.textContent = text; }
function setClass(e, cls) { if (e.getAttribute("class") !== cls) e.setAttribute("class", cls); }

function updateCard(p, d) {
  const s = d.status, last = s.last || {};
  p.data = d;
  p.need = need(s);
  setClass(p.card, "card " + alarmClass(s) + (s.state === "halted" ? " halted" : "") + (s.hold ? " hold-" + s.hold.reason : ""));
  setText(p.state, STATE_WORDS[s.state] || s.state); setClass(p.state, "state badge " + s.state);
  if (p.state.title !== s.state) p.state.title = s.state;
  const online = s.robot_online ? "online" : "offline";
  setText(p.robot, online); setClass(p.robot, "robot badge " + online);
  setText(p.reason, p.need.reason);
  p.patientLink.hidden = !s.patient;
  setText(p.patientLink, s.patient || "");
  const href = s.patient ? "/patients/" + encodeURIComponent(s.patient) : "/patients";
  if (p.patientLink.getAttribute("href") !== href) p.patientLink.setAttribute("href", href);
  setText(p.idle, s.patient ? "" : "– (idle)");
  setText(p.progress, progressText(s));
  setText(p.cycle, String(s.cycle));
  setText(p.law, LAW_WORDS[s.law] || String(s.law));
  if (p.law.title !== s.law) p.law.title = s.law;
  setText(p.maxM, fmt(last.max_abs_m, 2));
  trace(p.svg, d); // redrawn inside the same <svg> (nothing on it is pressable)
  // one item per alarm, present ones first; an alarm that is over reads as past
  const items = s.alarms.map((a) => ({ cls: `${a.priority} ${a.active ? "present" : "past"}${a.acknowledged_by ? " acknowledged" : ""}`, text: alarmText(a), title: `${a.code}: ${a.message}` }));
  if (!items.length) items.push({ cls: "none", text: "no alarms", title: "" });
  while (p.alarms.children.length > items.length) p.alarms.lastChild.remove();
  items.forEach((it, i) => {
    const li = p.alarms.children[i] || p.alarms.appendChild(el("li"));
    setClass(li, it.cls); setText(li, it.text); if (li.title !== it.title) li.title = it.title;
  });
  for (const c of p.controls) c.update(s);
  for (const a of p.actions) a.button.hidden = !a.spec.shown(s);
}

// The controls on a card. Each acts on the press (not on the release) and is delivered until
// the server answers, so only commands that may be sent again safely belong here: a repeat of
// an accepted one answers changed:false and is not audited.
const CARD_CONTROLS = [{
  action: "halt", class: "danger halt-button",
  label: (s) => (s.state === "halted" ? "Halted" : "Halt"),
  enabled: (s) => s.state !== "halted" && s.state !== "idle",
  // the station reports what the command asked for: nothing left to deliver
  reached: (s) => s.state === "halted",
  words: {
    sending: "Halting…", retrying: "Halt not delivered yet — retrying…", accepted: "Halt accepted: the station is halted",
    already: "Halt delivered: the station was halted already", reached: "Halted", refused: "Halt refused",
  },
}];

// Pause between attempts of an undelivered press, and how long one attempt may take.
const RETRY_MS = 1000, ATTEMPT_MS = 4000;

// `act()` on the press of `button`: the primary pointer going down (mouse, touch, pen), or
// Enter or Space on the focused button, without waiting for the release. The click that
// follows a pointer press (detail >= 1) or a key press is ignored: the press acted already. A
// click alone (detail 0 and no key press just before: assistive technology) is the press.
function onPress(button, act) {
  let keyAt = -Infinity;
  button.addEventListener("pointerdown", (e) => {
    if (e.button !== 0 || !e.isPrimary || button.disabled) return;
    act();
  });
  button.addEventListener("keydown", (e) => {
    if ((e.key !== "Enter" && e.key !== " ") || button.disabled) return;
    e.preventDefault(); // no click from this key, no scrolling on Space
    if (e.repeat) return; // a key held down is one press
    keyAt = performance.now();
    act();
  });
  button.addEventListener("click", (e) => {
    if (e.detail > 0 || performance.now() - keyAt < 1000 || button.disabled) return;
    act();
  });
}

// POSTs `body` as JSON with the login's CSRF token; the status and the JSON answer (null if
// none or not JSON). Throws only when no answer came (network error, or `ms` passed).
async function postControl(path, body, ms) {
  const abort = new AbortController(), timer = setTimeout(() => abort.abort(), ms);
  try {
    const r = await fetch(path, { method: "POST", headers: { "Content-Type": "application/json", "X-CSRF-Token": me.csrf }, body: JSON.stringify(body), credentials: "same-origin", signal: abort.signal });
    const text = await r.text();
    let data = null;
    try { data = text ? JSON.parse(text) : null; } catch (_) { /* e.g. a proxy's error page */ }
    return { status: r.status, data };
  } finally { clearTimeout(timer); }
}

// One control of card `p`: `button` acts on the press; the command goes out at once, one
// request at a time; a press not delivered (no answer, network error, 5xx, 408, 429) says so
// on the card and is sent again every RETRY_MS while the page is open, until the server
// answers or the station reports what was asked; a refusal (another 4xx) is shown, not retried.
function cardControl(p, button, spec) {
  const c = { sending: false, pending: false, retry: null, shown: null, seenReached: false };
  const path = `/api/stations/${encodeURIComponent(p.station)}/control`;
  const say = (kind, text) => {
    c.shown = kind;
    setClass(p.pressStatus, "press-status " + kind);
    setText(p.pressStatus, text);
  };
  const settle = () => { c.pending = false; clearTimeout(c.retry); c.retry = null; };
  const send = async () => {
    clearTimeout(c.retry); c.retry = null;
    if (c.sending) return; // its answer settles this press too
    c.sending = true;
    let failure;
    try {
      const r = await postControl(path, { action: spec.action }, ATTEMPT_MS);
      if (r.status < 400) {
        settle();
        say("delivered", r.data && r.data.changed === false ? spec.words.already : spec.words.accepted);
        return;
      }
      if (r.status >= 500 || r.status === 408 || r.status === 429) failure = `the server answered ${r.status}`;
      else {
        settle();
        const why = r.status === 401 ? "log in again" : (r.data && r.data.message) || `HTTP ${r.status}`;
        say("refused", `${spec.words.refused}: ${why}`);
        return;
      }
    } catch (e) {
      failure = e && e.name === "AbortError" ? "no answer" : "network error";
    } finally {
      c.sending = false;
    }
    if (!c.pending) return; // the station reported it meanwhile
    say("retrying", `${spec.words.retrying} (${failure})`);
    c.retry = setTimeout(send, RETRY_MS);
  };
  onPress(button, () => {
    if (!c.pending) { c.pending = true; c.seenReached = false; say("sending", spec.words.sending); }
    send(); // a press during a retry pause sends at once; one during a request waits for it
  });
  c.update = (s) => {
    setText(button, spec.label(s));
    button.disabled = !spec.enabled(s);
    if (spec.reached(s)) {
      c.seenReached = true;
      if (c.pending) { settle(); say("delivered", spec.words.reached); }
    } else if (c.seenReached && !c.pending && c.shown === "delivered") {
      say("", ""); // done with, and undone since (e.g. resumed): nothing to report any more
    }
  };
  return c;
}

async function overviewPage() {
  const cards = document.getElementById("cards");
  const shown = new Map(); // station -> its card's parts
  // the cards in order of need (ties by station id); a card is moved only when the order
  // changes, never while the pointer is over the cards or one of their buttons has the focus
  // (a press must land on the station it was aimed at): then once the pointer has left
  let holdOrder = false;
  const busy = () => holdOrder || (cards.contains(document.activeElement) && document.activeElement.tagName === "BUTTON");
  cards.addEventListener("pointerenter", () => { holdOrder = true; });
  cards.addEventListener("pointerleave", () => { holdOrder = false; order(); });
  cards.addEventListener("focusout", () => setTimeout(order, 0));
  const order = () => {
    if (busy()) return;
    const sorted = [...shown.values()].sort((a, b) => a.need.rank - b.need.rank || (a.station < b.station ? -1 : 1));
    sorted.forEach((p, i) => { if (cards.children[i] !== p.card) cards.insertBefore(p.card, cards.children[i] || null); });
  };
  const put = (d) => {
    const id = d.status.station;
    let p = shown.get(id);
    if (!p) { p = overviewCard(id); shown.set(id, p); cards.appendChild(p.card); }
    updateCard(p, d);
    order();
  };
  // the rest countdowns and the "ago" times tick without a new status
  setInterval(() => { for (const p of shown.values()) if (p.data) { setText(p.reason, need(p.data.status).reason); setText(p.progress, progressText(p.data.status)); } }, 1000);
  (await api("GET", "/api/overview")).forEach(put);
  const es = new EventSource("/api/overview/events");
  es.addEventListener("card", (e) => put(JSON.parse(e.data)));
}

// ---- station page ---------------------------------------------------------------------------

const COLORS = { latest: "#1f5fbf", ref: "#d1495b", limit: "#6a4c93", m: "#1f5fbf", theta: "#2a9d8f" };

function cyclePlot(svgId, title, ylabel, recent, key, ts, extra) {
  const n = recent.length;
  const series = recent.map((c, i) => ({
    x: c[key].map((_, k) => k * ts), y: c[key], color: COLORS.latest,
    opacity: i === n - 1 ? 1 : 0.12 + (0.45 * (i + 1)) / n, width: i === n - 1 ? 2 : 1,
    label: i === n - 1 ? `cycle ${c.cycle}${c.aborted ? ` (aborted after ${c[key].length} samples)` : ""}` : (i === 0 && n > 1 ? `cycles ${recent[0].cycle}–${recent[n - 2].cycle}` : undefined),
  }));
  plot(document.getElementById(svgId), { title, xlabel: "time [s]", ylabel, series: (extra.series || []).concat(series), hlines: extra.hlines || [], yFloor: extra.yFloor, band: extra.band });
}

// The station page's last status (its countdown ticks from it).
let lastStatus = null;

function renderStation(d) {
  const s = d.status, snap = d.snapshot, ts = snap.ts;
  lastStatus = s;
  const state = document.getElementById("state");
  state.textContent = STATE_WORDS[s.state] || s.state; state.className = "badge " + s.state; state.title = s.state;
  // next to Halt: the state in words and why, Resume only when it can act
  const barState = document.getElementById("bar-state");
  if (barState) { barState.textContent = need(s).reason || `State: ${STATE_WORDS[s.state] || s.state}`; barState.className = "bar-state " + s.state; }
  const resume = document.getElementById("btn-resume");
  if (resume) resume.disabled = !(s.state === "halted" || s.state === "paused");
  const halt = document.getElementById("btn-halt");
  if (halt) halt.disabled = s.state === "halted" || s.state === "idle";
  // only Resume ends a halt: Pause is refused then, and not offered
  const pause = document.getElementById("btn-pause");
  if (pause) pause.disabled = s.state === "halted" || s.state === "paused" || s.state === "idle";
  const reset = document.getElementById("btn-reset");
  if (reset) reset.disabled = s.state === "halted" || s.state === "idle";
  const goOn = document.getElementById("btn-go-on");
  if (goOn) goOn.hidden = !(s.hold && s.hold.reason === "rest");
  const addSet = document.getElementById("btn-add-set");
  if (addSet) addSet.hidden = !(s.hold && s.hold.reason === "complete");
  const robot = document.getElementById("robot");
  // the robot's id (often long: station@host) on hover, not in the badge
  robot.textContent = "robot " + (s.robot_online ? "online" : "offline"); robot.title = s.robot ? `robot ${s.robot}` : "no robot has announced itself"; robot.className = "badge " + (s.robot_online ? "online" : "offline");
  document.getElementById("summary").textContent =
    (s.patient ? `Patient ${s.patient} · session ${snap.session} · law ${s.law} · next cycle ${s.cycle}` : "Idle: no session; start one from a patient's page") +
    (s.patient && s.progress ? ` · ${progressText(s)}` : "") + (d.trajectory.halt ? " · next trajectory: HALT" : "");
  const alarms = document.getElementById("alarms"); alarms.replaceChildren();
  s.alarms.forEach((a) => {
    const li = el("li", { id: "alarm-" + a.id, class: `${a.priority} ${a.acknowledged_by ? "acknowledged" : "unacknowledged"} ${a.active ? "present" : "ended"}` });
    li.appendChild(el("span", { class: "priority " + a.priority }, a.priority.toUpperCase()));
    li.appendChild(el("span", {}, ` ${a.code} (cycle ${a.cycle}, ${new Date(a.raised_at * 1000).toLocaleTimeString()}): ${a.message} · `));
    li.appendChild(el("span", { class: "condition" }, a.active ? "condition present" : "condition ended"));
    if (a.acknowledged_by) li.appendChild(el("span", { class: "ack" }, ` · acknowledged by ${a.acknowledged_by}`));
    else if (me && me.role !== "viewer") li.appendChild(el("button", { type: "button", class: "ack-button", "data-alarm": String(a.id) }, "Acknowledge"));
    alarms.appendChild(li);
  });
  renderCalibration(s, d.trajectory);
  const recent = snap.recent, L = snap.limits;
  const tRef = snap.reference_theta.map((_, k) => k * ts);
  cyclePlot("plot-m", "Knee adduction moment M", "M [Nm]", recent, "m", ts, {
    hlines: [{ y: snap.moment_alarm, color: "#a4161a", edge: true, label: `alarm ±${snap.moment_alarm} Nm` }, { y: -snap.moment_alarm, color: "#a4161a", edge: true }],
    series: [{ x: tRef, y: snap.reference_m, color: COLORS.ref, dash: "4 3", label: "reference" }],
    yFloor: [-2, 2], band: MOMENT_BAND,
  });
  cyclePlot("plot-theta", "Knee angle Θ (Θ = −flexion: 20° flexion is −20°)", "Θ [deg]", recent, "theta", ts, {
    series: [{ x: tRef, y: snap.reference_theta, color: COLORS.ref, dash: "4 3", label: "reference" }],
  });
  const next = d.trajectory;
  const nextSeries = (key) => [{ x: next[key].map((_, k) => k * ts), y: next[key], color: "#f4a261", dash: "2 2", label: `next (cycle ${next.cycle})` }];
  cyclePlot("plot-alpha", "Plate tilt α", "α [deg]", recent, "alpha", ts, {
    hlines: [{ y: L.alpha[0], color: COLORS.limit, label: `limits [${L.alpha[0]}, ${L.alpha[1]}] deg` }, { y: L.alpha[1], color: COLORS.limit }],
    series: nextSeries("alpha"),
  });
  cyclePlot("plot-y", "Plate position y", "y [m]", recent, "y", ts, {
    hlines: [{ y: L.y[0], color: COLORS.limit, label: `limits [${L.y[0]}, ${L.y[1]}] m` }, { y: L.y[1], color: COLORS.limit }],
    series: nextSeries("y"),
  });
  const cyc = snap.metrics.map((mm) => mm.cycle);
  plot(document.getElementById("plot-rmse-m"), { title: "Convergence: RMSE of M per cycle", xlabel: "cycle", ylabel: "RMSE M [Nm]", yZero: true, integerX: true,
    series: [{ x: cyc, y: snap.metrics.map((mm) => mm.rmse_m), color: COLORS.m, width: 2, label: "RMSE M" }] });
  plot(document.getElementById("plot-rmse-theta"), { title: "Convergence: RMSE of Θ per cycle", xlabel: "cycle", ylabel: "RMSE Θ [deg]", yZero: true, integerX: true,
    series: [{ x: cyc, y: snap.metrics.map((mm) => mm.rmse_theta), color: COLORS.theta, width: 2, label: "RMSE Θ" }] });

  const D = snap.device;
  const lim = document.getElementById("limits");
  lim.replaceChildren();
  const hdr = el("tr"); ["", "in force", "device hard limit"].forEach((h) => hdr.appendChild(el("th", {}, h))); lim.appendChild(hdr);
  [["alpha [deg]", `[${L.alpha[0]}, ${L.alpha[1]}]`, `[${D.alpha[0]}, ${D.alpha[1]}]`, "lim-alpha"],
   ["y [m]", `[${L.y[0]}, ${L.y[1]}]`, `[${D.y[0]}, ${D.y[1]}]`, "lim-y"],
   ["alpha rate [deg/sample]", String(L.alpha_rate), String(D.alpha_rate), "lim-alpha-rate"],
   ["y rate [m/sample]", String(L.y_rate), String(D.y_rate), "lim-y-rate"],
   ["moment alarm [Nm]", String(snap.moment_alarm), "150", "lim-moment"]].forEach(([a, b, c, id]) => {
    const tr = el("tr", { id }); tr.appendChild(el("td", {}, a)); tr.appendChild(el("td", { class: "value" }, b)); tr.appendChild(el("td", {}, c)); lim.appendChild(tr);
  });
  const last = s.last;
  const diag = document.getElementById("diagnostics"); diag.replaceChildren();
  [["last cycle", last ? String(last.cycle) : "–"], ["step status", last ? last.status : "–"],
   ["lambda", last ? fmt(last.lambda, 4) : "–"], ["solve time [ms]", last ? fmt(last.solve_seconds * 1000, 2) : "–"],
   ["max |M| [Nm]", last ? fmt(last.max_abs_m, 3) : "–"], ["RMS alpha change [deg]", last ? fmt(last.rms_alpha_change, 4) : "–"],
   ["last cycle aborted", last && last.samples_run ? `yes, after ${last.samples_run} samples` : "no"],
   ["aborted cycles this session", String(s.aborted_cycles || 0)]].forEach(([a, b]) => {
    const tr = el("tr"); tr.appendChild(el("th", {}, a)); tr.appendChild(el("td", {}, b)); diag.appendChild(tr);
  });
  const form = document.getElementById("limits-form");
  if (form && !form.dataset.filled) {
    form.dataset.filled = "1";
    document.getElementById("alpha-min").value = L.alpha[0]; document.getElementById("alpha-max").value = L.alpha[1];
    document.getElementById("y-min").value = L.y[0]; document.getElementById("y-max").value = L.y[1];
    document.getElementById("alpha-rate").value = L.alpha_rate; document.getElementById("y-rate").value = L.y_rate;
    document.getElementById("moment-alarm").value = snap.moment_alarm;
    document.getElementById("law").value = s.law;
  }
  const dev = document.getElementById("device-limits");
  if (dev) dev.textContent = `Device: alpha [${D.alpha[0]}, ${D.alpha[1]}] deg, y [${D.y[0]}, ${D.y[1]}] m, rates ${D.alpha_rate} deg / ${D.y_rate} m per sample; moment alarm [5, 150] Nm.`;
}

// A calibration fit in words: the moment per degree of tilt at 1000 N of plate force, the
// alignment moment at the ends of the range of motion (per 1000 N) and the fit's quality.
function fitText(f) {
  const m0 = (deg) => (f.baseline[0] + f.baseline[1] * Math.cos(deg * Math.PI / 180)) * 1000;
  return `gain ${fmt(f.gain_per_newton * 1000, 2)} Nm/deg at 1000 N · alignment moment ${fmt(m0(20), 2)} Nm at 20° and ` +
    `${fmt(m0(70), 2)} Nm at 70° flexion (per 1000 N) · fit R² ${fmt(f.r_squared, 3)}, RMS residual ${fmt(f.rms_residual, 3)} Nm · light push ${fmt(f.force, 0)} N`;
}

// The station page's calibration step: what to tell the patient while a calibration cycle
// is pending, the session's fit once made. Its buttons are built once with the page.
function renderCalibration(s, next) {
  const box = document.getElementById("calibration"); if (!box) return;
  const active = s.state !== "idle";
  box.hidden = !active;
  const title = document.getElementById("calibration-title"), text = document.getElementById("calibration-text");
  const again = document.getElementById("btn-calibrate"), skip = document.getElementById("btn-skip-calibration");
  box.classList.toggle("pending", s.calibrating);
  if (s.calibrating) {
    title.textContent = `Calibration cycle ${next.cycle}: ask for a light push`;
    text.textContent = "Ask the patient to push lightly and steadily (about a third of a training push, 300 N) and to keep the foot where it is. " +
      "The plate tilts by at most 0.5°. The first loaded cycle starts from what this cycle measures." +
      (s.calibration ? ` The last fit: ${fitText(s.calibration)}.` : "");
  } else if (s.calibration) {
    title.textContent = "Calibration";
    text.textContent = `This session's fit: ${fitText(s.calibration)}.`;
  } else {
    title.textContent = "Calibration";
    text.textContent = "No calibration this session: learning uses the nominal model.";
  }
  if (again) { again.hidden = !active || s.calibrating; again.textContent = s.calibration ? "Calibrate again" : "Calibrate"; }
  if (skip) skip.hidden = !s.calibrating;
}

// An audit entry's old and new values as "field: old -> new" (JSON objects compared leaf by
// leaf; plain text as it is).
function flatten(v, prefix, out) {
  if (v && typeof v === "object" && !Array.isArray(v)) {
    for (const [k, x] of Object.entries(v)) flatten(x, prefix ? `${prefix}.${k}` : k, out);
  } else out[prefix] = v;
  return out;
}
function show(v) {
  if (Array.isArray(v)) return "[" + v.map(show).join(", ") + "]";
  return v === null || v === undefined ? "–" : String(v);
}
function auditChange(oldText, newText, action) {
  if (action === "refused") return `tried ${oldText} — ${newText}`;
  let o, n;
  try { o = JSON.parse(oldText); n = JSON.parse(newText); } catch (e) { return `${oldText} -> ${newText}`; }
  if (!o || !n || typeof o !== "object" || typeof n !== "object" || Array.isArray(o) || Array.isArray(n)) return `${show(o)} -> ${show(n)}`;
  const fo = flatten(o, "", {}), fn = flatten(n, "", {});
  const keys = [...new Set(Object.keys(fo).concat(Object.keys(fn)))];
  const changed = keys.filter((k) => JSON.stringify(fo[k]) !== JSON.stringify(fn[k]));
  return changed.length ? changed.map((k) => `${k}: ${show(fo[k])} -> ${show(fn[k])}`).join("; ") : "no change";
}

// An audit entry as a sentence a clinic reads ("Halted by tom", "Refused: ..."); the field
// changes of a limits override in plain names.
const FIELD_WORDS = { "limits.alpha": "tilt limits [deg]", "limits.y": "plate position limits [m]", "limits.alpha_rate": "tilt rate [deg/sample]",
  "limits.y_rate": "plate rate [m/sample]", moment_alarm: "moment alarm [Nm]" };
function auditSentence(a) {
  const by = a.user === "system" ? "by the system" : `by ${a.user}`;
  const changed = () => auditChange(a.old, a.new, a.action).split("; ").map((c) => {
    const [field, rest] = c.split(": ");
    return rest === undefined ? c : `${FIELD_WORDS[field] || field} ${rest.replace(" -> ", " → ")}`;
  }).join("; ");
  switch (a.action) {
    case "halt": return `Halted ${by}` + (a.user === "system" ? `: ${a.new.replace(/^halted at cycle \d+: /, "")}` : "");
    case "resume": return `Resumed ${by}`;
    case "pause": return `Paused ${by}`;
    case "reset": return `Learning reset ${by}: a new session from cycle 1 (${a.old} discarded from the learning)`;
    case "law": return `Law switched ${by}: ${LAW_WORDS[a.old] || a.old} → ${LAW_WORDS[a.new] || a.new}`;
    case "limits": return `Limits changed ${by}: ${changed()}`;
    case "acknowledge": return `Alarm acknowledged ${by}: ${a.old}`;
    case "release": return `Robot released ${by}: ${a.old} → ${a.new}`;
    case "robot": return `Robot set ${by}: ${a.old} → ${a.new}`;
    case "refused": return `Refused (${a.user} tried ${a.old}): ${a.new.replace(/^[a-z_]+: /, "")}`;
    case "session_start": return `Session started ${by}: ${a.new.replace(/, prescription .*$/, "")}`;
    case "session_end": return `Session ended ${by}: ${a.old}`;
    case "calibrate": return `Calibration asked for ${by}: ${a.new}`;
    case "skip_calibration": return `Calibration skipped ${by}: ${a.new}`;
    case "go_on": return `Rest ended early ${by} (${a.old})`;
    case "add_set": return `Set added ${by}: ${a.old} → ${a.new}`;
    case "prescription": return `Prescription ${by}: ${a.new}`;
    default: return `${a.action} ${by}: ${auditChange(a.old, a.new, a.action)}`;
  }
}

// A chain's state in words: intact with its entries and head, or where it broke.
function chainWords(c) {
  if (!c.broken) return `Record intact: ${c.entries} entries, each hashed with the one before (head ${c.head_seq}, ${c.head.slice(0, 12)}…).`;
  const b = c.broken;
  const what = { altered: "was altered", deleted: "follows a deleted entry", inserted: "was inserted or moved" }[b.kind] || b.kind;
  return `Record BROKEN: ${b.entry} ${what} (link ${b.seq ?? "none"}). Tell the clinic's IT and keep this database as evidence.`;
}

async function refreshChain(id) {
  const p = document.getElementById("chain-state");
  if (!p) return;
  try {
    const c = await api("GET", `/api/stations/${encodeURIComponent(id)}/chain`);
    p.textContent = chainWords(c);
    p.classList.toggle("broken", !!c.broken);
  } catch (e) { p.textContent = `Record not checked: ${e.message}`; }
}

async function refreshAudit(id) {
  const rows = await api("GET", `/api/stations/${encodeURIComponent(id)}/audit`);
  const body = document.querySelector("#audit tbody"); body.replaceChildren();
  rows.slice().reverse().forEach((a) => {
    const tr = el("tr");
    [new Date(a.at * 1000).toLocaleString(), a.user, auditSentence(a), a.action].forEach((c, i) => tr.appendChild(el("td", i === 3 ? { class: "technical" } : {}, c)));
    body.appendChild(tr);
  });
}

async function stationPage() {
  const id = document.body.dataset.station;
  const msg = document.getElementById("control-message");
  const say = (text, ok) => { if (msg) { msg.textContent = text; msg.className = ok ? "ok" : "error"; } };
  const send = async (command) => {
    try {
      const r = await api("POST", `/api/stations/${encodeURIComponent(id)}/control`, command);
      say(r.changed ? `${command.action}: done` : `${command.action}: nothing to change`, true);
      await refreshAudit(id);
    } catch (e) {
      say(`${command.action} refused: ${e.message} (the form shows what is in force)`, false);
      // show what is in force again, and the refused attempt in the trail
      const form = document.getElementById("limits-form");
      if (form) delete form.dataset.filled;
      try { renderStation(await api("GET", `/api/stations/${encodeURIComponent(id)}`)); await refreshAudit(id); } catch (_) { /* the message says enough */ }
    }
  };
  document.querySelectorAll("#controls button[data-action], #halt-bar button[data-action], #calibration button[data-action]").forEach((b) => b.addEventListener("click", () => {
    const a = b.dataset.action;
    if (a === "reset" && !confirm(`Reset learning of station ${id}? A new session starts at cycle 1.`)) return;
    send({ action: a });
  }));
  document.getElementById("alarms").addEventListener("click", (e) => {
    const id = e.target.dataset && e.target.dataset.alarm;
    if (id) send({ action: "acknowledge", alarm: Number(id) });
  });
  const endButton = document.getElementById("btn-end-session");
  if (endButton) endButton.addEventListener("click", async () => {
    if (!confirm(`End the session on station ${id}? The station becomes idle.`)) return;
    try {
      const r = await api("POST", `/api/stations/${encodeURIComponent(id)}/session/end`);
      say(r.changed ? "session ended: the station is idle" : "the station was idle already", true);
      renderStation(await api("GET", `/api/stations/${encodeURIComponent(id)}`)); await refreshAudit(id);
    } catch (e) { say(`end session refused: ${e.message}`, false); }
  });
  const lawForm = document.getElementById("law-form");
  if (lawForm) lawForm.addEventListener("submit", (e) => { e.preventDefault(); send({ action: "law", law: document.getElementById("law").value }); });
  const robotForm = document.getElementById("robot-form");
  if (robotForm) robotForm.addEventListener("submit", (e) => {
    e.preventDefault();
    const v = document.getElementById("expected-robot").value.trim();
    send({ action: "robot", robot: v === "" ? null : v });
  });
  const limForm = document.getElementById("limits-form");
  if (limForm) limForm.addEventListener("submit", (e) => {
    e.preventDefault();
    const v = (i) => Number(document.getElementById(i).value);
    send({ action: "limits", alpha: [v("alpha-min"), v("alpha-max")], y: [v("y-min"), v("y-max")],
      alpha_rate: v("alpha-rate"), y_rate: v("y-rate"), moment_alarm: v("moment-alarm") });
  });
  renderStation(await api("GET", `/api/stations/${encodeURIComponent(id)}`));
  await refreshAudit(id);
  // the record's chain once per page load: verifying reads the station's whole history
  refreshChain(id);
  const es = new EventSource(`/api/stations/${encodeURIComponent(id)}/events`);
  es.addEventListener("station", (e) => renderStation(JSON.parse(e.data)));
  // the rest's countdown beside Halt ticks between updates
  setInterval(() => {
    const bar = document.getElementById("bar-state");
    if (bar && lastStatus && lastStatus.hold) bar.textContent = need(lastStatus).reason;
  }, 1000);
  window.addEventListener("resize", async () => renderStation(await api("GET", `/api/stations/${encodeURIComponent(id)}`)));
  // the technical plots are drawn at their size once shown
  const details = document.getElementById("details");
  if (details) details.addEventListener("toggle", async () => renderStation(await api("GET", `/api/stations/${encodeURIComponent(id)}`)));
}

// ---- patients -------------------------------------------------------------------------------

async function patientsPage() {
  const msg = document.getElementById("patient-message");
  const load = async () => {
    const body = document.querySelector("#patients tbody"); body.replaceChildren();
    for (const p of await api("GET", "/api/patients")) {
      const r = p.prescription, tr = el("tr", { id: "patient-" + p.pseudonym });
      const td = el("td"); td.appendChild(el("a", { href: "/patients/" + encodeURIComponent(p.pseudonym) }, p.pseudonym)); tr.appendChild(td);
      [`${r.flexion_deg[0]}–${r.flexion_deg[1]}`, String(r.duration_s), `${r.sets} x ${r.repetitions}`, r.law].forEach((c) => tr.appendChild(el("td", {}, c)));
      body.appendChild(tr);
    }
  };
  const form = document.getElementById("patient-form");
  if (form) form.addEventListener("submit", async (e) => {
    e.preventDefault();
    const pseudonym = document.getElementById("new-pseudonym").value;
    try { await api("POST", "/api/patients", { pseudonym }); msg.textContent = `registered ${pseudonym}`; msg.className = "ok"; load(); }
    catch (err) { msg.textContent = `refused: ${err.message}`; msg.className = "error"; }
  });
  load();
}

const RX_FIELDS = [["rx-least", (r) => r.flexion_deg[0]], ["rx-most", (r) => r.flexion_deg[1]], ["rx-duration", (r) => r.duration_s],
  ["rx-sets", (r) => r.sets], ["rx-reps", (r) => r.repetitions], ["rx-rest", (r) => r.rest_s], ["rx-moment", (r) => r.moment_alarm]];

function renderPatient(p) {
  // a patient without sessions calibrates first unless the therapist unticks it
  const cal = document.getElementById("start-calibrate");
  if (cal && !cal.dataset.set) { cal.dataset.set = "1"; cal.checked = p.sessions.length === 0; }
  // the form shows the saved prescription, but a field the therapist changed (its value is
  // not the one last shown) keeps what was typed
  const show = (input, v) => {
    if (input.dataset.shown === undefined || input.value === input.dataset.shown) input.value = v;
    input.dataset.shown = String(v);
  };
  RX_FIELDS.forEach(([id, get]) => show(document.getElementById(id), get(p.prescription)));
  show(document.getElementById("rx-law"), p.prescription.law);
  const body = document.querySelector("#sessions tbody"); body.replaceChildren();
  p.sessions.forEach((x) => {
    const tr = el("tr", { id: "session-" + x.id });
    const st = el("td"); st.appendChild(el("a", { href: "/stations/" + encodeURIComponent(x.station) }, x.station));
    // the patient's own session number (the database's id on hover)
    tr.appendChild(el("td", { title: `session id ${x.id}` }, String(p.sessions.indexOf(x) + 1))); tr.appendChild(st);
    [new Date(x.started_at * 1000).toLocaleString(), x.active ? "running" : (x.ended_at ? new Date(x.ended_at * 1000).toLocaleString() : "–"),
      String(x.cycles), String(x.aborted_cycles), fmt(x.first_max_abs_m_nm, 2), fmt(x.last_max_abs_m_nm, 2),
      x.cycle_meeting_criterion === null ? "–" : String(x.cycle_meeting_criterion), x.carried_from === null ? (x.calibration_cycles ? "calibration" : "nominal model") : `session ${1 + p.sessions.findIndex((y) => y.id === x.carried_from) || x.carried_from}`,
      !x.calibration ? "–" : x.calibration.fit ? `${fmt(x.calibration.fit.gain_per_newton * 1000, 2)} Nm/deg at 1000 N, R² ${fmt(x.calibration.fit.r_squared, 3)}` : `refused: ${x.calibration.refused}`]
      .forEach((c) => tr.appendChild(el("td", {}, c)));
    body.appendChild(tr);
  });
  // progress across sessions: every cycle's max |M|, the sessions one after the other
  const series = []; let offset = 0;
  p.sessions.forEach((x, i) => {
    const xs = x.max_abs_m_nm.map((_, k) => offset + k + 1);
    series.push({ x: xs, y: x.max_abs_m_nm, color: i % 2 ? COLORS.theta : COLORS.m, width: 2, label: `session ${i + 1}` + (x.carried_from === null ? "" : " (warm start)") });
    offset += x.max_abs_m_nm.length;
  });
  plot(document.getElementById("plot-progress"), { title: "max |M| per cycle across sessions", xlabel: "cycle (all sessions)", ylabel: "max |M| [Nm]", series, yZero: true, hlines: [{ y: 1, color: COLORS.ref, label: "criterion 1 Nm" }] });
  const n = p.sessions.map((_, i) => i + 1);
  plot(document.getElementById("plot-sessions"), { title: "per session", xlabel: "session", integerX: true, yZero: true, ylabel: "max |M| [Nm] / cycles", series: [
    { x: n, y: p.sessions.map((x) => x.first_max_abs_m_nm), color: COLORS.m, width: 2, label: "first-cycle max |M|" },
    { x: n, y: p.sessions.map((x) => x.last_max_abs_m_nm), color: COLORS.theta, width: 2, label: "last-cycle max |M|" },
    { x: n, y: p.sessions.map((x) => x.cycle_meeting_criterion), color: COLORS.limit, dash: "6 4", label: "cycles to < 1 Nm" },
    { x: n, y: p.sessions.map((x) => x.aborted_cycles), color: COLORS.ref, dash: "2 3", label: "aborted cycles" }] });
}

async function patientPage() {
  const pseudonym = document.body.dataset.patient, msg = document.getElementById("patient-message");
  const say = (text, ok) => { msg.textContent = text; msg.className = ok ? "ok" : "error"; };
  const path = `/api/patients/${encodeURIComponent(pseudonym)}`;
  const load = async () => renderPatient(await api("GET", path));
  const stations = async () => {
    const sel = document.getElementById("start-station"); if (!sel) return;
    // fetch first, then swap the options at once, keeping the therapist's choice
    const idle = (await api("GET", "/api/stations")).filter((s) => s.state === "idle");
    const chosen = sel.value;
    sel.replaceChildren(...idle.map((s) => el("option", { value: s.station }, s.station)));
    if (idle.some((s) => s.station === chosen)) sel.value = chosen;
  };
  // the prescription form: an emptied field or a count that is not a whole number is named
  // here and nothing is sent; a refusal keeps what was typed
  const RX_LABELS = { "rx-least": "flexion from", "rx-most": "flexion to", "rx-duration": "cycle duration", "rx-sets": "sets",
    "rx-reps": "repetitions", "rx-rest": "rest between sets", "rx-moment": "moment alarm" };
  document.getElementById("rx-form").addEventListener("submit", async (e) => {
    e.preventDefault();
    document.querySelectorAll("#rx-form input").forEach((i) => i.classList.remove("invalid"));
    const problems = [];
    const v = (id, whole) => {
      const input = document.getElementById(id), text = input.value.trim(), n = Number(text);
      if (text === "") problems.push([input, `${RX_LABELS[id]}: enter a value`]);
      else if (!Number.isFinite(n)) problems.push([input, `${RX_LABELS[id]}: ${text} is not a number`]);
      else if (whole && !(Number.isInteger(n) && n >= 1)) problems.push([input, `${RX_LABELS[id]}: a whole number from 1, not ${text}`]);
      return n;
    };
    const body = { flexion_deg: [v("rx-least"), v("rx-most")], duration_s: v("rx-duration"), sets: v("rx-sets", true),
      repetitions: v("rx-reps", true), rest_s: v("rx-rest"), moment_alarm: v("rx-moment"), law: document.getElementById("rx-law").value };
    if (problems.length) {
      problems.forEach(([input]) => input.classList.add("invalid"));
      problems[0][0].focus();
      say(`not saved: ${problems.map((p) => p[1]).join("; ")}`, false);
      return;
    }
    try {
      await api("PUT", `${path}/prescription`, body);
      // what was saved is what the form shows now
      document.querySelectorAll("#rx-form input, #rx-form select").forEach((i) => { i.dataset.shown = i.value; });
      say("prescription saved: it applies from the next session", true); load();
    } catch (err) { say(`not saved: ${err.message} (the form keeps what you typed)`, false); }
  });
  const start = document.getElementById("start-form");
  if (start) start.addEventListener("submit", async (e) => {
    e.preventDefault(); e.stopPropagation();
    const station = document.getElementById("start-station").value;
    try {
      const calibrate = document.getElementById("start-calibrate").checked;
      const r = await api("POST", `/api/stations/${encodeURIComponent(station)}/session`, { patient: pseudonym, calibrate });
      say(`session started on ${station}` + (r.warm_start.calibration ? " with a calibration cycle: ask the patient for a light push"
        : r.warm_start.from === null ? " from the nominal model" : ` from what session ${r.warm_start.from} learned`), true);
      load(); stations();
    } catch (err) { say(`start refused: ${err.message}`, false); }
  });
  await load(); await stations();
  // live: a session's cycles arrive through the stations' status stream
  const es = new EventSource("/api/events");
  let pending = null;
  es.addEventListener("status", (e) => {
    const st = JSON.parse(e.data);
    if (st.patient !== pseudonym && st.state !== "idle") return;
    clearTimeout(pending); pending = setTimeout(() => { load(); stations(); }, 200);
  });
}

// A pseudonym with no registration: register it with the default prescription, then show it.
function unregisteredPage() {
  const b = document.getElementById("btn-register"), msg = document.getElementById("patient-message");
  if (!b) return;
  b.addEventListener("click", async () => {
    b.disabled = true; // one registration per press
    try { await api("POST", "/api/patients", { pseudonym: b.dataset.patient }); location.reload(); }
    catch (err) { msg.textContent = `refused: ${err.message}`; msg.className = "error"; b.disabled = false; }
  });
}

// ---- admin ----------------------------------------------------------------------------------

async function adminPage() {
  const msg = document.getElementById("user-message");
  const load = async () => {
    const body = document.querySelector("#users tbody"); body.replaceChildren();
    for (const u of await api("GET", "/api/users")) {
      const tr = el("tr"); tr.appendChild(el("td", {}, u.name)); tr.appendChild(el("td", {}, u.role));
      const td = el("td"), b = el("button", { type: "button" }, "Delete");
      b.addEventListener("click", async () => { try { await api("DELETE", "/api/users/" + encodeURIComponent(u.name)); msg.textContent = `deleted ${u.name}`; load(); } catch (e) { msg.textContent = e.message; } });
      td.appendChild(b); tr.appendChild(td); body.appendChild(tr);
    }
    const chains = document.querySelector("#chains tbody"); chains.replaceChildren();
    for (const c of await api("GET", "/api/chains")) {
      const tr = el("tr", c.broken ? { class: "broken" } : {});
      [c.chain === "" ? "accounts and patients" : `station ${c.chain}`, String(c.entries), c.broken ? chainWords(c) : "intact", `${c.head_seq} ${c.head.slice(0, 12)}…`].forEach((t) => tr.appendChild(el("td", {}, t)));
      chains.appendChild(tr);
    }
    const audit = document.querySelector("#all-audit tbody"); audit.replaceChildren();
    (await api("GET", "/api/audit")).slice().reverse().forEach((a) => {
      const tr = el("tr");
      [new Date(a.at * 1000).toLocaleString(), a.user, a.station, a.action, auditChange(a.old, a.new, a.action)].forEach((c) => tr.appendChild(el("td", {}, c)));
      audit.appendChild(tr);
    });
  };
  document.getElementById("user-form").addEventListener("submit", async (e) => {
    e.preventDefault();
    try {
      await api("POST", "/api/users", { name: document.getElementById("new-name").value, role: document.getElementById("new-role").value, password: document.getElementById("new-password").value });
      msg.textContent = "saved"; document.getElementById("new-password").value = ""; load();
    } catch (err) { msg.textContent = err.message; }
  });
  load();
}

// ---- start ----------------------------------------------------------------------------------

(async () => {
  const pageName = document.body.dataset.page;
  if (pageName === "login") return;
  me = await api("GET", "/api/me");
  const out = document.getElementById("logout");
  if (out) out.addEventListener("click", async () => { await api("POST", "/api/logout"); location.href = "/login"; });
  if (pageName === "overview") overviewPage();
  if (pageName === "station") stationPage();
  if (pageName === "admin") adminPage();
  if (pageName === "patients") patientsPage();
  if (pageName === "patient") patientPage();
  if (pageName === "unregistered") unregisteredPage();
})();
