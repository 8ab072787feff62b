// The dashboard page: one WebSocket to the dashboard server, which pushes the daemon's
// telemetry (already thinned for display), status and reachability, and carries the operator's
// requests. Plots are redrawn at most once per animation frame, whatever the telemetry rate.
"use strict";

const MAX_WINDOW_S = 60;  // the longest window kept; the window select shows part of it
const DRAWS_KEPT = 5000;

// What was drawn, read by the tests and bench/dashboard.py: per draw, the newest sample's
// sequence number and loop time, the time axis shown, and when it was drawn (ms since the Unix epoch).
const page = { draws: [], epoch: null, frames: 0, state: null, reachable: false, socketOpen: false };
window.ufmd = page;

const $ = (id) => document.getElementById(id);
let hello = null;
let socket = null;
let nextId = 1;
const waiting = new Map();
let buffers = null;
let charts = [];
let dirty = false;
let newest = null;  // the last samples frame
let windowS = 10;

function connect() {
  socket = new WebSocket(`ws://${location.host}/ws`);
  socket.onopen = () => { page.socketOpen = true; };
  socket.onmessage = (event) => handle(JSON.parse(event.data));
  socket.onclose = () => {
    page.socketOpen = false;
    showLink(false, "the dashboard server is not reachable");
    for (const [, done] of waiting) done({ error: "the dashboard server went away" });
    waiting.clear();
    setTimeout(connect, 1000);
  };
}

function handle(message) {
  switch (message.type) {
    case "hello": return setUp(message);
    case "link": return showLink(message.reachable, message.detail);
    case "status": return showStatus(message.status);
    case "samples": return addSamples(message);
    case "reply": {
      const done = waiting.get(message.id);
      waiting.delete(message.id);
      if (done) done(message);
    }
  }
}

function setUp(message) {
  hello = message;
  $("rig").textContent = message.rig + (message.endpoints.length ? ` at ${message.endpoints.join(", ")}` : "");
  $("version").textContent = message.version;
  $("operate").hidden = message.read_only;
  $("read-only").hidden = !message.read_only;
  if (charts.length === 0) {
    windowS = message.window_s;
    const select = $("window");
    if (![...select.options].some((o) => Number(o.value) === windowS)) select.add(new Option(`${windowS} s`, windowS));
    select.value = String(windowS);
    makeCharts(message.series);
  }
}

function emptyBuffers(series) {
  const b = { t: [] };
  for (const s of series) b[s.key] = [];
  return b;
}

function makeCharts(series) {
  buffers = emptyBuffers(series);
  const plots = [...new Set(series.map((s) => s.plot))];
  const colours = ["#888888", "#1f77b4", "#d62728", "#2ca02c", "#9467bd"];
  charts = plots.map((plot) => {
    const own = series.filter((s) => s.plot === plot);
    const opts = {
      width: $(`plot-${plot}`).clientWidth || 800,
      height: 170,
      scales: { x: { time: false, range: (u, min, max) => [max - windowS, max] } },
      legend: { live: false },
      axes: [{ label: "loop time (s)" }, { label: own[0].unit, size: 60 }],
      series: [{ label: "t (s)" }, ...own.map((s) => ({
        label: `${s.label} (${s.unit})`, stroke: colours[series.indexOf(s)], width: 1.5,
        dash: s.key === "r" ? [6, 4] : undefined,
      }))],
      hooks: plot === "angle" ? { draw: [recordDraw] } : {},
    };
    const chart = new uPlot(opts, [buffers.t, ...own.map((s) => buffers[s.key])], $(`plot-${plot}`));
    chart.keys = own.map((s) => s.key);
    return chart;
  });
  requestAnimationFrame(redraw);
}

function recordDraw(u) {
  if (!newest) return;
  page.draws.push({ seq: newest.seq_last, t: newest.t_last, epoch: newest.epoch, x: [u.scales.x.min, u.scales.x.max],
                    at_ms: performance.timeOrigin + performance.now() });
  if (page.draws.length > DRAWS_KEPT) page.draws.splice(0, page.draws.length - DRAWS_KEPT);
}

function addSamples(frame) {
  if (!buffers) return;
  if (frame.epoch !== page.epoch) {  // another run of the daemon: its loop time starts again
    buffers = emptyBuffers(hello.series);
    page.epoch = frame.epoch;
  }
  for (const key of Object.keys(buffers)) buffers[key].push(...frame[key]);
  const excess = buffers.t.findIndex((t) => t >= frame.t_last - MAX_WINDOW_S);
  if (excess > 1000) for (const key of Object.keys(buffers)) buffers[key].splice(0, excess);
  newest = frame;
  page.frames += 1;
  dirty = true;
  $("received").textContent = frame.received;
  $("lost").textContent = frame.lost;
  showState(hello.states[frame.state] || String(frame.state), frame.fault);
}

