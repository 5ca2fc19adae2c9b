// sonoptic operator page: MJPEG panes, WebSocket controls + telemetry, measuring tool.
"use strict";

const params = new URLSearchParams(location.search);
const TOKEN = params.get("token") || sessionStorage.getItem("sonoptic_token") || "";
if (TOKEN) sessionStorage.setItem("sonoptic_token", TOKEN);
const PANES = ["camera1", "camera2", "sonar", "fused"];
const $ = (sel, el = document) => el.querySelector(sel);
const $$ = (sel, el = document) => Array.from(el.querySelectorAll(sel));

const state = { ws: null, status: null, settings: {}, tiltSensor: null, tilts: {}, tiltTargets: {},
  lightsOn: true, lightLevel: 0.7, recording: false, measure: {}, reqId: 0, retry: 0 };

function log(text, cls = "") {
  const el = $("#log");
  const line = document.createElement("div");
  line.className = cls;
  line.textContent = `${new Date().toISOString().slice(11, 19)} ${text}`;
  el.prepend(line);
  while (el.childNodes.length > 60) el.removeChild(el.lastChild);
}

function banner(text) {
  let b = $("#banner");
  if (!text) { if (b) b.remove(); return; }
  if (!b) { b = document.createElement("div"); b.id = "banner"; document.body.append(b); }
  b.textContent = text;
}

// ------------------------------------------------------------------ streams
// Each visible pane streams at the size it is shown (device pixels: the browser draws
// the frames 1:1); a hidden pane (another one enlarged, or the tab hidden) has no
// stream, so the server neither renders nor sends it.
const BOX_STEP = 1;
function paneBox(img) {
  const view = img.closest(".view");
  const r = view.getBoundingClientRect();
  if (document.hidden || view.offsetParent === null || r.width < 8 || r.height < 8) return null;
  const d = window.devicePixelRatio || 1;
  const snap = (v) => Math.max(16, Math.floor(v * d / BOX_STEP) * BOX_STEP);
  return [snap(r.width), snap(r.height)];
}
function streamUrl(pane, box) {
  return `/stream/${pane}?token=${encodeURIComponent(TOKEN)}&w=${box[0]}&h=${box[1]}&t=${Date.now()}`;
}
function refreshStreams() {
  for (const img of $$("img[data-stream]")) {
    const pane = img.dataset.stream;
    const box = paneBox(img);
    const key = box ? box.join("x") : "";
    if (key === (img.dataset.want || "")) continue;
    img.dataset.want = key;
    if (box) img.src = streamUrl(pane, box);
    else img.removeAttribute("src");  // ends the stream: nothing rendered or sent for it
  }
}
let refreshTimer = null;
function scheduleRefresh(ms = 250) {
  clearTimeout(refreshTimer);
  refreshTimer = setTimeout(refreshStreams, ms);
}
function startStreams() {
  for (const img of $$("img[data-stream]")) {
    img.onerror = () => {
      if (!img.dataset.want) return;  // stopped on purpose
      setTimeout(() => {
        const box = paneBox(img);
        if (box && img.dataset.want) { img.dataset.want = box.join("x"); img.src = streamUrl(img.dataset.stream, box); }
      }, 1000);
    };
  }
  refreshStreams();
  if (window.ResizeObserver) {
    // a pane that has no stream yet starts at once; a resize restarts after it settles
    const ro = new ResizeObserver(() => scheduleRefresh(
      $$("img[data-stream]").some((i) => !i.dataset.want && paneBox(i)) ? 0 : 250));
    for (const v of $$(".view")) ro.observe(v);
  }
  window.addEventListener("resize", () => scheduleRefresh());
  document.addEventListener("visibilitychange", () => scheduleRefresh(document.hidden ? 0 : 50));
}

