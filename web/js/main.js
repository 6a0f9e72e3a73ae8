/** The cockpit page: wires the WebSocket, the REST API and the panels, and draws from requestAnimationFrame
 * with the newest frame only (frames that arrive faster than the screen draws are dropped, never queued). */

import { api, clientName } from "./api.js";
import { Link } from "./link.js";
import { History } from "./history.js";
import { Traces } from "./traces.js";
import { Instruments } from "./instruments.js";
import { Drive } from "./drive.js";
import { DriverSim } from "./driversim.js";
import { Faults } from "./faults.js";
import { Tuning } from "./tuning.js";
import { Snapshots } from "./snapshots.js";
import { CanMonitor } from "./can.js";
import { VehicleNetwork } from "./vehicle_can.js";
import { Replay, Runs } from "./runs.js";
import { Viewers } from "./viewers.js";
import { Layout } from "./layout.js";
import { PerfStats } from "./perf.js";
import { act, toast } from "./notify.js";
import { fixed } from "./format.js";

const RATE_KEY = "hilbench.frame_rate";
const STATE_POLL_MS = 500;
const PANEL_POLL_MS = 1000;
const $ = (id) => document.getElementById(id);

const perf = new PerfStats();
const history = new History();
const traces = new Traces($("charts"), history);
const link = new Link(Number(localStorage.getItem(RATE_KEY) || 50));
const instruments = new Instruments();
const drive = new Drive(link, {
  onInput: (t) => perf.input(t),
  onMessage: (text, isError) => {
    $("drive-message").textContent = text;
    $("drive-message").classList.toggle("error", Boolean(isError));
    if (isError) toast(text);
  },
});
const driverSim = new DriverSim();
const faults = new Faults();
const tuning = new Tuning();
const snapshots = new Snapshots();
const can = new CanMonitor();
const vehicle = new VehicleNetwork();
const replay = new Replay();
const runs = new Runs(replay, () => traces.charts.flat());
const viewers = new Viewers();
const layout = new Layout((tab) => refreshPanel(tab));

let state = null; // the newest GET /api/state
let runId = null;
let runRow = null; // the live run as the registry has it (its spec names the truck)
const lineage = new Set(); // the runs the traces hold: a run and the branches restored from them
let trucks = [];
let drawnSeq = -1;
let drawnReplayS = null;
let access = "offline";

// --- panels that ask the server ---------------------------------------------------------------------------
const PANELS = { faults, tuning, snapshots, can, vehicle, runs };
const due = new Set();

function refreshPanel(name) {
  if (!PANELS[name] || due.has(name)) return;
  due.add(name);
  setTimeout(() => {
    due.delete(name);
    PANELS[name].refresh().then(applyAccess, () => {});
  }, 50);
}

setInterval(() => {
  for (const name of ["faults", "can", "vehicle", "runs"]) if (layout.isShown(name) && link.status === "open") refreshPanel(name);
}, PANEL_POLL_MS);

// --- frames and events ------------------------------------------------------------------------------------
link.addEventListener("frame", (e) => {
  const frame = e.detail;
  if (frame.run_id !== runId) runChanged(frame);
  if (frame.run_id) history.push(frame.t, frame.values);
  if (frame.events.length) onEvents(frame.events);
});

function runChanged(frame) {
  const previous = runId;
  runId = frame.run_id;
  runRow = null;
  if (previous && !runId) {
    api("GET", `/runs/${previous}`).then((row) => driverSim.showFinished(row), () => {});
  }
  if (runId) {
    if (lineage.has(frame.state.branch_of)) { // a restore: the trace goes back, and on from there
      history.truncateAfter(frame.t);
      traces.truncateAfter(frame.t);
    } else {
      history.reset(Object.keys(frame.values));
      traces.clearMarkers();
      lineage.clear();
    }
    lineage.add(runId);
    api("GET", `/runs/${runId}`).then((row) => {
      runRow = row;
      drive.setTruck(truckOf(row));
    }, () => {});
    api("GET", "/signals").then((signals) => traces.setCatalogue(signals), () => {});
  }
  for (const name of Object.keys(PANELS)) refreshPanel(name);
}

