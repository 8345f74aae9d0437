// auvfleet view: one reducer of journal entries (world/journal.py) for live and replay.
// The server sends {mode, status, from, entries}; entries are applied once, in order.
"use strict";
const SVGNS = "http://www.w3.org/2000/svg";
const S = {
  n: 0, header: null, ids: [], agents: {}, conn: [], est: [], lead: [], actions: [], actionTimes: [],
  totals: [], events: [], tMax: 0, end: null, mode: "live", status: "connecting", eps: 0, range: Infinity,
  tEps: 0, tEnd: 0, leader0: null, target: null, origin: null,
};
// live: when the journal's time last grew (wall ms) and the pace (virtual s per wall s), to move time between rounds
const liveClock = { arrived: 0, pace: 0 };
const view = { T: 0, playing: false, follow: true, speed: 5, dirty: true, lastFrame: 0,
  stats: { renders: 0, messages: 0, renderMs: 0, maxRenderMs: 0, entries: 0 } };

// ------------------------------------------------------------------ reducer
function agent(id) {
  let a = S.agents[id];
  if (!a) {
    a = S.agents[id] = { id, samples: [], stops: [], status: [], restarts: 0 };
    S.ids.push(id);
    S.ids.sort((p, q) => p - q);
  }
  return a;
}
function addSample(a, t, x) {  // the vehicle's true position x at true time t (kept sorted by t)
  const s = a.samples;
  let i = s.length;
  while (i > 0 && s[i - 1][0] > t) i--;
  if (i > 0 && s[i - 1][0] === t) { s[i - 1] = [t, x[0], x[1]]; return; }
  s.splice(i, 0, [t, x[0], x[1]]);
}
function seen(t) {
  if (t <= S.tMax) return;
  const now = performance.now(), dw = (now - liveClock.arrived) / 1000;
  if (liveClock.arrived && dw > 0.05 && dw < 30) {  // (a catch-up's burst says nothing of the pace)
    const p = (t - S.tMax) / dw;
    liveClock.pace = liveClock.pace ? 0.7 * liveClock.pace + 0.3 * p : p;
  }
  liveClock.arrived = now;
  S.tMax = t;
}
function liveTime(now) {  // the fleet's time now: the journal's, moved on at its pace for at most one dive
  if (S.mode !== "live" || S.end || !liveClock.arrived) return S.tMax;
  return S.tMax + Math.min(Math.max(0, (now - liveClock.arrived) / 1000) * liveClock.pace, S.tEps || 0);
}
function apply(e) {
  switch (e.kind) {
    case "header": {
      S.header = e;
      const m = e.scenario.mission;
      S.eps = m.epsilon; S.tEnd = m.t_target; S.tEps = e.schedule.t_eps;
      S.range = (e.scenario.radio && e.scenario.radio.range) || Infinity;
      S.target = m.target || null;
      const fr = e.scenario.frame, o = fr && fr.origin;  // a geo-referenced scenario: [frame] origin = {lat, lon}
      S.origin = o ? (Array.isArray(o) ? { lat: +o[0], lon: +o[1] } : { lat: +o.lat, lon: +o.lon }) : null;
      for (const spec of e.scenario.agents) {
        agent(spec.id).spec = spec;
        if (spec.role === "leader" && S.leader0 === null) S.leader0 = spec.id;
      }
      if (S.leader0 === null && S.ids.length) S.leader0 = S.ids[0];
      break;
    }
    case "stop": {
      const a = agent(e.agent), st = Object.assign({}, e.stop);
      a.stops.push(st); addSample(a, st.t, st.x); seen(st.t);
      if (st.lost) S.events.push({ t: st.t, text: `a${e.agent} lost (k=${st.k})` });
      if (st.rejoined || st.resync) S.events.push({ t: st.t, text: `a${e.agent} ${st.resync ? "resynced" : "rejoined"} (k=${st.k})` });
      break;
    }
    case "depart": {  // surfaced until now: the dive starts from its stop's position
      const a = agent(e.agent), st = a.stops[a.stops.length - 1];
      if (st) { st.t_depart = e.t; addSample(a, e.t, st.x); }
      seen(e.t);
      break;
    }
    case "connectivity": {
      const snap = e.snapshot;
      S.conn.push(snap); seen(snap.t);
      for (const id in snap.positions) addSample(agent(+id), snap.t, snap.positions[id]);
      break;
    }
    case "vehicle": {
      const a = agent(e.agent);
      if ("status" in e) { a.status.push({ t: e.t, status: e.status }); }
      if ("restarts" in e) a.restarts = e.restarts;
      const said = Object.keys(e).filter(k => !["kind", "t", "agent", "pid"].includes(k))
        .map(k => k === "fault" && e.fault ? `fault ${e.fault.kind}` : `${k} ${JSON.stringify(e[k])}`);
      if (said.length) S.events.push({ t: e.t, text: `a${e.agent}: ${said.join(", ")}` });
      seen(e.t);
      break;
    }
    case "leadership": {
      const c = e.change;
      S.lead.push(c); seen(c.t);
      S.events.push({ t: c.t, text: c.leader === null ? `k=${c.k} a${c.agent}: leader dead` :
        c.leader === c.agent ? `k=${c.k} a${c.agent} took over as leader` : `k=${c.k} a${c.agent} follows a${c.leader}` });
      break;
    }
    case "estimate": S.est.push(e.estimate); seen(e.estimate.t); break;
    case "actions":
      if (S.actionTimes.length === 0 || S.actionTimes[S.actionTimes.length - 1] !== e.t) S.actionTimes.push(e.t);
      S.actions.push(e); seen(e.t);
      break;
    case "totals": S.totals.push(e); seen(e.t); break;
    case "end": S.end = e; S.totals.push(e); seen(e.t);
      S.events.push({ t: e.t, text: e.aborted ? `aborted: ${e.aborted}` : "mission complete" });
      break;
    default: break;  // (rejections and later kinds: not drawn)
  }
}
function applyMessage(msg) {
  view.stats.messages++;
  S.mode = msg.mode; S.status = msg.status;
  msg.entries.forEach((e, i) => { if (msg.from + i === S.n) { apply(e); S.n++; } });
  view.stats.entries = S.n;
  view.dirty = true;
}