// ------------------------------------------------------------------ websocket
function connect() {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${proto}://${location.host}/ws?token=${encodeURIComponent(TOKEN)}`);
  state.ws = ws;
  ws.onopen = () => {
    state.retry = 0;
    setChip($("#link"), "LINK OK", "ok");
    banner(null);
    log("control link up", "ok");
  };
  ws.onclose = (ev) => {
    setChip($("#link"), "LINK DOWN", "bad");
    banner("CONTROL LINK LOST — reconnecting…");
    if (state.ws === ws) {
      log(`control link closed (${ev.code}${ev.reason ? " " + ev.reason : ""})`, "err");
      const delay = Math.min(5000, 500 * 2 ** state.retry++);
      setTimeout(connect, delay);
    }
  };
  ws.onmessage = (ev) => {
    let msg;
    try { msg = JSON.parse(ev.data); } catch { return; }
    if (msg.type === "status") onStatus(msg);
    else if (msg.type === "reply") onReply(msg);
  };
}

function send(cmd) {
  if (!state.ws || state.ws.readyState !== WebSocket.OPEN) {
    log(`not sent (link down): ${cmd.cmd}`, "err");
    return false;
  }
  cmd.id = ++state.reqId;
  state.ws.send(JSON.stringify(cmd));
  return true;
}

function onReply(msg) {
  if (!msg.ok) { log(`${msg.cmd || "command"}: ${msg.error}`, "err"); return; }
  if (msg.cmd === "record" && msg.file) log(`recording ${msg.message_counts ? "saved" : "to"} ${msg.file}`, "ok");
  else if (msg.cmd === "snapshot") log(`snapshot ${msg.file}: ${msg.files.join(", ")}`, "ok");
  else if (msg.cmd === "marker") log(`marker saved ${msg.marker.label || ""}`, "ok");
}

// ------------------------------------------------------------------ status
function setChip(el, text, cls) { el.textContent = text; el.className = `chip ${cls}`; }
function fmtBytes(n) {
  if (n > 1e9) return (n / 1e9).toFixed(2) + " GB";
  if (n > 1e6) return (n / 1e6).toFixed(1) + " MB";
  return (n / 1e3).toFixed(0) + " kB";
}
function fmtTime(s) {
  const m = Math.floor(s / 60), r = Math.floor(s % 60);
  return `${String(m).padStart(2, "0")}:${String(r).padStart(2, "0")}`;
}