function truckOf(row) {
  const profile = driverSim.profiles.find((p) => `profile:${p.name}` === row.source);
  const name = row.spec.truck ?? profile?.truck ?? row.truck;
  return trucks.find((t) => t.name === name) ?? trucks.find((t) => t.name.endsWith(`/${row.truck}.vecto`)) ??
    trucks[0] ?? { gears: 12, engine_brake_stages: 3 };
}

function onEvents(events) {
  traces.addMarkers(events);
  for (const e of events) {
    if (e.kind.startsWith("fault") || e.kind.startsWith("dtc")) refreshPanel("faults");
    if (e.kind === "param") refreshPanel("tuning");
    if (e.kind === "snapshot" || e.kind === "restore") refreshPanel("snapshots");
    if (e.kind === "lease" && e.name === "expired") toast(`The control lease lapsed (${e.detail}): pedal released`, false);
  }
}

// --- drawing ----------------------------------------------------------------------------------------------
function showFrame(frame, replaying = false) {
  const live = Boolean(frame.run_id) || replaying;
  const values = live ? frame.values : null;
  const st = live ? frame.state : null;
  $("sim-time").textContent = live ? `${fixed(frame.t, 2)} s` : "—";
  instruments.show(values, st, frame.t);
  if (!replaying) {
    drive.show(values, st);
    driverSim.show(frame);
    snapshots.showRun(frame.run_id ? { run_id: frame.run_id, branch_of: frame.state.branch_of } : null);
    const label = frame.run_id ? `${frame.state.source} · ${frame.state.truck} · ${frame.status}` : frame.status ?? "";
    if ($("run-label").textContent !== label) $("run-label").textContent = label;
    $("run-pause").textContent = frame.status === "paused" ? "Resume" : "Pause";
  }
}

function animate(now) {
  const start = performance.now();
  drive.pollGamepad();
  let drew = false;
  if (replay.active) {
    replay.tick(now);
    if (replay.position !== drawnReplayS) {
      drawnReplayS = replay.position;
      showFrame(replay.frame(), true);
      traces.invalidate();
      drew = true;
    }
    traces.draw(replay.position);
  } else {
    drawnReplayS = null;
    const frame = link.frame;
    if (frame && frame.seq !== drawnSeq) {
      drawnSeq = frame.seq;
      showFrame(frame);
      drew = true;
    }
    traces.draw();
  }
  perf.frame(start, performance.now(), drew);
  requestAnimationFrame(animate);
}

// --- the state poll: lease, timing, viewers, compile progress ---------------------------------------------
async function pollState() {
  try {
    state = await api("GET", "/state");
  } catch {
    state = null;
  }
  const rate = state?.timing?.real_time_factor;
  $("rtf").textContent = rate == null ? "—" : `×${fixed(rate, 2)}`;
  $("rtf-target").textContent = state?.mode === "realtime" ? `target ×${fixed(state.rate, 2)}` : state?.mode ?? "";
  instruments.showRate(rate);
  viewers.show(state?.viewers);
  for (const [id, value] of [["run-mode", state?.mode], ["run-rate", state?.rate]]) {
    if (value != null && value !== "paused" && document.activeElement !== $(id)) $(id).value = String(value);
  }
  applyAccess();
}

/** Who this page is: in control (it holds the lease), free to take it, a viewer, or offline. */
function applyAccess() {
  const holder = state?.lease?.holder ?? null;
  const connected = link.status === "open" && state !== null;
  access = !connected ? "offline" : state.lease.yours ? "control" : holder ? "viewer" : "free";
  const mayControl = access === "control" || access === "free";
  const running = Boolean(link.frame?.run_id);
  document.body.dataset.access = access;
  drive.setEnabled(mayControl && running && !replay.active);
  for (const node of document.querySelectorAll(".needs-control, #panel-tabs button:not([role=tab])")) {
    if (node.closest("#replay-bar") || node.classList.contains("view-only")) continue;
    node.disabled = !mayControl;
  }
  for (const id of ["run-pause", "run-step", "run-reset", "run-stop"]) $(id).disabled = !mayControl || !running;
  $("run-step").disabled ||= link.frame?.status !== "paused";
  $("release").disabled = access !== "control";
  const role = $("role");
  role.dataset.role = access;
  role.textContent = { control: "in control", free: "control free", viewer: "viewer (read-only)",
    offline: "offline" }[access];
  showBanner(holder);
}

