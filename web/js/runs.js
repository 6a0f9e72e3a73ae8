/** The run registry (status, figures, downloads of MDF4 and CSV), the replay of a finished run (its
 * recording played back through the instruments and traces, its events as markers) and two runs compared
 * (POST /api/compare/runs: run B's traces beside run A's on the pair's axis, the differences' figures). */

import { api } from "./api.js";
import { act } from "./notify.js";
import { el, fixed } from "./format.js";
import { History } from "./history.js";

function parseCsv(text) {
  const lines = text.trim().split("\n");
  const names = lines[0].split(",").map((n) => n.trim());
  const rows = lines.slice(1).map((line) => line.split(",").map(Number));
  return { names, rows };
}

function expectationsText(summary) {
  const results = summary?.expectations ?? [];
  if (!results.length) return "";
  const passed = results.filter((r) => r.passed).length;
  return passed === results.length ? `✓ all ${passed} passed` : `✗ ${results.length - passed} of ${results.length} failed`;
}

/** The trip summary's fuel (hilbench run's): per km and per 100 km over the trip's distance, or in g. */
function tripText(trip) {
  if (!trip) return "";
  if (trip.fuel_g_per_km == null) return `fuel ${fixed(trip.fuel_g, 1)} g over ${fixed(trip.distance_km, 2)} km`;
  return `fuel ${fixed(trip.fuel_g_per_km, 0)} g/km, ${fixed(trip.fuel_l_per_100km, 1)} l/100 km over ` +
    `${fixed(trip.distance_km, 2)} km`;
}

/** A finished run's recording, played back at a chosen speed from a chosen position. */
export class Replay {
  constructor() {
    this.bar = document.getElementById("replay-bar");
    this.slider = document.getElementById("replay-position");
    this.playButton = document.getElementById("replay-play");
    this.timeOut = document.getElementById("replay-time");
    this.speed = document.getElementById("replay-speed");
    this.active = false;
    this.playing = false;
    this.history = new History(1 << 18);
    this.markers = [];
    this.pair = null; // a comparison's traces, {a, b: {time_s, values}} on the pair's axis, or null
    this.onChange = () => {};
    this.playButton.addEventListener("click", () => this.setPlaying(!this.playing));
    this.slider.addEventListener("input", () => this.seek(Number(this.slider.value)));
    document.getElementById("replay-close").addEventListener("click", () => this.close());
  }

  /** Replay `run`; with `pair` (a comparison, run A being `run`), its time and events from the pair's origin. */
  async open(run, pair = null) {
    const origin = pair?.origin_a_s ?? 0;
    const [csv, events] = await Promise.all([
      fetch(`/api/runs/${run.id}/recording?format=csv`).then((r) => {
        if (!r.ok) throw new Error(`run ${run.id}: recording not available (${r.status})`);
        return r.text();
      }),
      api("GET", `/runs/${run.id}/events`)]);
    const { names, rows } = parseCsv(csv);
    const signals = names.slice(1);
    this.history.reset(signals);
    for (const row of rows) {
      const values = {};
      signals.forEach((n, i) => { values[n] = row[i + 1]; });
      this.history.push(row[0] - origin, values);
    }
    this.run = run;
    this.signals = signals;
    this.markers = events.map((e) => ({ ...e, time_s: e.time_s - origin }));
    for (const e of pair?.events ?? []) {  // run B's events where the server placed them on the pair's axis
      if (e.b_s != null) this.markers.push({ kind: e.kind, name: e.name, time_s: e.b_s, run: "b" });
    }
    this.pair = pair?.series ?? null;
    this.start = rows.length ? rows[0][0] - origin : 0;
    this.end = rows.length ? rows.at(-1)[0] - origin : 0;
    this.slider.min = String(this.start);
    this.slider.max = String(this.end);
    document.getElementById("replay-label").textContent = pair
      ? `Comparison of ${pair.run_a} (A, solid) with ${pair.run_b} (B, dashed; A minus B in grey), aligned ` +
        ALIGNED[pair.aligned]
      : `Replay of ${run.id} (${run.source})`;
    this.bar.hidden = false;
    this.active = true;
    this.seek(pair ? this.end : this.start);
    this.setPlaying(!pair);
    this.onChange(true);
  }

  close() {
    this.active = false;
    this.pair = null;
    document.getElementById("pair-figures").hidden = true;
    this.setPlaying(false);
    this.bar.hidden = true;
    this.onChange(false);
  }

  setPlaying(playing) {
    this.playing = playing && this.active;
    this.playButton.textContent = this.playing ? "Pause" : "Play";
    this._lastWall = null;
  }