function onStatus(st) {
  state.status = st;
  const dev = st.devices;
  $("#clock").textContent = st.time.replace("T", " ").replace("+00:00", " UTC");
  setChip($("#mode"), dev.mode === "replay" ? "REPLAY" : "LIVE", dev.mode === "replay" ? "warn" : "ok");
  // devices
  const box = $("#devices");
  const chips = [];
  for (const [name, s] of Object.entries(dev.sensors)) {
    chips.push([name.toUpperCase(), s.connected ? "ok" : "bad",
      s.connected ? "connected" : `no frames for ${s.last_frame_age_s ?? "?"} s`]);
  }
  for (const li of dev.lights) {
    chips.push([`${li.name.toUpperCase()} ${li.on ? Math.round(li.intensity * 100) + "%" : "OFF"}`,
      li.on ? "ok" : "idle", "light"]);
  }
  for (const [name, deg] of Object.entries(dev.tilt_deg)) {
    chips.push([`${name} ${fmtDeg(deg)}`, "idle", "tilt (0° = horizontal)"]);
  }
  if (dev.error) chips.push([`SOURCE: ${dev.error}`, "bad", "capture error"]);
  if (st.render_error) chips.push([`RENDER: ${st.render_error}`, "bad", "render error"]);
  box.replaceChildren(...chips.map(([t, c, title]) => {
    const d = document.createElement("span"); d.className = `chip ${c}`; d.textContent = t;
    d.title = title; return d;
  }));
  // recording
  const rec = dev.recording;
  state.recording = !!rec;
  if (rec) {
    setChip($("#rec"), `● REC ${fmtTime(rec.elapsed_s)} ${fmtBytes(rec.size_bytes)}`, "recording");
    $("#rec-info").textContent = `${rec.file} · ${rec.messages} msgs · ${rec.markers} markers` +
      (rec.error ? ` · ERROR ${rec.error}` : "");
  } else {
    setChip($("#rec"), "● REC OFF", "idle");
  }
  const rb = $("#rec-btn");
  rb.textContent = rec ? "■ STOP" : "● REC";
  rb.classList.toggle("active", !!rec);
  // panes
  for (const p of PANES) {
    const ps = st.panes[p];
    const fig = $(`.pane[data-pane="${p}"]`);
    fig.classList.toggle("dead", !ps.live && ps.watched !== false);
    $(".nosignal", fig).textContent = ps.error && !ps.live ? ps.error : "NO SIGNAL";
    const m = st.metrics[p] || {};
    let figs = `${ps.fps.toFixed(1)} fps · ${ps.latency_ms == null ? "–" : ps.latency_ms.toFixed(0)} ms`;
    if (m.uiqm != null) figs += ` · UIQM ${m.uiqm.toFixed(2)} · UCIQE ${m.uciqe.toFixed(3)}`;
    if ("cnr" in m) figs += ` · CNR ${m.cnr == null ? "–" : m.cnr.toFixed(2)}`;
    if (ps.width) figs += ` · ${ps.width}×${ps.height}`;
    const ss = st.settings;
    const enh = p.startsWith("camera") ? (ss.enhance_camera ? ` · ENH ${ss.camera_preset}` : " · RAW") :
      p === "sonar" ? (ss.enhance_sonar ? ` · ENH ${ss.sonar_preset}` : " · RAW") : "";
    // the state first (it must not be cut off), then the figures
    const el = $("[data-figs]", fig);
    el.textContent = (enh ? enh.slice(3) + " · " : "") + (ps.note ? ps.note + " · " : "") + figs;
    el.title = el.textContent;  // the whole line on hover when the pane is narrow
  }
  // lights & tilt controls follow the devices (unless the user is dragging)
  if (dev.lights.length) {
    state.lightsOn = dev.lights[0].on;
    state.lightLevel = dev.lights[0].intensity;
    const t = $("#lights-toggle");
    t.textContent = state.lightsOn ? "ON" : "OFF";
    t.classList.toggle("on", state.lightsOn);
    if (document.activeElement !== $("#lights-level")) $("#lights-level").value = Math.round(state.lightLevel * 100);
    $("#lights-value").textContent = `${Math.round(state.lightLevel * 100)} %`;
  }
  buildTilts(dev.tilt_deg);
  if (st.sonar_max_range_m) {
    const r = $('input[data-setting="range_m"]');
    r.max = Math.ceil(st.sonar_max_range_m * 2) / 2;
  }
  syncSettings(st.settings);
  // replay
  if (dev.replay) {
    $("#replay-box").hidden = false;
    const r = dev.replay;
    const pos = $("#replay-pos");
    pos.max = r.duration_s;
    if (document.activeElement !== pos) pos.value = r.position_s;
    $("#replay-time").textContent = `${r.position_s.toFixed(1)}/${r.duration_s.toFixed(1)} s`;
    $("#play-btn").textContent = r.paused ? "▶" : "❚❚";
  }
  state.fan = st.fan;
}