function redraw() {
  if (dirty && page.reachable) {
    dirty = false;
    for (const chart of charts) chart.setData([buffers.t, ...chart.keys.map((k) => buffers[k])]);
    $("plot-time").textContent = `t = ${newest.t_last.toFixed(2)} s`;
  }
  requestAnimationFrame(redraw);
}

function showLink(reachable, detail) {
  if (reachable && !page.reachable) {  // a daemon found (again): answers and edits were for the last one
    for (const id of ["gains-result", "cmd-result"]) showResult($(id), true, "");
    delete $("gains-form").dataset.edited;
  }
  page.reachable = reachable;
  const link = $("link");
  link.className = `link ${reachable ? "up" : "down"}`;
  link.textContent = reachable ? detail : `daemon not reachable: ${detail}`;
  if (!reachable) {
    const banner = $("banner");
    banner.className = "banner unreachable";
    $("state").textContent = "daemon not reachable";
    $("fault").textContent = detail;
    page.state = null;
  }
}

function showState(state, fault) {
  if (!page.reachable) return;
  page.state = state;
  $("banner").className = `banner ${state}`;
  $("state").textContent = state;
  $("fault").textContent = fault ? `fault: ${fault}` : "";
}

const us = (value) => (value === null || value === undefined ? "-" : `${value.toFixed(1)} us`);
const gainsText = (g) => `Kp=${g.kp} Ki=${g.ki} Kd=${g.kd}`;

function showStatus(status) {
  showState(status.state, status.fault);
  const loop = status.loop;
  $("wake-p99").textContent = us(loop.wake_p99_us);
  $("compute-p99").textContent = us(loop.compute_p99_us);
  $("overruns").textContent = loop.overruns;
  $("missed-periods").textContent = loop.missed_periods;
  $("misses").textContent = loop.misses;
  $("reference").textContent = status.reference;
  $("rt").textContent = status.rt;
  $("active-gains").textContent = gainsText(status.gains);
  $("revision").textContent = status.gains_revision;
  $("gains-cycle").textContent = status.gains_since_cycle;
  $("gains-origin").textContent = status.gains_origin || "";
  const form = $("gains-form");
  if (!form.contains(document.activeElement) && !form.dataset.edited) {
    for (const k of ["kp", "ki", "kd"]) $(`gains-${k}`).value = status.gains[k];
  }
}

function ask(request) {
  return new Promise((resolve) => {
    if (!socket || socket.readyState !== WebSocket.OPEN) {
      resolve({ error: "the dashboard server is not reachable" });
      return;
    }
    const id = nextId++;
    waiting.set(id, resolve);
    socket.send(JSON.stringify({ id, ...request }));
  });
}

function showResult(element, ok, text) {
  element.className = `result ${ok ? "ok" : "refused"}`;
  element.textContent = text;
}

function gainsReply(reply) {
  const result = $("gains-result");
  if (reply.error) return showResult(result, false, `not applied: ${reply.error}`);
  const a = reply.answer;
  if (!a.ok) return showResult(result, false, `rejected: ${a.reason}`);
  const what = a.reset ? "reset to the configured gains" : "accepted";
  const warning = a.warning ? `; warning: ${a.warning}` : "";
  showResult(result, true, `${what}: ${gainsText(a.gains)} from cycle ${a.cycle} (revision ${a.revision})` +
             (a.prediction ? `; ${a.prediction}` : "") + warning);
  delete $("gains-form").dataset.edited;
}

function commandReply(name, reply) {
  const result = $("cmd-result");
  if (reply.error) return showResult(result, false, `${name} not sent: ${reply.error}`);
  const a = reply.answer;
  const text = a.detail || a.reason || "";
  showResult(result, a.ok, `${a.ok ? "ok" : "refused"}: ${text} (state ${a.state || "?"})`);
}

$("gains-form").addEventListener("input", () => { $("gains-form").dataset.edited = "1"; });
$("gains-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const values = Object.fromEntries(["kp", "ki", "kd"].map((k) => [k, $(`gains-${k}`).value]));
  gainsReply(await ask({ op: "gains_set", ...values }));
});
$("gains-reset").addEventListener("click", async () => gainsReply(await ask({ op: "gains_reset" })));
for (const button of document.querySelectorAll("button[data-cmd]")) {
  button.addEventListener("click", async () => {
    const name = button.dataset.cmd;
    if (name === "stop" && !confirm("Stop ends the daemon (output safe). Stop it?")) return;
    commandReply(name, await ask({ op: "cmd", name }));
  });
}
$("reference-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const args = { kind: $("ref-kind").value };
  for (const k of ["amplitude_rad", "start_s", "period_s", "frequency_hz", "offset_rad"]) {
    if ($(`ref-${k}`).value !== "") args[k] = $(`ref-${k}`).value;
  }
  commandReply("reference", await ask({ op: "cmd", name: "reference", args }));
});
$("window").addEventListener("change", () => { windowS = Number($("window").value); dirty = true; });
window.addEventListener("resize", () => {
  for (const chart of charts) chart.setSize({ width: chart.root.parentElement.clientWidth, height: 170 });
});

connect();