// ------------------------------------------------------------------ state at time T
function lastAtOrBefore(arr, T, key) {  // index of the last element whose key <= T (arr sorted), or -1
  let lo = 0, hi = arr.length - 1, ans = -1;
  while (lo <= hi) { const mid = (lo + hi) >> 1; if (key(arr[mid]) <= T) { ans = mid; lo = mid + 1; } else hi = mid - 1; }
  return ans;
}
function positionAt(a, T) {  // linear between the true positions known (a dive is straight, eq. 2.9)
  const s = a.samples;
  if (!s.length) return null;
  const i = lastAtOrBefore(s, T, p => p[0]);
  if (i < 0) return [s[0][1], s[0][2]];
  if (i === s.length - 1 && T > s[i][0]) return ahead(a, T) || [s[i][1], s[i][2]];
  if (i === s.length - 1 || s[i][0] === T) return [s[i][1], s[i][2]];
  const [t0, x0, y0] = s[i], [t1, x1, y1] = s[i + 1], f = (T - t0) / (t1 - t0);
  return [x0 + (x1 - x0) * f, y0 + (y1 - y0) * f];
}
function ahead(a, T) {  // live, mid-dive, its end not known yet: x + (u + mu) (T - t_depart), eqs. 2.5 and 4.6
  const st = a.stops[a.stops.length - 1], u = st && st.u_applied;
  if (!u || st.t_depart === null || st.t_depart === undefined || T <= st.t_depart || statusAt(a, T) === "dead") return null;
  const e = S.est.length ? S.est[S.est.length - 1] : null, w = e ? e.mu : [0, 0], dt = T - st.t_depart;
  return [st.x[0] + (u[0] + w[0]) * dt, st.x[1] + (u[1] + w[1]) * dt];
}
function statusAt(a, T) {
  let st = "alive";
  for (const s of a.status) if (s.t <= T) st = s.status;
  return st;
}
function leadersAt(T) {
  const follows = {};
  for (const id of S.ids) follows[id] = S.leader0;
  for (const c of S.lead) if (c.t <= T) follows[c.agent] = c.leader;
  return S.ids.filter(id => follows[id] === id);
}
function stateAt(T) {
  const out = {};
  for (const id of S.ids) {
    const a = S.agents[id], i = lastAtOrBefore(a.stops, T, s => s.t), stop = i >= 0 ? a.stops[i] : null;
    const status = statusAt(a, T);
    out[id] = {
      x: positionAt(a, T), stop, status,
      surfaced: !!stop && status !== "dead" && T <= Math.max(stop.t, stop.t_depart === null || stop.t_depart === undefined ? Infinity : stop.t_depart),
      lost: !!stop && (stop.lost || stop.alone), restarts: a.restarts,
    };
  }
  return out;
}