function buildTilts(tilts) {
  const box = $("#tilts");
  const names = Object.keys(tilts);
  if (!state.tiltSensor && names.length) state.tiltSensor = names[0];
  if (box.childElementCount !== names.length) {
    box.replaceChildren(...names.map((n) => {
      const row = document.createElement("div");
      row.className = "row tilt"; row.dataset.sensor = n;
      row.innerHTML = `<span class="name"></span><input type="range" min="-45" max="45" step="1">` +
        `<span class="mono val"></span><button class="small" title="centre (C)">0°</button>`;
      $(".name", row).textContent = n;
      const input = $("input", row);
      input.addEventListener("input", () => { $(".val", row).textContent = fmtDeg(Number(input.value)); });
      input.addEventListener("change", () => { selectTilt(n); tiltTo(n, Number(input.value)); });
      $("button", row).addEventListener("click", () => { selectTilt(n); tiltTo(n, 0); });
      row.addEventListener("click", () => selectTilt(n));
      return row;
    }));
  }
  for (const row of $$(".tilt", box)) {
    const n = row.dataset.sensor, input = $("input", row);
    state.tilts[n] = tilts[n];
    // a commanded tilt the servo has reached is no longer needed as the reference
    if (n in state.tiltTargets && Math.abs(tilts[n] - state.tiltTargets[n]) < 0.5) delete state.tiltTargets[n];
    row.classList.toggle("selected", n === state.tiltSensor);
    if (document.activeElement !== input) {
      input.value = tilts[n];
      $(".val", row).textContent = fmtDeg(tilts[n]);
    }
  }
}
function fmtDeg(d) { return `${d > 0 ? "+" : ""}${d.toFixed(0)}°`; }
function selectTilt(n) { state.tiltSensor = n; for (const r of $$(".tilt")) r.classList.toggle("selected", r.dataset.sensor === n); }

// ------------------------------------------------------------------ settings
function syncSettings(s) {
  state.settings = s;
  // show the sliders of the selected presets only
  const presets = state.status && state.status.presets;
  if (presets) {
    for (const [grp, key] of [["camera", "camera_preset"], ["sonar", "sonar_preset"]]) {
      const pr = presets[grp][s[key]];
      for (const row of $$(`[data-group="${grp}"]`))
        row.hidden = !pr || !pr.controls.includes(row.dataset.control);
    }
    // the fixed gray-world strength is used only when "auto" is off
    const gw = $('[data-control="gray_world_strength"]');
    if (gw && s.gray_world_auto && gw.dataset.group === "camera" && presets.camera[s.camera_preset]
        && presets.camera[s.camera_preset].controls.includes("gray_world_auto")) gw.hidden = true;
  }
  for (const el of $$("[data-setting]")) {
    const k = el.dataset.setting;
    if (!(k in s) || document.activeElement === el) continue;
    if (el.type === "checkbox") el.checked = s[k];
    else el.value = s[k];
    const v = $(`[data-val="${k}"]`);
    let shown = s[k];
    if (k === "range_m" && state.status && state.status.sonar_max_range_m)
      shown = Math.min(shown, state.status.sonar_max_range_m);
    if (v) v.textContent = typeof shown === "number" ? String(+shown.toFixed(2)) + (k === "range_m" ? " m" : "") : shown;
  }
}
function bindSettings() {
  const cm = $('select[data-setting="colormap"]');
  for (const name of ["inferno", "magma", "viridis", "cividis", "turbo", "hot", "bone", "ocean", "deepgreen", "jet", "gray"]) {
    const o = document.createElement("option"); o.value = o.textContent = name; cm.append(o);
  }
  for (const el of $$("[data-setting]")) {
    const k = el.dataset.setting;
    const push = () => {
      let v = el.type === "checkbox" ? el.checked :
        el.type === "range" || "num" in el.dataset ? Number(el.value) : el.value;
      send({ cmd: "settings", values: { [k]: v } });
    };
    el.addEventListener("change", push);
    if (el.type === "range") el.addEventListener("input", () => {
      const v = $(`[data-val="${k}"]`); if (v) v.textContent = el.value;
    });
  }
}