function showBanner(holder) {
  const banner = $("banner");
  let text = "";
  let kind = "info";
  if (link.status !== "open") {
    text = "Disconnected from the bench: reconnecting by itself. The controls are released here, and the " +
      "server releases the pedal once the control lease lapses (10 s).";
    kind = "error";
  } else if (state?.error) {
    text = `The bench cannot record: ${state.error}`;
    kind = "error";
  } else if (state?.status === "compiling") {
    text = `The bench is compiling its kernels (${fixed(state.compile?.seconds ?? 0)} s so far); a start waits for them.`;
  } else if (access === "viewer") {
    text = `Viewer: client ${holder} holds control. This page only watches (read-only) until it releases ` +
      "control or has been silent for 10 s.";
  } else if (replay.active) {
    text = replay.pair ? `Comparison: instruments show run A (${replay.run.id}), traces both runs and A minus B. ` +
      `"Back to live" in Runs.` : `Replay of run ${replay.run.id}: instruments and traces show its recording. ` +
      `"Back to live" in Runs.`;
  }
  banner.hidden = !text;
  banner.dataset.kind = kind;
  if (banner.textContent !== text) banner.textContent = text;
}

link.addEventListener("status", (e) => {
  const badge = $("link-status");
  badge.dataset.state = e.detail;
  badge.textContent = { open: "connected", closed: "disconnected", connecting: "connecting…" }[e.detail];
  if (e.detail === "closed") drive.safeState();
  if (e.detail === "open") loadCatalogues();
  applyAccess();
});

// --- run control and the traces' toolbar ------------------------------------------------------------------
const post = (path, body) => act(() => api("POST", path, body));
$("run-start").addEventListener("click", () => driverSim.start());
$("run-pause").addEventListener("click", () => post(link.frame?.status === "paused" ? "/sim/resume" : "/sim/pause"));
$("run-step").addEventListener("click", () => post("/sim/step", { tasks: Number($("step-tasks").value) }));
$("run-reset").addEventListener("click", () => post("/sim/reset"));
$("run-stop").addEventListener("click", () => post("/sim/stop"));
$("release").addEventListener("click", () => post("/sim/release").then(pollState));
const setMode = () => post("/sim/mode", { mode: $("run-mode").value,
  rate: $("run-mode").value === "realtime" ? Number($("run-rate").value) : null });
$("run-mode").addEventListener("change", setMode);
$("run-rate").addEventListener("change", setMode);
document.addEventListener("keydown", (e) => {
  if ((e.key === "p" || e.key === "P") && !e.ctrlKey && !e.metaKey && !e.altKey &&
      !["INPUT", "SELECT", "TEXTAREA"].includes(e.target.tagName) && access !== "viewer" && link.frame?.run_id) {
    $("run-pause").click();
  }
});
for (const id of ["run-start", "run-mode", "run-rate", "step-tasks", "start-run", "fault-add", "snapshot-take",
  "dtcs-clear"]) $(id).classList.add("needs-control");

$("trace-window").addEventListener("change", (e) => traces.setWindow(Number(e.target.value)));
$("trace-pause").addEventListener("click", (e) => {
  const paused = e.target.getAttribute("aria-pressed") !== "true";
  e.target.setAttribute("aria-pressed", String(paused));
  e.target.textContent = paused ? "Paused" : "Pause";
  traces.setPaused(paused);
});
$("trace-follow").addEventListener("click", () => traces.follow());
$("trace-add-chart").addEventListener("click", () => traces.addChart());
$("frame-rate").value = String(link.rateHz);
$("frame-rate").addEventListener("change", (e) => {
  localStorage.setItem(RATE_KEY, e.target.value);
  link.setRate(Number(e.target.value)).catch((error) => toast(error.message));
});

replay.onChange = (active) => {
  traces.showSource(active ? { history: replay.history, markers: replay.markers, pair: replay.pair } : null);
  applyAccess();
};

async function loadCatalogues() {
  try {
    trucks = await driverSim.load();
    if (runRow) drive.setTruck(truckOf(runRow));
    traces.setCatalogue(await api("GET", "/signals"));
  } catch (error) {
    toast(error.message);
  }
  for (const name of Object.keys(PANELS)) refreshPanel(name);
}

window.cockpit = { perf, link, history, traces, report: () => perf.report(link.received), clientName };
link.connect();
setInterval(pollState, STATE_POLL_MS);
pollState();
requestAnimationFrame(animate);
