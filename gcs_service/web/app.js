/* corridor-gcs operator dashboard (vanilla JS, no dependencies, works offline).
 *
 * Data: GET v1/missions, v1/missions/{id}, v1/missions/{id}/document, v1/missions/{id}/plan,
 * v1/missions/{id}/events, v1/vehicles; live updates from the server-sent events at v1/stream
 * (`event: mission`, `event: vehicle`), falling back to polling while the stream is down.
 * Mutating calls (submit, execute, hold, return, land) send `Authorization: Bearer <token>` when
 * a token is entered; the token is kept in localStorage. Everything drawn is in metres, local
 * ENU (x east, y north, z up); latitude/longitude come from the mission's geodetic `origin`
 * (flat-earth, as the autopilots project) or, for vehicles, from their GLOBAL_POSITION_INT.
 *
 * Panels: fleet control (every action that launches or moves vehicles asks first), the
 * timeline (phase, mission time, ETA; each vehicle's progress is estimated from where it is
 * along its planned approach, mission and return), the event log (the mission's stored
 * events, vehicles' STATUSTEXT with severity, mode and link changes seen here) and an alarm
 * banner when a mission aborts, fails in flight or is interrupted.
 */
(() => {
  "use strict";

  const PALETTE = ["#1f6feb", "#d81b60", "#2e9d3a", "#f08c00", "#7c3aed", "#0891b2",
                   "#a16207", "#db2777", "#475569", "#65a30d"];
  const HAS_PLAN = new Set(["planned", "executing", "completed", "aborted", "interrupted",
                            "returning", "landing", "landed"]);
  // Only a fresh plan: re-flying from wherever an aborted or completed flight left the
  // vehicles is not what the certificate covers (submit the mission again instead).
  const CAN_EXECUTE = new Set(["planned"]);
  const CAN_RECALL = new Set(["completed", "aborted", "interrupted"]);
  const TOKEN_KEY = "corridor-gcs.api-token";
  const TRAIL_MAX = 5000;
  const STALE_S = 3.0;
  const EVENTS_MAX = 300;
  const ALARM_STATUSES = new Set(["aborted", "interrupted"]);
  const FLYING = new Set(["executing", "returning", "landing"]);
  const EARTH_R_M = 6378137.0;
  // MAV_SEVERITY 0..7 → the panel's four levels
  const SEVERITY = ["error", "error", "error", "error", "warning", "info", "info", "debug"];

  const $ = (id) => document.getElementById(id);
  const state = {
    missions: new Map(),      // id -> status object (GET v1/missions/{id})
    selectedId: null,
    doc: null,                // mission document of the selected mission
    plan: null,               // plan document of the selected mission
    planLoading: false,
    vehicles: new Map(),      // id -> {view, at (ms, performance.now())}
    trails: new Map(),        // id -> [[x, y, z], ...]
    live: false,
    trajectories: [],         // [{id, colour, pts: [[x,y,z], ...]}] sampled from the plan
    events: new Map(),        // key -> {t (unix s), src, severity, text}
    seenText: new Set(),      // STATUSTEXT already logged (vehicle|time|text)
    alarm: null,              // {id, text} of the unacknowledged alarm
    acked: new Set(),         // mission ids whose alarm the operator acknowledged
    timelines: new Map(),     // vehicle id -> {legs: [{phase, t0, pts:[[t, x, y, z]]}], ...}
    progress: new Map(),      // vehicle id -> {phase, frac, remaining_s, seg, k}
    executingSince: new Map(),  // mission id -> unix s of its `executing` event
  };

  // ------------------------------------------------------------------ helpers
  function el(tag, attrs, ...children) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (v === null || v === undefined || v === false) continue;
      if (k === "class") e.className = v;
      else if (k === "style") e.style.cssText = v;
      else e.setAttribute(k, v === true ? "" : String(v));
    }
    for (const c of children) {
      if (c === null || c === undefined) continue;
      e.append(c instanceof Node ? c : document.createTextNode(String(c)));
    }
    return e;
  }

  class ApiError extends Error {
    constructor(status, field, message) {
      super(message);
      this.status = status;
      this.field = field;
    }
  }

  function token() { return ($("api-token").value || "").trim(); }

  async function api(method, path, body) {
    const headers = {};
    const t = token();  // sent on reads too: a service with protect_reads needs it there
    if (t) headers.Authorization = `Bearer ${t}`;
    if (body !== undefined) headers["Content-Type"] = "application/json";
    let resp;
    try {
      resp = await fetch(path, {method, headers, body, cache: "no-store"});
    } catch (exc) {
      throw new ApiError(0, null, `cannot reach the service (${exc.message || exc})`);
    }
    const text = await resp.text();
    let data = null;
    try { data = text ? JSON.parse(text) : null; } catch (_) { data = null; }
    if (!resp.ok) {
      const err = data && data.error ? data.error : {};
      throw new ApiError(resp.status, err.field || null,
                         err.message || `${resp.status} ${resp.statusText || "error"}`);
    }
    return data;
  }

  function showError(box, err) {
    box.replaceChildren();
    if (!err) { box.hidden = true; return; }
    const status = err.status ? `${err.status} ` : "";
    box.append(status);
    if (err.field) box.append(el("span", {class: "field", "data-testid": "error-field"},
                                    err.field), ": ");
    let msg = String(err.message || "");
    if (err.field && msg.startsWith(`${err.field}: `)) msg = msg.slice(err.field.length + 2);
    box.append(msg);
    box.hidden = false;
  }

  function colourFor(vehicleId) {
    const vs = state.doc && Array.isArray(state.doc.vehicles) ? state.doc.vehicles : [];
    const i = vs.findIndex((v) => v.id === vehicleId);
    if (i >= 0) return PALETTE[i % PALETTE.length];
    let h = 0;
    for (const ch of String(vehicleId)) h = (h * 31 + ch.charCodeAt(0)) >>> 0;
    return PALETTE[h % PALETTE.length];
  }

  /** The colour mixed with black: the trail on top of the plan line in the same hue. */
  function shade(hex, k) {
    const n = parseInt(hex.slice(1), 16);
    const f = (c) => Math.round(c * k);
    return `rgb(${f((n >> 16) & 255)}, ${f((n >> 8) & 255)}, ${f(n & 255)})`;
  }

  function rgba(hex, a) {
    const n = parseInt(hex.slice(1), 16);
    return `rgba(${(n >> 16) & 255}, ${(n >> 8) & 255}, ${n & 255}, ${a})`;
  }

  const fmt = (x, d = 2) => (typeof x === "number" && isFinite(x) ? x.toFixed(d) : "—");
  const num = (x) => typeof x === "number" && isFinite(x);
  const pad2 = (n) => String(n).padStart(2, "0");
  /** "12-17 18:42:03" (month-day time, local): same-named missions differ by more than time. */
  function stamp(unixS) {
    const d = new Date(unixS * 1000);
    return `${pad2(d.getMonth() + 1)}-${pad2(d.getDate())} ` +
      `${pad2(d.getHours())}:${pad2(d.getMinutes())}:${pad2(d.getSeconds())}`;
  }
  function clock(unixS) {
    const d = new Date(unixS * 1000);
    return `${pad2(d.getHours())}:${pad2(d.getMinutes())}:${pad2(d.getSeconds())}`;
  }
  function mmss(s) {
    if (!num(s)) return "—";
    const t = Math.max(0, Math.round(s));
    return `${Math.floor(t / 60)}:${pad2(t % 60)}`;
  }
  /** Latitude/longitude (deg) of a local ENU point from the mission origin (flat earth). */
  function geodetic(p) {
    const o = state.doc && state.doc.origin;
    if (!o || !num(o.lat_deg) || !num(o.lon_deg)) return null;
    const lat = o.lat_deg + (p[1] / EARTH_R_M) * 180 / Math.PI;
    const lon = o.lon_deg + (p[0] / (EARTH_R_M * Math.cos(o.lat_deg * Math.PI / 180))) *
      180 / Math.PI;
    return [lat, lon];
  }
  const latlon = (lat, lon) => `${Math.abs(lat).toFixed(6)}°${lat >= 0 ? "N" : "S"} ` +
    `${Math.abs(lon).toFixed(6)}°${lon >= 0 ? "E" : "W"}`;

  // ------------------------------------------------------------------ connection state
  function setConn(s, text) {
    const c = $("conn");
    c.dataset.state = s;
    c.textContent = text;
    state.live = s === "live";
  }

  // ------------------------------------------------------------------ missions
  function upsertMission(m) {
    if (!m || !m.id) return;
    const old = state.missions.get(m.id);
    const merged = Object.assign({}, old || {}, m);
    state.missions.set(m.id, merged);
    const changed = old && m.status && old.status !== m.status;
    if (changed && m.updated_at) {  // from the service (our own POST's answer has no time)
      statusEvent(m.id, merged.name, m.status, m.updated_at, m.error);
      if (m.status === "executing") state.executingSince.set(m.id, m.updated_at);
    }
    if (changed && ALARM_STATUSES.has(m.status) && !state.acked.has(m.id)) {
      state.alarm = {id: m.id};
    }
    if (state.alarm && state.alarm.id === m.id) {  // its reason may come with a later update
      if (!ALARM_STATUSES.has(merged.status)) ackAlarm();
      else {
        const why = merged.error && merged.error.message ? `: ${merged.error.message}` : "";
        setAlarm(m.id, `mission "${merged.name || m.id}" ${merged.status}${why} — the ` +
                 "vehicles hold where they are");
      }
    }
    if (m.id === state.selectedId) {
      if (m.status === "executing" && (!old || old.status !== "executing")) clearTrails();
      if (HAS_PLAN.has(m.status) && !state.plan) loadPlan(m.id);
      if (m.metrics && m.metrics.execution) {  // its legs may have changed
        buildTimelines();
        invalidate(true);
      }
      if (changed) loadEvents(m.id);
    }
    renderMissions();
    renderSelected();
  }

  // ------------------------------------------------------------------ events and alarm
  function statusEvent(id, name, status, t, error) {
    const sev = ALARM_STATUSES.has(status) || status === "failed" ? "error" : "info";
    const msg = `mission ${status}` + (error && error.message ? `: ${error.message}` : "");
    addEvent(`m:${id}:${status}:${Number(t).toFixed(3)}`, t, name || String(id).slice(0, 8),
             sev, msg);
  }

  function addEvent(key, t, src, severity, text) {
    if (state.events.has(key)) return;
    state.events.set(key, {t, src, severity, text});
    if (state.events.size > EVENTS_MAX) {
      const oldest = [...state.events.entries()].sort((a, b) => a[1].t - b[1].t)
        .slice(0, state.events.size - EVENTS_MAX);
      for (const [k] of oldest) state.events.delete(k);
    }
    scheduleEvents();
  }

  let eventsScheduled = false;
  function scheduleEvents() {
    if (eventsScheduled) return;
    eventsScheduled = true;
    setTimeout(() => { eventsScheduled = false; renderEvents(); }, 150);
  }

  function renderEvents() {
    const list = [...state.events.values()].sort((a, b) => b.t - a.t);
    $("events").replaceChildren(...list.map((e) => el("li",
      {"data-severity": e.severity, "data-testid": "event", title: `${stamp(e.t)} ${e.severity}`},
      el("time", {}, clock(e.t)), el("span", {class: "src"}, e.src),
      el("span", {class: "msg"}, e.text))));
    $("events-empty").hidden = list.length > 0;
  }

  async function loadEvents(id) {
    try {
      const data = await api("GET", `v1/missions/${id}/events`);
      const m = state.missions.get(id);
      for (const ev of data.events || []) {
        const d = ev.data || {};
        if (ev.kind === "status" && d.status) {
          statusEvent(id, m && m.name, d.status, ev.created_at, d.error);
          if (d.status === "executing") state.executingSince.set(id, ev.created_at);
        } else {
          addEvent(`m:${id}:${ev.seq}`, ev.created_at, (m && m.name) || id, "info",
                   `${ev.kind}: ${JSON.stringify(d)}`);
        }
      }
      renderSelected();
    } catch (_) { /* the badge shows the connection; the panel keeps what it has */ }
  }

  function setAlarm(id, text) {
    state.alarm = {id, text};
    $("alarm-text").textContent = text;
    $("alarm").dataset.missionId = id;
    $("alarm").hidden = false;
  }

  function ackAlarm() {
    if (state.alarm) state.acked.add(state.alarm.id);
    state.alarm = null;
    $("alarm").hidden = true;
  }

  function renderMissions() {
    const tbody = $("missions");
    const list = [...state.missions.values()].sort(
      (a, b) => (b.created_at || 0) - (a.created_at || 0));
    tbody.replaceChildren(...list.map((m) => {
      const when = m.updated_at ? stamp(m.updated_at) : "";
      const tr = el("tr", {"data-mission-id": m.id, "data-testid": "mission-row",
                           class: m.id === state.selectedId ? "selected" : null,
                           title: `${m.name || ""} ${m.id}`},
        el("td", {}, el("span", {class: "mname"}, m.name || m.id), " ",
           el("span", {class: "mid mono", "data-testid": "mission-short-id"},
              String(m.id).slice(0, 6))),
        el("td", {}, el("span", {class: "badge", "data-status": m.status,
                                 "data-testid": "mission-status"}, m.status)),
        el("td", {class: "muted when"}, when));
      tr.addEventListener("click", () => selectMission(m.id));
      return tr;
    }));
    $("missions-empty").hidden = list.length > 0;
  }

  function renderSelected() {
    const m = state.selectedId ? state.missions.get(state.selectedId) : null;
    $("sel-none").hidden = !!m;
    $("sel-body").hidden = !m;
    if (!m) return;
    $("sel-name").textContent = m.name || "";
    $("sel-id").textContent = m.id;
    const st = $("sel-status");
    st.textContent = m.status;
    st.dataset.status = m.status;
    $("selected").dataset.status = m.status;
    const p = state.plan;
    if (p) {
      const cert = p.certificate || {};
      const dec = p.deconfliction || {};
      $("sel-plan").textContent =
        `${(p.method || "sto").toUpperCase()} · ${(p.vehicles || []).length} vehicles · ` +
        `${cert.feasible ? "feasible" : "NOT feasible"} · ` +
        `${dec.conflict_free ? "conflict\u2011free" : "CONFLICTS"}` +
        (typeof dec.min_separation_m === "number"
          ? ` · min separation ${fmt(dec.min_separation_m)} m` : "");
      $("sel-plan").className = cert.feasible && dec.conflict_free ? "" : "stale";
    } else {
      $("sel-plan").textContent = HAS_PLAN.has(m.status) ? "loading…" : "not planned yet";
      $("sel-plan").className = "muted";
    }
    const err = m.error;
    showError($("sel-error"), err ? {status: 0, field: err.field, message: err.message} : null);
    const why = executeBlocker(m, p);
    $("execute-btn").disabled = why !== null;
    $("execute-btn").title = why || "";
    $("execute-why").textContent = why && CAN_EXECUTE.has(m.status) ? why : "";
    $("execute-why").hidden = !(why && CAN_EXECUTE.has(m.status));
    $("abort-btn").disabled = !FLYING.has(m.status);  // a return or landing can be held too
    $("return-btn").disabled = !CAN_RECALL.has(m.status);
    $("land-btn").disabled = !CAN_RECALL.has(m.status);
    renderTimeline(m);
  }

  const PHASE_ORDER = ["on ground", "take-off", "approach", "mission", "at goal", "return",
                       "landing", "landed"];
  const STATUS_PHASE = {queued: "not started", planning: "not started", planned: "not started",
                        failed: "—", completed: "holding at the goals", aborted: "holding (aborted)",
                        interrupted: "holding (interrupted)", returning: "return",
                        landing: "landing", landed: "landed"};

  /** Mission-level phase, mission time and ETA (the latest vehicle's). */
  function renderTimeline(m) {
    let phase = STATUS_PHASE[m.status] || m.status;
    const ids = ((state.plan && state.plan.vehicles) || []).map((v) => v.id);
    const prog = ids.map((id) => state.progress.get(id)).filter(Boolean);
    if (m.status === "executing" && prog.length) {
      const ph = prog.map((p) => p.phase).filter((x) => PHASE_ORDER.includes(x));
      ph.sort((a, b) => PHASE_ORDER.indexOf(a) - PHASE_ORDER.indexOf(b));
      phase = ph.length ? (ph[0] === ph[ph.length - 1] ? ph[0] : `${ph[0]} … ${ph[ph.length - 1]}`)
        : "connecting";
    } else if (m.status === "executing") {
      phase = (m.metrics && m.metrics.execution && m.metrics.execution.phase) || "connecting";
    }
    const since = state.executingSince.get(m.id);
    let elapsed = null;
    if (num(since)) elapsed = (FLYING.has(m.status) ? Date.now() / 1000 : (m.updated_at || since))
      - since;
    let eta = null;
    if (m.status === "executing" && prog.length) {
      const rs = prog.map((p) => p.remaining_wall_s).filter(num);
      eta = rs.length ? Math.max(...rs) : prog.every((p) => p.phase === "at goal") ? 0 : null;
    }
    if (m.status === "returning" || m.status === "landing") {  // some vehicles only?
      const movers = ids.filter((id) => {
        const e = state.vehicles.get(id);
        return e && e.view.mission_id === m.id && ["returning", "landing", "return"]
          .includes(e.view.task);
      });
      if (movers.length && movers.length < ids.length) phase += ` (${movers.join(", ")})`;
    }
    $("timeline").dataset.phase = phase;
    $("tl-phase").textContent = phase;
    $("tl-time").textContent = elapsed === null ? "—" : mmss(elapsed);
    $("tl-eta").textContent = eta === null ? "—" : `${mmss(eta)} to the goals`;
  }

  // Why Execute is unavailable (null when it is available). The service re-certifies the plan
  // anyway and answers 409 for one that fails; the page only says so before the click.
  function executeBlocker(m, p) {
    if (!CAN_EXECUTE.has(m.status)) return `mission is ${m.status}`;
    if (!p) return "plan not loaded yet";
    const cert = p.certificate || {};
    const dec = p.deconfliction || {};
    if (!cert.trajectories_feasible && !cert.feasible) {
      const bad = (p.vehicles || []).filter((v) => !(v.certificate || {}).feasible)
        .map((v) => v.id);
      return "Execute unavailable: the plan is not certified (limits or corridor violated" +
        (bad.length ? ` by ${bad.join(", ")}` : "") + ")";
    }
    if (!dec.conflict_free) {
      const pairs = (dec.conflicts || []).map((c) => c.pair.join("–"));
      return "Execute unavailable: the plan has conflicts" +
        (pairs.length ? ` (${pairs.slice(0, 3).join(", ")}${pairs.length > 3 ? ", …" : ""})`
          : "") + "; re-plan it with more deconfliction rounds";
    }
    return null;
  }

  async function refreshMissions() {
    try {
      const data = await api("GET", "v1/missions?limit=100");
      for (const m of data.missions || []) upsertMission(m);
    } catch (_) { /* shown by the connection badge */ }
  }

  async function selectMission(id) {
    if (state.selectedId === id && state.doc) return;
    state.selectedId = id;
    state.doc = null;
    state.plan = null;
    state.trajectories = [];
    state.timelines = new Map();
    state.progress = new Map();
    showError($("action-error"), null);
    renderMissions();
    renderSelected();
    invalidate(true);
    try {
      const [doc, m] = await Promise.all([api("GET", `v1/missions/${id}/document`),
                                          api("GET", `v1/missions/${id}`)]);
      if (state.selectedId !== id) return;
      state.doc = doc;
      upsertMission(m);
      renderLegendVehicles();
      invalidate(true);
      if (HAS_PLAN.has(m.status)) loadPlan(id);
      loadEvents(id);
    } catch (err) {
      showError($("action-error"), err);
    }
  }

  async function loadPlan(id) {
    if (state.planLoading) return;
    state.planLoading = true;
    try {
      const plan = await api("GET", `v1/missions/${id}/plan`);
      if (state.selectedId !== id) return;
      state.plan = plan;
      state.trajectories = sampleTrajectories(plan);
      buildTimelines();
      renderSelected();
      invalidate(true);
    } catch (err) {
      if (err.status !== 409) showError($("action-error"), err);
    } finally {
      state.planLoading = false;
    }
  }

  function renderLegendVehicles() {
    const box = $("legend-vehicles");
    const vs = state.doc && Array.isArray(state.doc.vehicles) ? state.doc.vehicles : [];
    box.replaceChildren(...vs.map((v) => el("span", {class: "item"},
      el("i", {class: "vdot", style: `background:${colourFor(v.id)}`}), v.id)));
  }

  // ------------------------------------------------------------------ submit / execute / abort
  function withMethod(text, method) {
    if (!method) return text;
    let doc;
    try { doc = JSON.parse(text); } catch (_) { return text; }
    if (!doc || typeof doc !== "object" || Array.isArray(doc)) return text;
    const planner = (doc.planner && typeof doc.planner === "object") ? doc.planner : {};
    doc.planner = Object.assign({}, planner, {method});
    return JSON.stringify(doc);
  }

  async function submitMission(ev) {
    ev.preventDefault();
    const box = $("submit-error");
    showError(box, null);
    $("submit-ok").hidden = true;
    const file = $("mission-file").files[0];
    if (!file) {
      showError(box, {status: 0, field: "file", message: "choose a mission file (JSON) first"});
      return;
    }
    const text = await file.text();
    $("submit-btn").disabled = true;
    try {
      // The raw text goes to the service, which names the field at fault (also for bad JSON);
      // only a chosen method rewrites it, and only when it parses as an object.
      const res = await api("POST", "v1/missions", withMethod(text, $("method-select").value));
      let name = file.name;
      try { name = JSON.parse(text).name || name; } catch (_) { /* server accepted it */ }
      $("submit-ok").textContent = `submitted ${name} as mission ${res.id}`;
      $("submit-ok").dataset.missionId = res.id;
      $("submit-ok").hidden = false;
      upsertMission({id: res.id, status: res.status, name, created_at: Date.now() / 1000});
      await selectMission(res.id);
      refreshMissions();
    } catch (err) {
      showError(box, err);
    } finally {
      $("submit-btn").disabled = false;
    }
  }

  async function executeSelected() {
    const id = state.selectedId;
    if (!id) return;
    const m = state.missions.get(id);
    const n = (state.plan && state.plan.vehicles || []).length;
    const ok = window.confirm(`Launch mission "${(m && m.name) || id}"?\n\n` +
      `${n} vehicle${n === 1 ? "" : "s"} will arm, take off and fly the certified plan.`);
    if (!ok) return;
    showError($("action-error"), null);
    $("execute-btn").disabled = true;
    try {
      const res = await api("POST", `v1/missions/${id}/execute`);
      clearTrails();
      upsertMission({id, status: res.status || "executing"});
    } catch (err) {
      showError($("action-error"), err);
      renderSelected();
    }
  }

  // Land / Return: planned, certified legs, each asked for first (they move vehicles).
  async function recallSelected(action) {
    const id = state.selectedId;
    const m = id ? state.missions.get(id) : null;
    if (!m) return;
    const what = action === "return"
      ? "fly every vehicle back to its take-off point on a planned leg, then land it"
      : "land every vehicle where it holds";
    if (!window.confirm(`${action === "return" ? "Return" : "Land"} mission ` +
                        `"${m.name || id}"?\n\nThe service will ${what}.`)) return;
    showError($("action-error"), null);
    try {
      const res = await api("POST", `v1/missions/${id}/${action}`);
      upsertMission({id, status: res.status});
    } catch (err) {
      showError($("action-error"), err);
    }
  }

  async function abortSelected() {
    const id = state.selectedId;
    const m = id ? state.missions.get(id) : null;
    if (!m) return;
    const ok = window.confirm(`Abort mission "${m.name || id}"?\n\n` +
                              "Every vehicle of the mission will stop and hold position now.");
    if (!ok) return;
    showError($("action-error"), null);
    try {
      const res = await api("POST", `v1/missions/${id}/abort`);
      upsertMission({id, status: res.status || "aborted"});
      api("GET", `v1/missions/${id}`).then(upsertMission, () => {});
    } catch (err) {
      showError($("action-error"), err);
    }
  }

  // ------------------------------------------------------------------ vehicles
  function updateVehicle(v) {
    if (!v || !v.id) return;
    const prev = state.vehicles.get(v.id);
    const now = Date.now() / 1000;
    if (prev) {  // changes seen here go to the event log
      const o = prev.view;
      if (o.mode && v.mode && o.mode !== v.mode) {
        addEvent(`v:${v.id}:mode:${now}`, now, v.id, "info", `mode ${o.mode} → ${v.mode}`);
      }
      if (o.link_state !== v.link_state && (o.link_state === "connected" ||
                                            v.link_state === "connected")) {
        addEvent(`v:${v.id}:link:${now}`, now, v.id,
                 v.link_state === "lost" ? "error" : "info", `link ${v.link_state}`);
      }
      if (o.armed !== v.armed && typeof v.armed === "boolean" && typeof o.armed === "boolean") {
        addEvent(`v:${v.id}:armed:${now}`, now, v.id, "info", v.armed ? "armed" : "disarmed");
      }
      if (o.ekf_ok === true && v.ekf_ok === false) {
        addEvent(`v:${v.id}:ekf:${now}`, now, v.id, "error", "EKF / estimator unhealthy");
      }
    }
    for (const st of v.statustext || []) {
      const key = `${v.id}|${st.time_s}|${st.text}`;
      if (state.seenText.has(key)) continue;
      state.seenText.add(key);
      const sev = SEVERITY[st.severity] || "info";
      addEvent(`s:${key}`, st.time_s, v.id, sev, st.text);
    }
    state.vehicles.set(v.id, {view: v, at: performance.now()});
    const p = v.position_enu_m;
    if (Array.isArray(p) && p.length === 3 && p.every((x) => typeof x === "number")) {
      let tr = state.trails.get(v.id);
      if (!tr) state.trails.set(v.id, tr = []);
      const last = tr[tr.length - 1];
      if (!last || Math.hypot(p[0] - last[0], p[1] - last[1], p[2] - last[2]) > 0.05) {
        tr.push(p.slice());
        if (tr.length > TRAIL_MAX) tr.splice(0, tr.length - TRAIL_MAX);
      }
      trackProgress(v);
    }
    scheduleVehicleTable();
    invalidate(false);
  }

  function clearTrails() {
    const ids = state.doc && Array.isArray(state.doc.vehicles)
      ? state.doc.vehicles.map((v) => v.id) : [...state.trails.keys()];
    for (const id of ids) state.trails.delete(id);
    invalidate(false);
  }

  async function refreshVehicles() {
    try {
      const data = await api("GET", "v1/vehicles");
      for (const v of data.vehicles || []) updateVehicle(v);
    } catch (_) { /* shown by the connection badge */ }
  }

  let tableScheduled = false;
  function scheduleVehicleTable() {
    if (tableScheduled) return;
    tableScheduled = true;
    setTimeout(() => { tableScheduled = false; renderVehicleTable(); }, 200);
  }

  function renderVehicleTable() {
    const now = performance.now();
    const rows = [...state.vehicles.keys()].sort().map((id) => {
      const {view: v, at} = state.vehicles.get(id);
      const age = typeof v.heartbeat_age_s === "number"
        ? v.heartbeat_age_s + (now - at) / 1000 : null;
      const p = Array.isArray(v.position_enu_m) ? v.position_enu_m : [null, null, null];
      const link = v.link_state || "unknown";
      const q = v.link_quality_pct;
      const bat = v.battery_pct;
      const batCls = !num(bat) ? "" : bat < 20 ? "bad" : bat < 35 ? "warn" : "good";
      const fix = v.gps_fix;
      const fixCls = !fix ? "" : /3D|DGPS|RTK|static|PPP/.test(fix) ? "good" : "bad";
      const ekfCls = v.ekf_ok === true ? "good" : v.ekf_ok === false ? "bad" : "";
      const pr = state.progress.get(id);
      const frac = pr && num(pr.frac) ? pr.frac : null;
      const ll = num(v.lat_deg) && num(v.lon_deg) ? latlon(v.lat_deg, v.lon_deg) : "lat/lon —";
      const xyz = (k, t) => el("span", {"data-testid": t, "data-value": p[k]}, fmt(p[k], 1));
      return el("tr", {"data-vehicle-id": id, "data-testid": "vehicle-row",
                       "data-link": link},
        el("td", {}, el("i", {class: "vdot", style: `background:${colourFor(id)}`}), id,
           v.autopilot ? el("span", {class: "sub"}, v.autopilot) : null),
        el("td", {"data-testid": "v-link-cell"},
           el("span", {class: `link-${link}`, "data-testid": "v-link"}, link),
           el("span", {class: "sub"},
              el("span", {class: num(q) && q < 80 ? "bad" : "", "data-testid": "v-quality",
                          title: "frames received (MAVLink sequence numbers)"},
                 num(q) ? `${q.toFixed(0)} % rx` : ""),
              " · ",
              el("span", {class: age !== null && age > STALE_S ? "stale" : "",
                          "data-testid": "v-age", title: "time since the last heartbeat"},
                 age === null ? "—" : `${age.toFixed(1)} s`))),
        el("td", {"data-testid": "v-mode"}, v.mode || "—"),
        el("td", {"data-testid": "v-armed"},
           v.armed === true ? "armed" : v.armed === false ? "disarmed" : "—"),
        el("td", {class: `num ${batCls}`, "data-testid": "v-battery", "data-value": bat},
           num(bat) ? `${bat} %` : "—",
           el("span", {class: "sub"}, num(v.battery_voltage_v) ? `${v.battery_voltage_v.toFixed(1)} V` : "")),
        el("td", {class: fixCls, "data-testid": "v-gps"}, fix || "—",
           el("span", {class: "sub"}, num(v.satellites) ? `${v.satellites} sats` : "")),
        el("td", {class: ekfCls, "data-testid": "v-ekf",
                  title: num(v.ekf_flags) ? `flags 0x${v.ekf_flags.toString(16)}` : ""},
           v.ekf_ok === true ? "ok" : v.ekf_ok === false ? "BAD" : "—"),
        el("td", {class: "num"},
           el("span", {"data-testid": "v-speed", "data-value": v.ground_speed_mps},
              num(v.ground_speed_mps) ? `${v.ground_speed_mps.toFixed(1)} m/s` : "—"),
           el("span", {class: "sub", "data-testid": "v-heading", "data-value": v.heading_deg,
                       title: "heading, 0° = north, clockwise"},
              num(v.heading_deg) ? `hdg ${v.heading_deg.toFixed(0)}°` : "hdg —")),
        el("td", {class: "num", "data-testid": "v-alt", "data-value": v.alt_above_home_m},
           num(v.alt_above_home_m) ? `${v.alt_above_home_m.toFixed(1)} m` : "—"),
        el("td", {class: "mono", "data-testid": "v-position"},
           xyz(0, "v-x"), ", ", xyz(1, "v-y"), ", ", xyz(2, "v-z"),
           el("span", {class: "sub", "data-testid": "v-latlon"}, ll)),
        el("td", {"data-testid": "v-progress", "data-value": frac === null ? "" : frac},
           el("span", {"data-testid": "v-phase", class: "phase"}, pr ? pr.phase : "—"),
           el("span", {class: "bar"}, el("i", {style: `width:${((frac || 0) * 100).toFixed(1)}%;` +
                                                 `background:${colourFor(id)}`})),
           frac === null ? "—" : `${(frac * 100).toFixed(0)} %`,
           el("span", {class: "sub"}, pr && num(pr.remaining_wall_s)
             ? `ETA ${mmss(pr.remaining_wall_s)}` : "")),
        vehicleControls(id, v));
    });
    $("vehicles").replaceChildren(...rows);
    $("vehicles-empty").hidden = rows.length > 0;
  }

  // ------------------------------------------------------------------ per-vehicle control
  // Hold, land or return one vehicle of the selected mission on a leg of its own, planned and
  // certified by the service against every other vehicle; the others go on. Each asks first,
  // naming the vehicle; a button that is not allowed is disabled and says why.
  const VEHICLE_CMDS = [
    ["hold", "Hold", "abort",
     "will stop and hold where it comes to rest, at a spot certified clear of the others"],
    ["land", "Land", "land",
     "will stop and land straight below, down a column certified clear of the others"],
    ["return", "Return", "return",
     "will fly back to its take-off point on a planned, certified leg of its own, then land"],
  ];
  const FLEET_STREAMING = new Set(["approach", "mission", "return"]);

  /** Why each command is not allowed for vehicle `id` now (null: allowed), and its state. */
  function vehicleCommandState(id, v) {
    const m = state.selectedId ? state.missions.get(state.selectedId) : null;
    const inMission = !!(m && state.doc && (state.doc.vehicles || []).some((d) => d.id === id));
    const task = m && v.mission_id === m.id ? v.task : null;
    const all = (why) => ({hold: why, land: why, return: why, note: why});
    if (!m) return all("select its mission");
    if (!inMission) return all("not in the selected mission");
    if (!FLYING.has(m.status) && !CAN_RECALL.has(m.status)) return all(`mission ${m.status}`);
    if (task === "landed" || (CAN_RECALL.has(m.status) && v.armed === false)) {
      return all("landed");
    }
    if (task === "holding" || CAN_RECALL.has(m.status)) {
      return {hold: "already holding", land: null, return: null, note: "holding"};
    }
    if (task === "returning" || task === "landing") {
      const why = `${task}: hold it first`;
      return {hold: null, land: why, return: why, note: `${task} alone`};
    }
    if (FLEET_STREAMING.has(task)) return {hold: null, land: null, return: null, note: ""};
    return all(task ? `fleet in ${task}: wait, or hold all` : "no state yet");
  }

  function vehicleControls(id, v) {
    const st = vehicleCommandState(id, v);
    const buttons = VEHICLE_CMDS.map(([cmd, label]) => {
      const why = st[cmd];
      return el("button", {type: "button", class: `mini ${cmd === "hold" ? "danger" : ""}`,
                           "data-cmd": cmd, "data-vehicle": id,
                           "data-testid": `v-${cmd}`, "data-why": why || "",
                           title: why ? `${label} ${id}: ${why}` : `${label} ${id} only`,
                           disabled: why ? "" : null}, label);
    });
    return el("td", {class: "controls", "data-testid": "v-controls"},
              el("span", {class: "mini-group"}, ...buttons),
              el("span", {class: "sub", "data-testid": "v-task"}, st.note || ""));
  }

  async function commandVehicle(id, cmd) {
    const mid = state.selectedId;
    const m = mid ? state.missions.get(mid) : null;
    const spec = VEHICLE_CMDS.find((c) => c[0] === cmd);
    if (!m || !spec) return;
    const [, label, route, what] = spec;
    if (!window.confirm(`${label} ${id} only (mission "${m.name || mid}")?\n\n` +
                        `${id} ${what}; the other vehicles go on.`)) return;
    showError($("action-error"), null);
    try {
      const res = await api("POST", `v1/missions/${mid}/${route}`,
                            JSON.stringify({vehicles: [id]}));
      if (res && res.status) upsertMission({id: mid, status: res.status});
      api("GET", `v1/missions/${mid}`).then(upsertMission, () => {});
      refreshVehicles();
    } catch (err) {
      showError($("action-error"), err);
    }
  }

  // ------------------------------------------------------------------ plan geometry
  /** Points along a trajectory JSON {durations_s, coefficients} (ascending powers). */
  function samplePieces(tr) {
    const pts = [];
    if (!tr || !Array.isArray(tr.durations_s) || !Array.isArray(tr.coefficients)) return pts;
    tr.durations_s.forEach((T, i) => {
      const c = tr.coefficients[i];
      if (!c) return;
      const n = Math.max(8, Math.ceil(T * 10));
      for (let k = i === 0 ? 0 : 1; k <= n; k++) {
        const t = (T * k) / n;
        pts.push(c.map((ax) => {
          let s = 0;
          for (let j = ax.length - 1; j >= 0; j--) s = s * t + ax[j];
          return s;
        }));
      }
    });
    return pts;
  }

  function sampleTrajectories(plan) {
    const out = [];
    for (const v of plan.vehicles || []) {
      const pts = samplePieces(v.trajectory);
      if (pts.length) out.push({id: v.id, pts});
    }
    return out;
  }

  /** Samples [t, x, y, z] of a trajectory JSON, t from its own start (t0_s ignored). */
  function timedSamples(tr, dt) {
    const out = [];
    if (!tr || !Array.isArray(tr.durations_s) || !Array.isArray(tr.coefficients)) return out;
    let t0 = 0;
    tr.durations_s.forEach((T, i) => {
      const c = tr.coefficients[i];
      if (!c) return;
      const n = Math.max(2, Math.ceil(T / dt));
      for (let k = i === 0 ? 0 : 1; k <= n; k++) {
        const t = (T * k) / n;
        out.push([t0 + t, ...c.map((ax) => {
          let s = 0;
          for (let j = ax.length - 1; j >= 0; j--) s = s * t + ax[j];
          return s;
        })]);
      }
      t0 += T;
    });
    return out;
  }

  /** Each vehicle's legs in flight order: approach, mission (the plan), return. */
  function buildTimelines() {
    const m = state.missions.get(state.selectedId);
    const legs = (m && m.metrics && m.metrics.execution && m.metrics.execution.legs) || {};
    const next = new Map();
    for (const v of (state.plan && state.plan.vehicles) || []) {
      const segs = [];
      const L = legs[v.id] || {};
      if (L.approach) segs.push({phase: "approach", pts: timedSamples(L.approach, 0.1)});
      const mission = timedSamples(v.trajectory, 0.1);
      if (v.trajectory && num(v.trajectory.t0_s) && v.trajectory.t0_s > 0 && mission.length) {
        mission.unshift([-v.trajectory.t0_s, ...mission[0].slice(1)]);  // waits at its start
        for (const q of mission) q[0] += v.trajectory.t0_s;
      }
      segs.push({phase: "mission", pts: mission});
      if (L.return) segs.push({phase: "return", pts: timedSamples(L.return, 0.1)});
      const old = state.timelines.get(v.id);
      next.set(v.id, {segs: segs.filter((g) => g.pts.length),
                      seg: old ? Math.min(old.seg, segs.length - 1) : 0, k: old ? old.k : 0});
    }
    state.timelines = next;
  }

  /** Where vehicle `v` is along its legs: phase, the mission's fraction flown, ETA (wall s).
   * The nearest sample is searched forward from the last match, so a path that crosses itself
   * does not send the estimate back; ETA = remaining planned time / the rate at which the
   * vehicle has been getting through it (time scale and stream pauses included). */
  function trackProgress(v) {
    const tl = state.timelines.get(v.id);
    const p = v.position_enu_m;
    const m = state.missions.get(state.selectedId);
    if (!tl || !m || !Array.isArray(p)) return;
    const prev = state.progress.get(v.id);
    let phase;
    let best = null;
    const nowS = performance.now() / 1000;
    const task = v.mission_id === m.id ? v.task : null;  // the service's word on this vehicle
    if (v.armed === false) {
      phase = ["landed", "completed"].includes(m.status) || (prev && prev.phase === "landing")
        || task === "landed" ? "landed" : "on ground";
    } else if (task === "holding") {
      phase = "holding";  // alone, or while another vehicle returns or lands alone
    } else if (m.status === "landing" || /LAND/i.test(v.mode || "")) {
      phase = "landing";
    } else if (m.status !== "executing" && !(m.status === "returning" &&
                                              tl.segs.some((g) => g.phase === "return"))) {
      phase = m.status === "returning" ? "return" : (prev ? prev.phase : "holding");
    } else {
      const segMin = m.status === "returning" ? tl.segs.findIndex((g) => g.phase === "return")
        : tl.seg;
      for (let g = segMin; g < tl.segs.length && g <= segMin + 1; g++) {
        const pts = tl.segs[g].pts;
        const k0 = g === tl.seg ? tl.k : 0;
        const k1 = Math.min(pts.length, k0 + 400);
        for (let k = k0; k < k1; k++) {
          const q = pts[k];
          const d = Math.hypot(q[1] - p[0], q[2] - p[1], q[3] - p[2]);
          if (!best || d < best.d - 1e-9) best = {d, g, k};
        }
      }
      if (best && best.d < 4.0) {
        tl.seg = best.g;
        tl.k = best.k;
        const g = tl.segs[best.g];
        phase = g.phase;
        if (g.phase === "approach" && best.k === 0 && best.d > 0.5) phase = "take-off";
        if (g.phase === "mission" && best.k >= g.pts.length - 2) phase = "at goal";
      } else {
        phase = prev ? prev.phase : (v.armed ? "take-off" : "on ground");
      }
    }
    const mIdx = tl.segs.findIndex((g) => g.phase === "mission");
    let frac = prev ? prev.frac : 0;
    let remaining = null;
    if (mIdx >= 0) {
      const mission = tl.segs[mIdx].pts;
      const T = mission[mission.length - 1][0];
      if (tl.seg > mIdx || phase === "at goal") frac = 1;
      else if (tl.seg === mIdx) frac = T > 0 ? mission[tl.k][0] / T : 1;
      else frac = 0;
      frac = Math.max(frac, prev ? prev.frac : 0);  // never back: holds and landings keep it
      let rem = 0;
      for (let g = tl.seg; g <= mIdx; g++) {
        const pts = tl.segs[g].pts;
        const tEnd = pts[pts.length - 1][0];
        rem += g === tl.seg ? tEnd - pts[tl.k][0] : tEnd;
      }
      remaining = Math.max(0, rem);
    }
    // the rate of planned seconds per wall second, from the last second or so
    let rate = prev && num(prev.rate) ? prev.rate : null;
    if (prev && num(prev.remaining_plan_s) && num(remaining) && nowS - prev.at > 0.3) {
      const r = (prev.remaining_plan_s - remaining) / (nowS - prev.at);
      if (r > 0.05 && r < 20) rate = rate === null ? r : 0.8 * rate + 0.2 * r;
    }
    const keep = prev && nowS - prev.at <= 0.3;
    // an ETA only while the mission is being flown towards its goals
    const towards = m.status === "executing" && ["take-off", "approach", "mission"]
      .includes(phase);
    state.progress.set(v.id, {
      phase, frac, remaining_plan_s: keep ? prev.remaining_plan_s : remaining,
      at: keep ? prev.at : nowS, rate,
      remaining_wall_s: !towards ? null : num(remaining) && rate ? remaining / rate
        : (num(remaining) && remaining === 0 ? 0 : null)});
  }

  /** Axis-aligned box {lo, hi} of a polytope {A, b}, clipped to the map bounds. */
  function corridorBox(poly, bounds) {
    const lo = bounds.min.slice(), hi = bounds.max.slice();
    (poly.A || []).forEach((row, i) => {
      const nz = row.map((a, k) => [a, k]).filter(([a]) => Math.abs(a) > 1e-9);
      if (nz.length !== 1) return;  // not an axis face: the box is its axis-aligned hull
      const [a, k] = nz[0];
      const lim = poly.b[i] / a;
      if (a > 0) hi[k] = Math.min(hi[k], lim); else lo[k] = Math.max(lo[k], lim);
    });
    return lo.every((x, k) => x < hi[k]) ? {lo, hi} : null;
  }

  // ------------------------------------------------------------------ drawing
  const VIEWS = {
    xy: {axes: [0, 1], labels: ["x (m, east)", "y (m, north)"], note: "xy-note"},
    xz: {axes: [0, 2], labels: ["x (m, east)", "z (m, up)"], note: "xz-note"},
  };
  const M = {l: 52, r: 14, t: 8, b: 34};
  const layers = {};        // view -> {canvas, statik, frame}
  let staticDirty = true;
  let frameRequested = false;

  function invalidate(staticToo) {
    if (staticToo) staticDirty = true;
    if (frameRequested) return;
    frameRequested = true;
    requestAnimationFrame(() => { frameRequested = false; render(); });
  }

  function niceStep(range, target) {
    const raw = range / Math.max(1, target);
    const mag = Math.pow(10, Math.floor(Math.log10(raw)));
    const n = raw / mag;
    return (n < 1.5 ? 1 : n < 3 ? 2 : n < 7 ? 5 : 10) * mag;
  }

  /** Canvas size and world→pixel transform of one view: the plot fits the canvas's box
   * (`cssW` × `cssH`), both views share one horizontal scale `sa` so their x axes line up, and
   * the side view's z may be stretched (said in its title). */
  function layout(name, cssW, cssH, bounds, sa) {
    const [a, b] = VIEWS[name].axes;
    const da = bounds.max[a] - bounds.min[a], db = bounds.max[b] - bounds.min[b];
    const availH = Math.max(30, cssH - M.t - M.b);
    let sb = sa, plotH = db * sa, note = "";
    if (name === "xz") {
      const minH = Math.min(110, availH);
      if (plotH < minH || plotH > availH) {
        plotH = Math.min(availH, Math.max(minH, plotH));
        sb = plotH / db;
        const k = sb / sa;
        if (Math.abs(k - 1) > 0.05) {
          note = k > 1 ? `(z exaggerated ×${k.toFixed(1)})` : `(z compressed ×${k.toFixed(2)})`;
        }
      }
    }
    const plotW = Math.max(100, cssW - M.l - M.r);
    const usedW = da * sa;
    const ox = M.l + (plotW - usedW) / 2;
    return {
      cssW, cssH: Math.ceil(plotH + M.t + M.b), a, b, sa, sb, ox, oy: M.t, plotW: usedW, plotH,
      note, bounds,
      X: (p) => ox + (p[a] - bounds.min[a]) * sa,
      Y: (p) => M.t + plotH - (p[b] - bounds.min[b]) * sb,
      // pixel → world (the two axes of this view)
      inv: (px, py) => [bounds.min[a] + (px - ox) / sa, bounds.min[b] + (M.t + plotH - py) / sb],
    };
  }

  function mapBounds() {
    return state.doc && state.doc.map && state.doc.map.bounds
      ? state.doc.map.bounds : {min: [0, 0, 0], max: [40, 20, 6]};
  }

  /** The shared horizontal scale (px per m): the top view fits its box in width and height. */
  function sharedScale() {
    const bounds = mapBounds();
    const wrap = $("map-xy").parentElement;
    const w = Math.max(320, wrap.clientWidth), h = Math.max(80, wrap.clientHeight);
    const dx = bounds.max[0] - bounds.min[0], dy = bounds.max[1] - bounds.min[1];
    return Math.min((w - M.l - M.r) / dx, Math.max(60, h - M.t - M.b) / dy);
  }

  function prepareCanvas(name, sa) {
    const canvas = $(`map-${name}`);
    const dpr = window.devicePixelRatio || 1;
    const wrap = canvas.parentElement;
    const cssW = Math.max(320, Math.floor(wrap.clientWidth));
    const cssH = Math.max(80, Math.floor(wrap.clientHeight));
    const f = layout(name, cssW, cssH, mapBounds(), sa);
    const pw = Math.round(f.cssW * dpr), ph = Math.round(f.cssH * dpr);
    if (canvas.width !== pw || canvas.height !== ph) {
      canvas.width = pw; canvas.height = ph;
      canvas.style.width = `${f.cssW}px`;
      canvas.style.height = `${f.cssH}px`;
    }
    let L = layers[name];
    if (!L) L = layers[name] = {canvas, statik: document.createElement("canvas")};
    if (L.statik.width !== pw || L.statik.height !== ph) {
      L.statik.width = pw; L.statik.height = ph;
      staticDirty = true;
    }
    L.frame = f;
    L.dpr = dpr;
    $(VIEWS[name].note).textContent = f.note;
    return L;
  }

  /** North arrow (ENU: +y is north) and a scale bar, inside the top view's plot. */
  function drawGeography(ctx, f) {
    ctx.save();
    const x = f.ox + f.plotW - 22, y = f.oy + 10;
    ctx.fillStyle = "rgba(255, 255, 255, 0.85)";
    ctx.fillRect(x - 14, y - 4, 28, 42);
    ctx.fillStyle = "#1c2430";
    ctx.beginPath();
    ctx.moveTo(x, y); ctx.lineTo(x + 7, y + 22); ctx.lineTo(x, y + 17); ctx.lineTo(x - 7, y + 22);
    ctx.closePath();
    ctx.fill();
    ctx.font = "bold 11px system-ui, sans-serif";
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    ctx.fillText("N", x, y + 24);
    // scale bar: a round length near a fifth of the plot's width
    const target = f.plotW / 5 / f.sa;
    const mag = Math.pow(10, Math.floor(Math.log10(target)));
    const len = [1, 2, 5, 10].map((k) => k * mag).filter((l) => l <= target).pop() || mag;
    const px = len * f.sa;
    const bx = f.ox + 10, by = f.oy + f.plotH - 12;
    ctx.fillStyle = "rgba(255, 255, 255, 0.85)";
    ctx.fillRect(bx - 4, by - 16, px + 8, 22);
    ctx.fillStyle = "#1c2430";
    ctx.fillRect(bx, by - 2, px / 2, 4);
    ctx.strokeStyle = "#1c2430";
    ctx.lineWidth = 1;
    ctx.strokeRect(bx, by - 2, px, 4);
    ctx.textAlign = "left";
    ctx.textBaseline = "bottom";
    ctx.font = "11px system-ui, sans-serif";
    ctx.fillText(`${+len.toFixed(3)} m`, bx, by - 3);
    ctx.restore();
    return len;
  }

  /** The cursor's position on the top view: ENU metres and, with an origin, lat/lon. */
  function cursorReadout(ev) {
    const L = layers.xy;
    if (!L || !state.doc) return;
    const r = L.canvas.getBoundingClientRect();
    const [x, y] = L.frame.inv(ev.clientX - r.left, ev.clientY - r.top);
    const b = mapBounds();
    const box = $("cursor-readout");
    if (x < b.min[0] || x > b.max[0] || y < b.min[1] || y > b.max[1]) {
      box.textContent = "";
      return;
    }
    const g = geodetic([x, y, 0]);
    box.textContent = `x ${x.toFixed(1)} m E, y ${y.toFixed(1)} m N` +
      (g ? ` · ${latlon(g[0], g[1])}` : " · no geodetic origin in this mission");
    box.dataset.x = x;
    box.dataset.y = y;
    if (g) { box.dataset.lat = g[0]; box.dataset.lon = g[1]; }
  }

  function drawAxes(ctx, f, name) {
    const {bounds, a, b} = f;
    ctx.save();
    ctx.font = "11px system-ui, sans-serif";
    ctx.fillStyle = "#ffffff";
    ctx.fillRect(f.ox, f.oy, f.plotW, f.plotH);
    const stepA = niceStep(bounds.max[a] - bounds.min[a], f.plotW / 70);
    const stepB = niceStep(bounds.max[b] - bounds.min[b], f.plotH / 40);
    ctx.strokeStyle = "#eceff3";
    ctx.lineWidth = 1;
    ctx.fillStyle = "#4b5563";
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    for (let v = Math.ceil(bounds.min[a] / stepA - 1e-9) * stepA; v <= bounds.max[a] + 1e-9;
      v += stepA) {
      const p = [0, 0, 0]; p[a] = v; p[b] = bounds.min[b];
      const x = f.X(p);
      ctx.beginPath(); ctx.moveTo(x, f.oy); ctx.lineTo(x, f.oy + f.plotH); ctx.stroke();
      ctx.fillText(String(+v.toFixed(6)), x, f.oy + f.plotH + 4);
    }
    ctx.textAlign = "right";
    ctx.textBaseline = "middle";
    for (let v = Math.ceil(bounds.min[b] / stepB - 1e-9) * stepB; v <= bounds.max[b] + 1e-9;
      v += stepB) {
      const p = [0, 0, 0]; p[a] = bounds.min[a]; p[b] = v;
      const y = f.Y(p);
      ctx.beginPath(); ctx.moveTo(f.ox, y); ctx.lineTo(f.ox + f.plotW, y); ctx.stroke();
      ctx.fillText(String(+v.toFixed(6)), f.ox - 5, y);
    }
    ctx.fillStyle = "#1c2430";
    ctx.font = "12px system-ui, sans-serif";
    ctx.textAlign = "center";
    ctx.textBaseline = "bottom";
    ctx.fillText(VIEWS[name].labels[0], f.ox + f.plotW / 2, f.cssH - 4);
    ctx.save();
    ctx.translate(Math.max(14, f.ox - 42), f.oy + f.plotH / 2);
    ctx.rotate(-Math.PI / 2);
    ctx.textBaseline = "middle";
    ctx.fillText(VIEWS[name].labels[1], 0, 0);
    ctx.restore();
    ctx.restore();
  }

  function rect(ctx, f, lo, hi) {
    const x0 = f.X(lo), x1 = f.X(hi), y0 = f.Y(hi), y1 = f.Y(lo);
    ctx.rect(x0, y0, x1 - x0, y1 - y0);
  }

  function drawObstacles(ctx, f, name) {
    const obs = state.doc && state.doc.map && Array.isArray(state.doc.map.obstacles)
      ? state.doc.map.obstacles : [];
    let n = 0;
    ctx.save();
    ctx.fillStyle = "rgba(93, 100, 112, 0.85)";
    ctx.strokeStyle = "#3b414b";
    ctx.lineWidth = 1;
    for (const o of obs) {
      ctx.beginPath();
      if (o.type === "box") {
        rect(ctx, f, o.min, o.max);
      } else if (o.type === "cylinder") {
        if (name === "xy") {
          const c = [o.center[0], o.center[1], 0];
          ctx.arc(f.X(c), f.Y(c), o.radius * f.sa, 0, 2 * Math.PI);
        } else {
          rect(ctx, f, [o.center[0] - o.radius, o.center[1] - o.radius, o.z_min],
               [o.center[0] + o.radius, o.center[1] + o.radius, o.z_max]);
        }
      } else if (o.type === "sphere") {
        ctx.ellipse(f.X(o.center), f.Y(o.center), o.radius * f.sa, o.radius * f.sb, 0, 0,
                    2 * Math.PI);
      } else {
        continue;
      }
      ctx.fill();
      ctx.stroke();
      n++;
    }
    const pc = state.doc && state.doc.map && state.doc.map.point_cloud;
    if (pc && Array.isArray(pc.points)) {
      const step = Math.max(1, Math.floor(pc.points.length / 20000));
      ctx.fillStyle = "rgba(59, 65, 75, 0.7)";
      for (let i = 0; i < pc.points.length; i += step) {
        const p = pc.points[i];
        ctx.fillRect(f.X(p) - 1, f.Y(p) - 1, 2, 2);
      }
    }
    ctx.restore();
    return n;
  }

  function drawStatic(L, name) {
    const {statik, frame: f, dpr} = L;
    const ctx = statik.getContext("2d");
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, statik.width, statik.height);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    drawAxes(ctx, f, name);
    const counts = {obstacles: 0, corridors: 0, trajectories: 0};
    if (!state.doc) {
      ctx.fillStyle = "#6b7685";
      ctx.font = "14px system-ui, sans-serif";
      ctx.textAlign = "center";
      ctx.fillText("no mission selected", f.ox + f.plotW / 2, f.oy + f.plotH / 2);
      return counts;
    }
    ctx.save();
    ctx.beginPath();
    ctx.rect(f.ox, f.oy, f.plotW, f.plotH);
    ctx.clip();
    // corridors: semi-transparent boxes in the vehicle's colour
    for (const v of (state.plan && state.plan.vehicles) || []) {
      const col = colourFor(v.id);
      ctx.fillStyle = rgba(col, name === "xy" ? 0.07 : 0.025);  // side view: many overlap
      ctx.strokeStyle = rgba(col, 0.45);
      ctx.lineWidth = 1;
      for (const poly of v.corridor || []) {
        const box = corridorBox(poly, f.bounds);
        if (!box) continue;
        ctx.beginPath();
        rect(ctx, f, box.lo, box.hi);
        ctx.fill();
        ctx.stroke();
        counts.corridors++;
      }
    }
    counts.obstacles = drawObstacles(ctx, f, name);
    // the legs flown besides the mission (approach, return): dashed, in the vehicle's colour
    const m = state.missions.get(state.selectedId);
    const legs = (m && m.metrics && m.metrics.execution && m.metrics.execution.legs) || {};
    counts.legs = 0;
    ctx.save();
    ctx.setLineDash([5, 4]);
    ctx.lineWidth = 1.5;
    for (const [vid, byPhase] of Object.entries(legs)) {
      for (const tr of Object.values(byPhase || {})) {
        const pts = tr ? samplePieces(tr) : [];
        if (pts.length < 2) continue;
        ctx.strokeStyle = colourFor(vid);
        ctx.beginPath();
        pts.forEach((p, i) => (i ? ctx.lineTo(f.X(p), f.Y(p)) : ctx.moveTo(f.X(p), f.Y(p))));
        ctx.stroke();
        counts.legs++;
      }
    }
    ctx.restore();
    // planned trajectories
    ctx.lineJoin = "round";
    ctx.lineCap = "round";
    const nTraj = state.trajectories.length;
    state.trajectories.forEach((tr, i) => {
      ctx.strokeStyle = colourFor(tr.id);
      // side view: earlier trajectories wider, so that paths at the same height stay visible
      ctx.lineWidth = name === "xz" ? 2.5 + Math.min(6, 2 * (nTraj - 1 - i)) : 2.5;
      ctx.beginPath();
      tr.pts.forEach((p, i) => (i ? ctx.lineTo(f.X(p), f.Y(p)) : ctx.moveTo(f.X(p), f.Y(p))));
      ctx.stroke();
      counts.trajectories++;
    });
    // starts (hollow circles) and goals (crosses)
    for (const v of state.doc.vehicles || []) {
      const col = colourFor(v.id);
      if (Array.isArray(v.start)) {
        ctx.beginPath();
        ctx.fillStyle = "#ffffff";
        ctx.strokeStyle = col;
        ctx.lineWidth = 2;
        ctx.arc(f.X(v.start), f.Y(v.start), 5, 0, 2 * Math.PI);
        ctx.fill();
        ctx.stroke();
      }
      if (Array.isArray(v.goal)) {
        const x = f.X(v.goal), y = f.Y(v.goal);
        ctx.beginPath();
        ctx.strokeStyle = col;
        ctx.lineWidth = 2.5;
        ctx.moveTo(x - 5, y - 5); ctx.lineTo(x + 5, y + 5);
        ctx.moveTo(x + 5, y - 5); ctx.lineTo(x - 5, y + 5);
        ctx.stroke();
      }
    }
    ctx.restore();
    // map bounds
    ctx.save();
    ctx.strokeStyle = "#1c2430";
    ctx.lineWidth = 1.5;
    ctx.setLineDash([6, 4]);
    ctx.strokeRect(f.ox, f.oy, f.plotW, f.plotH);
    ctx.restore();
    if (name === "xy") counts.scale_m = drawGeography(ctx, f);
    return counts;
  }

  function drawDynamic(ctx, f) {
    let vehicles = 0, trailPoints = 0;
    ctx.save();
    ctx.beginPath();
    ctx.rect(f.ox - 8, f.oy - 8, f.plotW + 16, f.plotH + 16);
    ctx.clip();
    ctx.lineJoin = "round";
    for (const [id, tr] of state.trails) {
      if (tr.length < 2) continue;
      ctx.strokeStyle = shade(colourFor(id), 0.55);  // the vehicle's hue, darker than its plan
      ctx.lineWidth = 2.5;
      ctx.setLineDash([2, 3]);
      ctx.beginPath();
      tr.forEach((p, i) => (i ? ctx.lineTo(f.X(p), f.Y(p)) : ctx.moveTo(f.X(p), f.Y(p))));
      ctx.stroke();
      trailPoints += tr.length;
    }
    ctx.setLineDash([]);
    const radius = new Map(((state.doc && state.doc.vehicles) || []).map((v) => [v.id,
                                                                               v.radius_m]));
    ctx.font = "bold 11px system-ui, sans-serif";
    ctx.textBaseline = "bottom";
    const labels = [];
    const placed = [];  // label boxes already drawn: move a label down until it is free
    const freeY = (x, y, w) => {
      for (const dy of [0, 13, -13, 26, -26, 39]) {
        const box = [x, y + dy - 12, x + w, y + dy];
        if (!placed.some((q) => box[0] < q[2] && q[0] < box[2] && box[1] < q[3] && q[1] < box[3])) {
          placed.push(box);
          return y + dy;
        }
      }
      return y;
    };
    for (const [id, {view: v}] of [...state.vehicles].sort(([a], [b]) => (a < b ? -1 : 1))) {
      const p = v.position_enu_m;
      if (!Array.isArray(p)) continue;
      const r = Math.max(5, (radius.get(id) || 0.3) * f.sa);
      const x = f.X(p), y = f.Y(p);
      ctx.beginPath();
      ctx.arc(x, y, r, 0, 2 * Math.PI);
      ctx.fillStyle = v.link_state === "lost" ? "#9ca3af" : colourFor(id);
      ctx.fill();
      ctx.lineWidth = 2;
      ctx.strokeStyle = "#ffffff";
      ctx.stroke();
      ctx.lineWidth = 1;
      ctx.strokeStyle = v.link_state === "lost" ? "#c62828" : "#1c2430";
      ctx.beginPath();
      ctx.arc(x, y, r + 1.5, 0, 2 * Math.PI);
      ctx.stroke();
      const label = v.link_state === "lost" ? `${id} (lost)` : id;
      const w = ctx.measureText(label).width;
      const right = x + r + 3 + w <= f.ox + f.plotW + 6;  // else on the left of the disc
      labels.push([label, right ? x + r + 3 : x - r - 3 - w, y - 2]);
      vehicles++;
    }
    for (const [label, x, y] of labels) {  // after every disc, so no disc hides a label
      const ly = freeY(x, y, ctx.measureText(label).width);
      ctx.lineWidth = 3;
      ctx.strokeStyle = "rgba(255, 255, 255, 0.9)";
      ctx.strokeText(label, x, ly);
      ctx.fillStyle = "#1c2430";
      ctx.fillText(label, x, ly);
    }
    ctx.restore();
    return {vehicles, trailPoints};
  }

  // ------------------------------------------------------------------ 3-D view
  // An orthographic orbit view drawn on a 2-D canvas (no WebGL, no library): the map box,
  // obstacles as wireframes, corridors, plans, legs, trails and vehicles. Drag to turn it.
  const V3 = {on: false, az: -0.75, el: 0.6, drag: null};

  function frame3d(cssW, cssH, bounds) {
    const c = [0, 1, 2].map((k) => (bounds.min[k] + bounds.max[k]) / 2);
    const ca = Math.cos(V3.az), sa = Math.sin(V3.az), ce = Math.cos(V3.el), se = Math.sin(V3.el);
    const uv = (p) => {
      const d = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
      const x = d[0] * ca - d[1] * sa, y = d[0] * sa + d[1] * ca;
      return [x, y * se + d[2] * ce];
    };
    let umin = Infinity, umax = -Infinity, vmin = Infinity, vmax = -Infinity;
    for (const k of [0, 1, 2, 3, 4, 5, 6, 7]) {
      const q = uv([k & 1 ? bounds.max[0] : bounds.min[0], k & 2 ? bounds.max[1] : bounds.min[1],
                    k & 4 ? bounds.max[2] : bounds.min[2]]);
      umin = Math.min(umin, q[0]); umax = Math.max(umax, q[0]);
      vmin = Math.min(vmin, q[1]); vmax = Math.max(vmax, q[1]);
    }
    const s = Math.min((cssW - 40) / (umax - umin), (cssH - 30) / (vmax - vmin));
    const ox = cssW / 2 - s * (umin + umax) / 2, oy = cssH / 2 + s * (vmin + vmax) / 2;
    return {s, P: (p) => { const q = uv(p); return [ox + s * q[0], oy - s * q[1]]; }};
  }

  function poly3d(ctx, F, pts) {
    ctx.beginPath();
    pts.forEach((p, i) => { const [x, y] = F.P(p); if (i) ctx.lineTo(x, y); else ctx.moveTo(x, y); });
    ctx.stroke();
  }

  function boxEdges(lo, hi) {
    const v = (k) => [k & 1 ? hi[0] : lo[0], k & 2 ? hi[1] : lo[1], k & 4 ? hi[2] : lo[2]];
    const e = [];
    for (let k = 0; k < 8; k++) {
      for (const b of [1, 2, 4]) if (!(k & b)) e.push([v(k), v(k | b)]);
    }
    return e;
  }

  function draw3d() {
    const canvas = $("map-3d");
    const wrap = canvas.parentElement;
    const dpr = window.devicePixelRatio || 1;
    const cssW = Math.max(320, Math.floor(wrap.clientWidth));
    const cssH = Math.max(120, Math.floor(wrap.clientHeight));
    if (canvas.width !== Math.round(cssW * dpr) || canvas.height !== Math.round(cssH * dpr)) {
      canvas.width = Math.round(cssW * dpr); canvas.height = Math.round(cssH * dpr);
      canvas.style.width = `${cssW}px`; canvas.style.height = `${cssH}px`;
    }
    const ctx = canvas.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, cssW, cssH);
    ctx.fillStyle = "#ffffff";
    ctx.fillRect(0, 0, cssW, cssH);
    const bounds = mapBounds();
    const F = frame3d(cssW, cssH, bounds);
    const counts = {trajectories: 0, vehicles: 0, obstacles: 0};
    ctx.lineJoin = "round";
    // ground grid and the map box
    ctx.strokeStyle = "#eceff3";
    ctx.lineWidth = 1;
    const step = niceStep(Math.max(bounds.max[0] - bounds.min[0], bounds.max[1] - bounds.min[1]), 8);
    for (let x = Math.ceil(bounds.min[0] / step) * step; x <= bounds.max[0] + 1e-9; x += step) {
      poly3d(ctx, F, [[x, bounds.min[1], bounds.min[2]], [x, bounds.max[1], bounds.min[2]]]);
    }
    for (let y = Math.ceil(bounds.min[1] / step) * step; y <= bounds.max[1] + 1e-9; y += step) {
      poly3d(ctx, F, [[bounds.min[0], y, bounds.min[2]], [bounds.max[0], y, bounds.min[2]]]);
    }
    ctx.strokeStyle = "#1c2430";
    ctx.setLineDash([5, 4]);
    for (const e of boxEdges(bounds.min, bounds.max)) poly3d(ctx, F, e);
    ctx.setLineDash([]);
    // axes: x east, y north, z up from the map's low corner
    const o = bounds.min;
    const len = niceStep(Math.max(...[0, 1, 2].map((k) => bounds.max[k] - bounds.min[k])), 5);
    ctx.font = "bold 11px system-ui, sans-serif";
    for (const [k, name, col] of [[0, "x E", "#c62828"], [1, "y N", "#2e7d32"], [2, "z up", "#1f6feb"]]) {
      const q = o.slice(); q[k] += len;
      ctx.strokeStyle = col; ctx.lineWidth = 2;
      poly3d(ctx, F, [o, q]);
      const [x, y] = F.P(q);
      ctx.fillStyle = col;
      ctx.fillText(name, x + 3, y - 3);
    }
    if (!state.doc) return counts;
    // obstacles
    ctx.strokeStyle = "rgba(59, 65, 75, 0.85)";
    ctx.lineWidth = 1;
    for (const ob of (state.doc.map && state.doc.map.obstacles) || []) {
      if (ob.type === "box") {
        for (const e of boxEdges(ob.min, ob.max)) poly3d(ctx, F, e);
      } else if (ob.type === "cylinder") {
        for (const z of [ob.z_min, ob.z_max]) {
          const ring = [];
          for (let i = 0; i <= 24; i++) {
            const a = (2 * Math.PI * i) / 24;
            ring.push([ob.center[0] + ob.radius * Math.cos(a), ob.center[1] + ob.radius * Math.sin(a), z]);
          }
          poly3d(ctx, F, ring);
        }
        for (const a of [V3.az, V3.az + Math.PI]) {  // the silhouette, seen from the camera
          const x = ob.center[0] + ob.radius * Math.cos(a), y = ob.center[1] - ob.radius * Math.sin(a);
          poly3d(ctx, F, [[x, y, ob.z_min], [x, y, ob.z_max]]);
        }
      } else if (ob.type === "sphere") {
        for (const [i, j] of [[0, 1], [0, 2], [1, 2]]) {
          const ring = [];
          for (let k = 0; k <= 32; k++) {
            const a = (2 * Math.PI * k) / 32, q = ob.center.slice();
            q[i] += ob.radius * Math.cos(a); q[j] += ob.radius * Math.sin(a);
            ring.push(q);
          }
          poly3d(ctx, F, ring);
        }
      } else continue;
      counts.obstacles++;
    }
    // corridors (faint), legs (dashed), plans, trails, vehicles
    for (const v of (state.plan && state.plan.vehicles) || []) {
      ctx.strokeStyle = rgba(colourFor(v.id), 0.22);
      ctx.lineWidth = 1;
      for (const polyt of v.corridor || []) {
        const b = corridorBox(polyt, bounds);
        if (b) for (const e of boxEdges(b.lo, b.hi)) poly3d(ctx, F, e);
      }
    }
    const m = state.missions.get(state.selectedId);
    const legs = (m && m.metrics && m.metrics.execution && m.metrics.execution.legs) || {};
    ctx.setLineDash([5, 4]);
    ctx.lineWidth = 1.5;
    for (const [vid, byPhase] of Object.entries(legs)) {
      for (const tr of Object.values(byPhase || {})) {
        const pts = tr ? samplePieces(tr) : [];
        if (pts.length > 1) { ctx.strokeStyle = colourFor(vid); poly3d(ctx, F, pts); }
      }
    }
    ctx.setLineDash([]);
    for (const tr of state.trajectories) {
      ctx.strokeStyle = colourFor(tr.id);
      ctx.lineWidth = 2.5;
      poly3d(ctx, F, tr.pts);
      // its shadow on the ground, to read the height
      ctx.strokeStyle = rgba(colourFor(tr.id), 0.25);
      ctx.lineWidth = 1;
      poly3d(ctx, F, tr.pts.map((p) => [p[0], p[1], bounds.min[2]]));
      counts.trajectories++;
    }
    ctx.setLineDash([2, 3]);
    for (const [id, tr] of state.trails) {
      if (tr.length < 2) continue;
      ctx.strokeStyle = shade(colourFor(id), 0.55);
      ctx.lineWidth = 2.5;
      poly3d(ctx, F, tr);
    }
    ctx.setLineDash([]);
    ctx.font = "bold 11px system-ui, sans-serif";
    for (const [id, {view: v}] of state.vehicles) {
      const p = v.position_enu_m;
      if (!Array.isArray(p)) continue;
      const [x, y] = F.P(p);
      const [gx, gy] = F.P([p[0], p[1], bounds.min[2]]);
      ctx.strokeStyle = "rgba(28, 36, 48, 0.5)";
      ctx.lineWidth = 1;
      ctx.beginPath(); ctx.moveTo(gx, gy); ctx.lineTo(x, y); ctx.stroke();  // its height
      ctx.beginPath();
      ctx.arc(x, y, 6, 0, 2 * Math.PI);
      ctx.fillStyle = v.link_state === "lost" ? "#9ca3af" : colourFor(id);
      ctx.fill();
      ctx.strokeStyle = "#ffffff"; ctx.lineWidth = 2; ctx.stroke();
      ctx.lineWidth = 3; ctx.strokeStyle = "rgba(255, 255, 255, 0.9)";
      ctx.strokeText(id, x + 9, y - 4);
      ctx.fillStyle = "#1c2430";
      ctx.fillText(id, x + 9, y - 4);
      counts.vehicles++;
    }
    return counts;
  }

  function setView3d(on) {
    V3.on = on;
    $("map-3d").hidden = !on;
    $("map-xz").hidden = on;
    $("view-side").setAttribute("aria-pressed", String(!on));
    $("view-3d").setAttribute("aria-pressed", String(on));
    $("xz-title").textContent = on ? "3-D view (drag to turn)" : "Side view (x–z)";
    $("xz-note").hidden = on;
    document.querySelector(".maps").classList.toggle("three", on);  // the 3-D view gets more room
    invalidate(true);
  }

  let staticCounts = {};
  function render() {
    const dirty = staticDirty;
    staticDirty = false;
    const sa = sharedScale();
    for (const name of Object.keys(VIEWS)) {
      const L = prepareCanvas(name, sa);
      if (dirty || staticDirty || !staticCounts[name]) {
        staticCounts[name] = drawStatic(L, name);
      }
      const ctx = L.canvas.getContext("2d");
      ctx.setTransform(1, 0, 0, 1, 0, 0);
      ctx.clearRect(0, 0, L.canvas.width, L.canvas.height);
      ctx.drawImage(L.statik, 0, 0);
      ctx.setTransform(L.dpr, 0, 0, L.dpr, 0, 0);
      const dyn = drawDynamic(ctx, L.frame);
      const ds = L.canvas.dataset;
      const c = staticCounts[name];
      ds.obstacles = c.obstacles;
      ds.corridors = c.corridors;
      ds.trajectories = c.trajectories;
      ds.legs = c.legs || 0;
      if (c.scale_m) ds.scaleM = c.scale_m;
      ds.vehicles = dyn.vehicles;
      ds.trailPoints = dyn.trailPoints;
      ds.missionId = state.selectedId || "";
      ds.drawCount = Number(ds.drawCount || 0) + 1;
    }
    staticDirty = false;
    if (V3.on) {
      const c3 = draw3d();
      const ds = $("map-3d").dataset;
      ds.trajectories = c3.trajectories;
      ds.vehicles = c3.vehicles;
      ds.obstacles = c3.obstacles;
      ds.az = V3.az.toFixed(3);
      ds.el = V3.el.toFixed(3);
      ds.drawCount = Number(ds.drawCount || 0) + 1;
    }
  }

  // ------------------------------------------------------------------ live stream + polling
  let es = null;
  let pollTimer = null;

  function schedulePoll() {
    clearTimeout(pollTimer);
    pollTimer = setTimeout(async () => {
      await Promise.all([refreshMissions(), refreshVehicles()]);
      schedulePoll();
    }, state.live ? 10000 : 2000);
  }

  function connectStream() {
    if (typeof EventSource === "undefined") { setConn("polling", "polling"); return; }
    if (es) { es.close(); es = null; }
    // EventSource cannot send a header: the token goes in the query (read only with
    // protect_reads; ignored otherwise)
    const t = token();
    es = new EventSource(t ? `v1/stream?access_token=${encodeURIComponent(t)}` : "v1/stream");
    es.onopen = () => {
      setConn("live", "live");
      refreshMissions();
      refreshVehicles();
      schedulePoll();
    };
    es.addEventListener("mission", (e) => {
      try { upsertMission(JSON.parse(e.data)); } catch (_) { /* ignore a bad event */ }
    });
    es.addEventListener("vehicle", (e) => {
      try { updateVehicle(JSON.parse(e.data)); } catch (_) { /* ignore a bad event */ }
    });
    // after a reconnect the server replays what was missed, or says it cannot: refetch
    es.addEventListener("reset", () => { refreshMissions(); refreshVehicles(); });
    es.onerror = () => {
      setConn("polling", "stream down — polling");
      schedulePoll();
      if (es.readyState === EventSource.CLOSED) {
        es = null;
        setTimeout(connectStream, 5000);
      }
    };
  }

  function selectNewestIfNone() {
    const first = [...state.missions.values()].sort(
      (a, b) => (b.created_at || 0) - (a.created_at || 0))[0];
    if (first && !state.selectedId) selectMission(first.id);
  }

  // ------------------------------------------------------------------ start
  function start() {
    const tok = $("api-token");
    try { tok.value = localStorage.getItem(TOKEN_KEY) || ""; } catch (_) { /* private mode */ }
    let reconnect = null;
    tok.addEventListener("input", () => {
      try { localStorage.setItem(TOKEN_KEY, tok.value.trim()); } catch (_) { /* ignore */ }
      clearTimeout(reconnect);  // a new token: reconnect the stream with it, and refetch
      reconnect = setTimeout(() => {
        if (es) { es.close(); es = null; }
        connectStream();
        refreshMissions().then(selectNewestIfNone);
        refreshVehicles();
      }, 400);
    });
    $("submit-form").addEventListener("submit", submitMission);
    $("execute-btn").addEventListener("click", executeSelected);
    $("abort-btn").addEventListener("click", abortSelected);
    $("return-btn").addEventListener("click", () => recallSelected("return"));
    $("land-btn").addEventListener("click", () => recallSelected("land"));
    $("vehicles").addEventListener("click", (e) => {  // the rows are redrawn: delegate
      const b = e.target.closest("button[data-cmd]");
      if (b && !b.disabled) commandVehicle(b.dataset.vehicle, b.dataset.cmd);
    });
    $("alarm-ack").addEventListener("click", ackAlarm);
    $("view-side").addEventListener("click", () => setView3d(false));
    $("view-3d").addEventListener("click", () => setView3d(true));
    const c3 = $("map-3d");
    c3.addEventListener("pointerdown", (e) => {
      V3.drag = [e.clientX, e.clientY, V3.az, V3.el];
      c3.setPointerCapture(e.pointerId);
    });
    c3.addEventListener("pointermove", (e) => {
      if (!V3.drag) return;
      const [x0, y0, az0, el0] = V3.drag;
      V3.az = az0 - (e.clientX - x0) * 0.01;
      V3.el = Math.max(0.05, Math.min(1.5, el0 + (e.clientY - y0) * 0.01));
      invalidate(false);
    });
    c3.addEventListener("pointerup", () => { V3.drag = null; });
    $("map-xy").addEventListener("mousemove", cursorReadout);
    $("map-xy").addEventListener("mouseleave", () => { $("cursor-readout").textContent = ""; });
    if (typeof ResizeObserver !== "undefined") {
      new ResizeObserver(() => invalidate(true)).observe($("map-xy").parentElement);
    }
    window.addEventListener("resize", () => invalidate(true));
    setInterval(() => {  // heartbeat ages and mission time keep counting between events
      renderVehicleTable();
      const m = state.selectedId && state.missions.get(state.selectedId);
      if (m) renderTimeline(m);
    }, 500);
    renderMissions();
    renderSelected();
    renderVehicleTable();
    invalidate(true);
    setConn("polling", "connecting…");
    refreshMissions().then(selectNewestIfNone);
    refreshVehicles();
    connectStream();
    schedulePoll();
  }

  window.corridorDashboard = {state};  // for debugging in the browser console
  start();
})();