// ------------------------------------------------------------------ actions
function lights(on, level) {
  const cmd = { cmd: "lights" };
  if (on !== undefined) cmd.on = on;
  if (level !== undefined) cmd.intensity = Math.max(0, Math.min(1, Math.round(level * 100) / 100));
  send(cmd);
}
// steps count from the last commanded tilt while the servo (or the status) has not caught
// up with it: two quick presses go two steps, a press after a slider move starts from it
function tiltTo(n, deg) {
  state.tiltTargets[n] = deg;
  send({ cmd: "tilt", sensor: n, deg });
}
function tiltBy(delta) {
  const n = state.tiltSensor; if (!n) return;
  const from = n in state.tiltTargets ? state.tiltTargets[n] : (state.tilts[n] || 0);
  tiltTo(n, Math.max(-45, Math.min(45, Math.round(from + delta))));
}
function record() {
  if (state.recording) send({ cmd: "record", action: "stop" });
  else {
    const name = $("#rec-name").value.trim();
    send(name ? { cmd: "record", action: "start", name } : { cmd: "record", action: "start" });
  }
}
function marker(extra = {}) {
  send({ cmd: "marker", label: $("#marker-label").value.trim(), ...extra });
}
function enlarge(pane) {
  const grid = $("#panes");
  const fig = pane && $(`.pane[data-pane="${pane}"]`);
  const already = fig && fig.classList.contains("big");
  for (const f of $$(".pane")) f.classList.remove("big");
  if (!fig || already) grid.classList.remove("single");
  else { fig.classList.add("big"); grid.classList.add("single"); }
  scheduleRefresh(0);  // hidden panes stop streaming, the big one streams larger
}

function bindActions() {
  $("#lights-toggle").addEventListener("click", () => lights(!state.lightsOn));
  $("#lights-dim").addEventListener("click", () => lights(undefined, state.lightLevel - 0.1));
  $("#lights-bright").addEventListener("click", () => lights(undefined, state.lightLevel + 0.1));
  $("#lights-level").addEventListener("change", (e) => lights(undefined, Number(e.target.value) / 100));
  $("#rec-btn").addEventListener("click", record);
  $("#snap-btn").addEventListener("click", () => send({ cmd: "snapshot" }));
  $("#marker-btn").addEventListener("click", () => marker());
  $("#help-btn").addEventListener("click", () => { $("#help").hidden = false; });
  $("#help-close").addEventListener("click", () => { $("#help").hidden = true; });
  for (const fig of $$(".pane")) $(".enlarge", fig).addEventListener("click", () => enlarge(fig.dataset.pane));
  $("#play-btn").addEventListener("click", () => {
    const r = state.status && state.status.devices.replay;
    send({ cmd: "replay", action: r && !r.paused ? "pause" : "play" });
  });
  $("#replay-pos").addEventListener("change", (e) => send({ cmd: "replay", action: "seek", position_s: Number(e.target.value) }));
  $("#replay-speed").addEventListener("change", (e) => send({ cmd: "replay", action: "speed", speed: Number(e.target.value) }));
  document.addEventListener("keydown", (e) => {
    if (e.target.matches("input[type=text], select") || e.ctrlKey || e.metaKey || e.altKey) return;
    const k = e.key;
    const acts = {
      l: () => lights(!state.lightsOn), L: () => lights(!state.lightsOn),
      "[": () => lights(undefined, state.lightLevel - 0.1), "]": () => lights(undefined, state.lightLevel + 0.1),
      ArrowUp: () => tiltBy(5), ArrowDown: () => tiltBy(-5),
      c: () => state.tiltSensor && tiltTo(state.tiltSensor, 0),
      t: () => { const n = Object.keys(state.tilts); selectTilt(n[(n.indexOf(state.tiltSensor) + 1) % n.length]); },
      r: record, p: () => send({ cmd: "snapshot" }), m: () => marker(),
      e: () => send({ cmd: "settings", values: { enhance_camera: !state.settings.enhance_camera } }),
      1: () => enlarge("camera1"), 2: () => enlarge("camera2"), 3: () => enlarge("sonar"), 4: () => enlarge("fused"),
      Escape: () => { enlarge(null); $("#help").hidden = true; }, "?": () => { $("#help").hidden = false; },
      " ": () => $("#play-btn").click(),
    };
    const f = acts[k] || acts[k.toLowerCase && k.toLowerCase()];
    if (f) { e.preventDefault(); f(); }
  });
}