  seek(t) {
    this.position = Math.min(Math.max(t, this.start), this.end);
    this.slider.value = String(this.position);
    this.timeOut.textContent = `${fixed(this.position, 1)} s`;
  }

  /** Advance the playback by the wall time since the last animation frame. */
  tick(nowMs) {
    if (!this.playing) return;
    if (this._lastWall !== null) this.seek(this.position + ((nowMs - this._lastWall) / 1000) * Number(this.speed.value));
    this._lastWall = nowMs;
    if (this.position >= this.end) this.setPlaying(false);
  }

  /** The recording at the playback position, as a frame (lamps a recording does not hold are unknown). */
  frame() {
    const t = this.position;
    const values = Object.fromEntries(this.signals.map((n) => [n, this.history.valueAt(n, t)]));
    let dtcs = 0;
    for (const e of this.markers) {
      if (e.time_s > t) break;
      if (e.kind === "dtc_set") dtcs += 1;
      if (e.kind === "dtc_cleared") dtcs -= 1;
    }
    const gear = values.gear ? String(values.gear) : "N";
    return { t, values, state: { selector: gear, lamps: { dtc: dtcs > 0, smoke_limit: values.smoke_limited > 0,
      limp_home: null, speed_limit: null, cruise: null } } };
  }
}

const ALIGNED = { start: "at their starts", snapshot: "at the snapshot", distance: "by distance driven" };

/** A figure of the comparison: four significant digits (the API's value to read). */
const figure = (value) => (value == null ? "—" : value.toPrecision(4));

/** The comparison's figures: A minus B of the signals traced, and the events' times on the pair's axis. */
function figuresTables(figures, traced) {
  const signals = traced.filter((n) => figures.differences[n]);
  const differences = el("table", { className: "table", id: "pair-differences" },
    el("thead", {}, el("tr", {}, ...["signal (A minus B)", "RMS", "max"].map((h) => el("th", { scope: "col" }, h)))),
    el("tbody", {}, ...signals.map((n) => el("tr", { dataset: { signal: n } }, el("td", {}, n),
      el("td", { className: "rms" }, figure(figures.differences[n].rms)),
      el("td", { className: "max" }, figure(figures.differences[n].max))))));
  const events = el("table", { className: "table", id: "pair-events" },
    el("thead", {}, el("tr", {}, ...["event", "A s", "B s", "A minus B s"].map((h) => el("th", { scope: "col" }, h)))),
    el("tbody", {}, ...figures.events.map((e) => el("tr", {}, el("td", {}, `${e.kind} ${e.name}`),
      ...[e.a_s, e.b_s, e.difference_s].map((v) => el("td", {}, fixed(v, 3)))))));
  return [el("p", { className: "hint" }, `${figures.run_a} against ${figures.run_b}, aligned ` +
    `${ALIGNED[figures.aligned]}: ${figures.common_samples} common instants over ${fixed(figures.common_s, 2)} s`),
  differences, events];
}

const RUNS_PAGE = 50; // runs shown at a time (GET /api/runs gives them a page at a time, newest first)

export class Runs {
  /** `traced()`: the signals the traces show (a comparison brings run B's rows of those). */
  constructor(replay, traced) {
    this.body = document.querySelector("#runs tbody");
    this.replay = replay;
    this.traced = traced;
    this.pick = { a: null, b: null }; // the runs chosen to compare
    this.offset = 0;
    this.range = el("span", { className: "hint", "aria-live": "polite" });
    this.newer = el("button", { type: "button", className: "view-only", "aria-label": "newer runs" }, "Newer");
    this.older = el("button", { type: "button", className: "view-only", "aria-label": "older runs" }, "Older");
    this.newer.addEventListener("click", () => this._turn(-RUNS_PAGE));
    this.older.addEventListener("click", () => this._turn(RUNS_PAGE));
    document.getElementById("runs").after(el("div", { className: "runs-pager" }, this.newer, " ", this.range, " ",
      this.older));
    this.message = document.getElementById("pair-message");
    document.getElementById("pair-compare").addEventListener("click", () => act(() => this.compare(), this.message));
  }

  /** Choose `run` as run A or B of the comparison (again: unchosen). */
  _choose(which, run) {
    this.pick[which] = this.pick[which]?.id === run.id ? null : run;
    document.getElementById(`pair-${which}`).textContent = this.pick[which]?.id ?? "—";
    for (const button of this.body.querySelectorAll("button[data-pick]")) {
      button.setAttribute("aria-pressed", String(this.pick[button.dataset.pick]?.id === button.dataset.pickRun));
    }
  }