// ------------------------------------------------------------------ drawing
const esc = v => String(v).replace(/[&<>"']/g, c => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
const map = document.getElementById("map");
const layers = {};
for (const name of ["grid", "field", "discs", "targets", "links", "tracks", "est", "vehicles", "scale"]) {
  layers[name] = document.createElementNS(SVGNS, "g"); layers[name].id = "layer-" + name; map.appendChild(layers[name]);
}
const drawn = {};
function el(tag, attrs, parent) {
  const e = document.createElementNS(SVGNS, tag);
  for (const k in attrs) e.setAttribute(k, attrs[k]);
  if (parent) parent.appendChild(e);
  return e;
}
function ensureDrawn(id) {
  if (drawn[id]) return drawn[id];
  const g = el("g", { class: "vehicle", "data-agent": id }, layers.vehicles);
  const d = drawn[id] = {
    g, disc: el("circle", { fill: "#9c9", "fill-opacity": 0.2, stroke: "#6a6", "stroke-width": 0.5 }, layers.discs),
    track: el("polyline", { fill: "none", stroke: "#888", "stroke-width": 1 }, layers.tracks),
    body: el("circle", { r: 4 }, g), mark: el("path", { stroke: "#c00", "stroke-width": 2, fill: "none" }, g),
    label: el("text", { "font-size": 10, dx: 6, dy: -6, class: "label" }, g),
    title: el("title", {}, g),
  };
  d.label.textContent = "a" + id;
  return d;
}
let bounds = null;
function fit() {
  let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
  const take = (x, y) => { x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y); };
  for (const id of S.ids) for (const s of S.agents[id].samples) take(s[1], s[2]);
  if (S.field && S.ids.length) { take(S.field.x[0], S.field.y[0]); take(S.field.x[S.field.x.length - 1], S.field.y[S.field.y.length - 1]); }
  if (S.target) take(S.target[0], S.target[1]);
  if (x0 === Infinity) return;
  const pad = Math.max(20, 0.08 * Math.max(x1 - x0, y1 - y0));
  const box = [x0 - pad, -(y1 + pad), x1 - x0 + 2 * pad, y1 - y0 + 2 * pad];
  const b = box.map(v => v.toFixed(1)).join(" ");
  if (b !== bounds) { bounds = b; map.setAttribute("viewBox", b); drawFrame(box); drawField(); }
}
// ------------------------------------------------------------------ the current field (GET /field: {x, y, u, v})
function drawField() {
  const f = S.field, g = layers.field;
  g.replaceChildren();
  document.getElementById("legend-field").hidden = !f;
  if (!f) return;
  let speed = 0;
  for (let j = 0; j < f.y.length; j++) for (let i = 0; i < f.x.length; i++) {
    const u = f.u[j][i], v = f.v[j][i];
    if (u !== null && v !== null) speed = Math.max(speed, Math.hypot(u, v));
  }
  const cell = Math.min(f.x[1] - f.x[0], f.y[1] - f.y[0]), k = speed > 0 ? 0.8 * cell / speed : 0;  // the fastest: 0.8 cell
  for (let j = 0; j < f.y.length; j++) for (let i = 0; i < f.x.length; i++) {
    const u = f.u[j][i], v = f.v[j][i];
    if (u === null || v === null) continue;
    const x0 = f.x[i], y0 = f.y[j], x1 = x0 + u * k, y1 = y0 + v * k, a = Math.atan2(v, u), h = 0.2 * Math.hypot(u, v) * k;
    const d = `M${x0},${-y0}L${x1},${-y1}M${x1 - h * Math.cos(a - 0.5)},${-(y1 - h * Math.sin(a - 0.5))}L${x1},${-y1}` +
      `L${x1 - h * Math.cos(a + 0.5)},${-(y1 - h * Math.sin(a + 0.5))}`;
    el("path", { d, class: "current", "data-x": x0, "data-y": y0, "data-u": u, "data-v": v }, g);
  }
  document.getElementById("legend-field-speed").textContent = speed.toFixed(2);
  document.getElementById("legend-field-t").textContent = f.t === undefined ? "" : `, at t = ${f.t} s`;
  if (f.t === undefined) delete g.dataset.t; else g.dataset.t = f.t;
}
// a --field grid (no "t") is drawn as it is; the scenario's own field (a header with current.model "field") is
// asked again at the page's time, rounded to a second, one request at a time (the server samples it: its cost)
const fieldAsk = { given: false, busy: false, asked: null, failed: false };
function takeField(f) {
  const first = !S.field;
  S.field = f;
  if (first) bounds = null; else drawField();
  view.dirty = true;
}
function askField(T) {
  const c = S.header && S.header.scenario.current;
  if (fieldAsk.given || fieldAsk.busy || fieldAsk.failed || !c || c.model !== "field") return;
  const key = Math.round(T);
  if (key === fieldAsk.asked) return;
  fieldAsk.busy = true; fieldAsk.asked = key;
  fetch("/field?t=" + key).then(r => r.json()).then(f => { if (f && f.x) takeField(f); else fieldAsk.failed = true; })
    .catch(() => { fieldAsk.failed = true; }).finally(() => { fieldAsk.busy = false; view.dirty = true; });
}
fetch("/field").then(r => r.json()).then(f => {
  if (f && f.t === undefined) { fieldAsk.given = true; takeField(f); }
}).catch(() => {});
// ------------------------------------------------------------------ axes, scale bar, target
function niceStep(span, n) {  // 1, 2 or 5 x 10^k, about span / n
  const raw = span / n, p = Math.pow(10, Math.floor(Math.log10(raw))), f = raw / p;
  return (f < 1.5 ? 1 : f < 3.5 ? 2 : f < 7.5 ? 5 : 10) * p;
}
const EARTH_R = 6371008.8;  // the flat local frame of auvfleet/scene.py (flat_latlon)
function latOf(y) { return S.origin.lat + y / EARTH_R * 180 / Math.PI; }
function lonOf(x) { return S.origin.lon + x / (EARTH_R * Math.cos(S.origin.lat * Math.PI / 180)) * 180 / Math.PI; }
function drawFrame([bx, by, bw, bh]) {
  const fs = Math.max(bw, bh) / 70, g = layers.grid, sc = layers.scale;
  g.replaceChildren(); sc.replaceChildren();
  const step = niceStep(Math.max(bw, bh), 8);
  const xMin = bx, xMax = bx + bw, yMin = -(by + bh), yMax = -by;  // (world y up; the SVG's down)
  const geo = !!S.origin, dec = v => Math.max(0, Math.ceil(-Math.log10(v)) + 1);
  for (let x = Math.ceil(xMin / step) * step; x <= xMax; x += step) {
    el("line", { x1: x, y1: -yMax, x2: x, y2: -yMin, class: "gridline" }, g);
    const t = el("text", { x: x + fs * 0.3, y: -yMin - fs * 0.4, "font-size": fs, class: "axis axis-x" }, g);
    t.textContent = geo ? lonOf(x).toFixed(dec(step / 111000)) + "°" : `${+x.toFixed(6)}`;
  }
  for (let y = Math.ceil(yMin / step) * step; y <= yMax; y += step) {
    el("line", { x1: xMin, y1: -y, x2: xMax, y2: -y, class: "gridline" }, g);
    const t = el("text", { x: xMin + fs * 0.3, y: -y - fs * 0.3, "font-size": fs, class: "axis axis-y" }, g);
    t.textContent = geo ? latOf(y).toFixed(dec(step / 111000)) + "°" : `${+y.toFixed(6)}`;
  }
  const cap = el("text", { x: xMax - fs * 0.5, y: -yMax + fs * 1.4, "font-size": fs, "text-anchor": "end", class: "axis axis-caption" }, g);
  cap.textContent = geo ? "longitude (E), latitude (N), degrees" : "x east, y north (m)";
  // the scale bar: a round length about a fifth of the width, bottom right
  const len = niceStep(bw, 5), sx = xMax - len - fs, sy = -yMin - fs * 1.5;
  el("path", { d: `M${sx},${sy - fs * 0.4}V${sy}H${sx + len}V${sy - fs * 0.4}`, class: "scalebar" }, sc);
  const lab = el("text", { x: sx + len / 2, y: sy - fs * 0.5, "font-size": fs, "text-anchor": "middle", class: "scalebar-label" }, sc);
  lab.textContent = len >= 1000 ? `${len / 1000} km` : `${len} m`;
  sc.dataset.metres = len;
  // the target
  layers.targets.replaceChildren();
  if (S.target) {
    const [tx, ty] = S.target, r = Math.max(S.eps, fs);
    const tg = el("g", { class: "target", "data-x": tx, "data-y": ty }, layers.targets);
    el("circle", { cx: tx, cy: -ty, r, fill: "none", stroke: "#080", "stroke-width": 1.5 }, tg);
    el("path", { d: `M${tx - r},${-ty}H${tx + r}M${tx},${-ty - r}V${-ty + r}`, stroke: "#080", "stroke-width": 1 }, tg);
    const tt = el("text", { x: tx + r * 1.1, y: -ty - r * 0.2, "font-size": fs, fill: "#080" }, tg);
    tt.textContent = "target";
  }
}
function render() {
  const t0 = performance.now();
  const T = view.T, st = stateAt(T), leaders = leadersAt(T);
  fit();
  askField(T);
  document.body.classList.toggle("crowded", S.ids.length > 12);  // labels on hover, the leaders' always
  // vehicles, tracks, waypoints and eps discs
  const rows = [];
  for (const id of S.ids) {
    const a = S.agents[id], v = st[id], d = ensureDrawn(id);
    if (!v.x) continue;
    const [x, y] = v.x;
    d.g.setAttribute("transform", `translate(${x},${-y})`);
    d.g.dataset.x = x; d.g.dataset.y = y; d.g.dataset.status = v.status;
    d.g.dataset.surfaced = v.surfaced; d.g.dataset.leader = leaders.includes(id);
    const fill = v.status === "dead" ? "#c00" : leaders.includes(id) ? "#d90" : v.lost ? "#c60" : "#036";
    d.body.setAttribute("fill", v.surfaced ? "#fff" : fill);
    d.body.setAttribute("stroke", fill); d.body.setAttribute("stroke-width", 2);
    d.body.setAttribute("r", leaders.includes(id) ? 6 : 4);
    d.mark.setAttribute("d", v.status === "dead" ? "M-6,-6L6,6M-6,6L6,-6" : "");
    const pts = a.samples.filter(s => s[0] <= T).map(s => `${s[1]},${-s[2]}`);
    pts.push(`${x},${-y}`);
    d.track.setAttribute("points", pts.join(" "));
    const w = v.stop && v.stop.waypoint;
    if (w && v.status !== "dead") {
      d.disc.setAttribute("cx", w[0]); d.disc.setAttribute("cy", -w[1]); d.disc.setAttribute("r", S.eps);
      d.disc.setAttribute("visibility", "visible");
    } else d.disc.setAttribute("visibility", "hidden");
    const tag = [...new Set([v.status, v.status === "dead" ? "" : v.surfaced ? "surfaced" : "diving",
      v.lost && v.status !== "dead" ? "lost" : "", leaders.includes(id) ? "leader" : "",
      v.restarts ? `restarted x${v.restarts}` : ""].filter(w => w && w !== "alive"))].join(", ");
    d.title.textContent = `a${id}: ${tag} (${(+x).toFixed(1)}, ${(+y).toFixed(1)} m)`;
    d.g.classList.toggle("leader", leaders.includes(id));
    rows.push(`<tr class="${v.status === "dead" ? "dead" : v.lost ? "lost" : v.surfaced ? "surfaced" : ""}"><td>a${esc(id)}</td>` +
      `<td>${esc(tag)}</td><td>${(+x).toFixed(1)}, ${(+y).toFixed(1)}</td><td>${v.stop ? esc(v.stop.k) : "-"}</td></tr>`);
  }
  // radio links in range at the last surfacing (dashed, as in figures 5.6-5.16)
  const ci = lastAtOrBefore(S.conn, T, c => c.t);
  layers.links.replaceChildren();
  if (ci >= 0) {
    for (const [p, q] of S.conn[ci].edges) {
      const a = st[p] && st[p].x, b = st[q] && st[q].x;
      if (a && b && st[p].status !== "dead" && st[q].status !== "dead")
        el("line", { x1: a[0], y1: -a[1], x2: b[0], y2: -b[1], stroke: "#36c", "stroke-dasharray": "4 3", class: "link" }, layers.links);
    }
  }
  // the disturbance estimate (mu, Sigma, gamma; eqs. 4.6, 4.7) as the drift over one dive
  const ei = lastAtOrBefore(S.est, T, e => e.t);
  layers.est.replaceChildren();
  if (ei >= 0 && S.tEps > 0) {
    const e = S.est[ei], at = st[e.agent] && st[e.agent].x;
    if (at) {
      const [[sa, sb], [, sc]] = e.sigma, h = (sa + sc) / 2, r = Math.sqrt(((sa - sc) / 2) ** 2 + sb * sb);
      const l1 = Math.max(h + r, 0), l2 = Math.max(h - r, 0), ang = 0.5 * Math.atan2(2 * sb, sa - sc) * 180 / Math.PI;
      const cx = at[0] + e.mu[0] * S.tEps, cy = at[1] + e.mu[1] * S.tEps, g = e.gamma || 1;
      el("ellipse", { cx, cy: -cy, rx: g * Math.sqrt(l1) * S.tEps, ry: g * Math.sqrt(l2) * S.tEps,
        transform: `rotate(${-ang} ${cx} ${-cy})`, fill: "none", stroke: "#a3a", class: "estimate" }, layers.est);
    }
  }
  // header, table, the instant's frames, events
  document.getElementById("title").textContent = S.header ? S.header.scenario.name : "auvfleet";
  document.getElementById("status").textContent = S.status;
  document.getElementById("time").textContent = T.toFixed(1);
  document.body.dataset.t = T; document.body.dataset.tmax = S.tMax; document.body.dataset.vehicles = S.ids.length;
  document.getElementById("tend").textContent = S.tEnd;
  const prog = document.getElementById("progress"); prog.value = S.tEnd ? Math.min(1, T / S.tEnd) : 0;
  const li = S.lead.filter(c => c.t <= T).pop();
  document.getElementById("leader").textContent = "leader: " + (leaders.map(i => "a" + i).join(", ") || "none") +
    (li ? ` (change at t=${li.t.toFixed(1)})` : "");
  document.querySelector("#agents tbody").innerHTML = rows.join("");
  const ai = lastAtOrBefore(S.actionTimes, T, t => t);
  const tI = ai >= 0 ? S.actionTimes[ai] : null;
  document.getElementById("instant").textContent = tI === null ? "-" : tI.toFixed(2);
  const lines = tI === null ? [] : S.actions.filter(e => e.t === tI).map(e => `a${e.agent}: ${e.out.join(" ")}`);
  const ti = tI === null ? -1 : lastAtOrBefore(S.totals, tI, e => e.t);  // (the counters at the end of that instant)
  if (ti >= 0 && S.totals[ti].t === tI) {
    let pj = ti - 1;  // the counters at the end of the instant before (an instant may have several totals)
    while (pj >= 0 && S.totals[pj].t === tI) pj--;
    const now = S.totals[ti].radio || {}, was = pj >= 0 ? S.totals[pj].radio || {} : {};
    const dlt = k => (now[k] || 0) - (was[k] || 0);
    lines.push(`radio: ${dlt("frames_tx")} frames sent, ${dlt("frames_rx")} delivered, ${dlt("dropped_range")} out of range`);
  } else if (tI !== null) {  // (live: the instant's counters are not in yet)
    lines.push("radio: counting this instant's frames");
  }
  document.getElementById("frames").innerHTML = lines.map(l => `<div class="frame">${esc(l)}</div>`).join("");
  document.getElementById("events").innerHTML = S.events.filter(e => e.t <= T).slice(-30).reverse()
    .map(e => `<div>t=${(+e.t).toFixed(1)} ${esc(e.text)}</div>`).join("");
  const slider = document.getElementById("slider");
  slider.max = Math.max(S.tMax, T); if (document.activeElement !== slider) slider.value = T;
  followBox.hidden = S.mode !== "live";  // (a replay has nothing to follow)
  const ms = performance.now() - t0;
  view.stats.renders++; view.stats.renderMs = ms; view.stats.maxRenderMs = Math.max(view.stats.maxRenderMs, ms);
}

// ------------------------------------------------------------------ controls and the loop
const playBtn = document.getElementById("play"), follow = document.getElementById("follow");
const followBox = document.getElementById("follow-box");
playBtn.onclick = () => { view.playing = !view.playing; if (view.playing) { view.follow = follow.checked = false; if (view.T >= S.tMax) view.T = 0; } playBtn.textContent = view.playing ? "pause" : "play"; view.dirty = true; };
document.getElementById("speed").onchange = ev => { view.speed = +ev.target.value; };
document.getElementById("slider").oninput = ev => { view.follow = follow.checked = false; view.T = +ev.target.value; view.dirty = true; };
follow.onchange = () => { view.follow = follow.checked; view.dirty = true; };
function frame(now) {
  const dt = view.lastFrame ? (now - view.lastFrame) / 1000 : 0;
  view.lastFrame = now;
  if (view.playing) {
    view.T = Math.min(S.tMax, view.T + dt * view.speed); view.dirty = true;
    if (view.T >= S.tMax && S.end) { view.playing = false; playBtn.textContent = "play"; }
  }
  if (view.follow) { const lt = liveTime(now); if (view.T !== lt) { view.T = lt; view.dirty = true; } }
  if (view.dirty) { view.dirty = false; render(); }
  requestAnimationFrame(frame);
}
function connect() {
  const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws");
  ws.onmessage = ev => {
    const msg = JSON.parse(ev.data);
    if (msg.mode === "replay" && (S.n === 0 || S.mode === "live")) { view.follow = follow.checked = false; }
    applyMessage(msg);
  };
  ws.onclose = () => { S.status += " (disconnected: showing what arrived)"; view.dirty = true; setTimeout(connect, 2000); };
}
window.auvView = {
  S, view, stateAt, positionAt,
  seek(t) { view.follow = follow.checked = false; view.playing = false; view.T = t; render(); },
  drawn() { return [...document.querySelectorAll("g.vehicle")].map(g => ({ agent: +g.dataset.agent, x: +g.dataset.x, y: +g.dataset.y, status: g.dataset.status })); },
};
connect();
requestAnimationFrame(frame);