// ------------------------------------------------------------------ measuring tool
function fanPoint(view, ev) {
  const img = $("img", view), fan = state.fan;
  if (!fan || !img.naturalWidth) return null;
  const pane = view.closest(".pane").dataset.pane;
  if (pane === "fused" && state.settings.fusion_view !== "fan") return null;
  const r = img.getBoundingClientRect();
  // object-fit: scale-down (frames come at the shown size and are drawn 1:1)
  const scale = Math.min(1, r.width / img.naturalWidth, r.height / img.naturalHeight);
  const w = img.naturalWidth * scale, h = img.naturalHeight * scale;
  const ox = r.left + (r.width - w) / 2, oy = r.top + (r.height - h) / 2;
  const u = (ev.clientX - ox) / scale * (fan.width / img.naturalWidth);
  const v = (ev.clientY - oy) / scale * (fan.height / img.naturalHeight);
  const x = fan.x0_m + u * fan.metres_per_pixel, y = fan.ytop_m - v * fan.metres_per_pixel;
  const bearing = Math.atan2(x, y) * 180 / Math.PI, range = Math.hypot(x, y);
  const inside = bearing >= fan.bearing_edges_deg[0] && bearing <= fan.bearing_edges_deg[1] &&
    range >= fan.range_edges_m[0] && range <= fan.range_edges_m[1];
  return { x, y, bearing, range, inside, sx: ev.clientX - r.left, sy: ev.clientY - r.top };
}
function drawMeasure(view) {
  const c = $("canvas", view), m = state.measure[view.closest(".pane").dataset.pane] || [];
  c.width = c.clientWidth; c.height = c.clientHeight;
  const g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  g.strokeStyle = "#3fb6ff"; g.fillStyle = "#3fb6ff"; g.lineWidth = 2;
  for (const p of m) { g.beginPath(); g.arc(p.sx, p.sy, 4, 0, 2 * Math.PI); g.fill(); }
  if (m.length === 2) { g.beginPath(); g.moveTo(m[0].sx, m[0].sy); g.lineTo(m[1].sx, m[1].sy); g.stroke(); }
}
function bindMeasure() {
  for (const view of $$(".view.measurable")) {
    const out = $(".readout", view), pane = view.closest(".pane").dataset.pane;
    const text = () => {
      const m = state.measure[pane] || [];
      if (m.length === 2) {
        const d = Math.hypot(m[0].x - m[1].x, m[0].y - m[1].y);
        return ` · distance ${d.toFixed(2)} m`;
      }
      return m.length === 1 ? " · click the second point" : "";
    };
    view.addEventListener("mousemove", (ev) => {
      const p = fanPoint(view, ev);
      out.textContent = p && p.inside ? `bearing ${p.bearing >= 0 ? "+" : ""}${p.bearing.toFixed(1)}° · range ${p.range.toFixed(2)} m${text()}` : text().slice(3);
    });
    view.addEventListener("mouseleave", () => { out.textContent = text().slice(3); });
    view.addEventListener("click", (ev) => {
      const p = fanPoint(view, ev);
      if (!p || !p.inside) return;
      if (ev.shiftKey) { marker({ pane, bearing_deg: p.bearing, range_m: p.range }); return; }
      let m = state.measure[pane] || [];
      m = m.length >= 2 ? [p] : [...m, p];
      state.measure[pane] = m;
      drawMeasure(view);
      out.textContent = `bearing ${p.bearing.toFixed(1)}° · range ${p.range.toFixed(2)} m${text()}`;
    });
    view.addEventListener("contextmenu", (ev) => { ev.preventDefault(); state.measure[pane] = []; drawMeasure(view); out.textContent = ""; });
  }
}

if (!TOKEN && !document.cookie.includes("sonoptic_token")) log("no token in the URL; using the page cookie");
if (TOKEN) history.replaceState(null, "", location.pathname);
bindSettings();
bindActions();
bindMeasure();
startStreams();
connect();