  /** Compare the chosen runs: their figures under the bar, run B's traces beside run A's replay. */
  async compare() {
    const { a, b } = this.pick;
    if (!a || !b) throw new Error("choose run A and run B first (the A and B buttons of their rows)");
    const traced = [...new Set(this.traced())].slice(0, 16);
    const figures = await api("POST", "/compare/runs", { run_a: a.id, run_b: b.id,
      align: document.getElementById("pair-align").value, series: traced });
    await this.replay.open(a, figures);
    const box = document.getElementById("pair-figures");
    box.replaceChildren(...figuresTables(figures, traced));
    box.hidden = false;
  }

  _turn(by) {
    this.offset = Math.max(0, this.offset + by);
    act(() => this.refresh());
  }

  async refresh() {
    let page = await api("GET", `/runs?limit=${RUNS_PAGE}&offset=${this.offset}`);
    if (!page.runs.length && this.offset > 0) {  // runs deleted meanwhile: the last page there is
      this.offset = Math.max(0, Math.floor((page.total - 1) / RUNS_PAGE) * RUNS_PAGE);
      page = await api("GET", `/runs?limit=${RUNS_PAGE}&offset=${this.offset}`);
    }
    const runs = page.runs;
    const shown = JSON.stringify(page);
    if (shown === this._shown) return runs;  // the rows stay as they are: a button being clicked stays put
    this._shown = shown;
    this.body.replaceChildren(...runs.map((r) => this._row(r)));
    if (!runs.length) this.body.append(el("tr", {}, el("td", { colSpan: 4, className: "empty" }, "no runs yet")));
    this.range.textContent = runs.length ? `${this.offset + 1}–${this.offset + runs.length} of ${page.total}` : "";
    this.newer.disabled = this.offset === 0;
    this.older.disabled = this.offset + runs.length >= page.total;
    return runs;
  }

  _row(r) {
    const actions = el("td", { className: "actions" });
    if (r.recording) {
      actions.append(
        el("a", { href: `/api/runs/${r.id}/recording?format=mf4`, download: `${r.id}.mf4` }, "MF4"), " ",
        el("a", { href: `/api/runs/${r.id}/recording?format=csv`, download: `${r.id}.csv` }, "CSV"), " ");
      if (!r.source.startsWith("campaign:")) {  // the session logs the J1939 bus of its own runs
        actions.append(
          el("a", { href: `/api/runs/${r.id}/can?format=blf`, download: `${r.id}-can.blf`,
                    title: "the run's J1939 vehicle network (BLF)" }, "CAN BLF"), " ",
          el("a", { href: `/api/runs/${r.id}/can?format=mf4`, download: `${r.id}-can.mf4`,
                    title: "the run's J1939 vehicle network (MDF4 bus logging)" }, "CAN MF4"), " ");
      }
      const replay = el("button", { type: "button", className: "view-only", "aria-label": `replay run ${r.id}` },
        "Replay");
      replay.addEventListener("click", () => act(() => this.replay.open(r)));
      actions.append(replay, " ");
      for (const which of ["a", "b"]) {
        const pick = el("button", { type: "button", className: "view-only pick", dataset: { pick: which, pickRun: r.id },
          "aria-label": `compare run ${r.id} as run ${which.toUpperCase()}`,
          "aria-pressed": String(this.pick[which]?.id === r.id) }, which.toUpperCase());
        pick.addEventListener("click", () => this._choose(which, r));
        actions.append(pick, " ");
      }
    }
    const campaign = r.source.startsWith("campaign:");
    if (!campaign) {  // a campaign's run is a driver profile of its own: `hilbench run` remakes it
      const again = el("button", { type: "button", "aria-label": `run ${r.id}'s set-up again` }, "Run again");
      again.addEventListener("click", () => act(() => api("POST", "/sim/start", r.spec)));
      actions.append(again);
    }
    const final = r.summary?.final;
    const trip = tripText(r.summary?.trip);
    return el("tr", { dataset: { run: r.id, status: r.status } },
      el("td", {}, r.id, el("div", { className: "hint" }, `${r.source} · ${r.truck}`),
        r.parent_run ? el("div", { className: "hint" }, `branch of ${r.parent_run}`) : null,
        campaign ? el("div", { className: "hint" }, r.spec.run) : null),
      el("td", { className: "status" }, r.status, el("div", { className: "hint" }, `${fixed(r.duration_s, 1)} s`)),
      el("td", {}, expectationsText(r.summary), final ? el("div", { className: "hint" },
        `${fixed(final.vehicle_speed_kmh, 1)} km/h, ${fixed(final.distance_m / 1000, 2)} km`) : null,
        trip ? el("div", { className: "hint trip" }, trip) : null),
      actions);
  }
}
