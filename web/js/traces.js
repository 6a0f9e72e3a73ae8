/** Strip charts (uPlot) of signals the user picks, several per chart, with event markers on time; a
 * comparison of two runs draws run B's series beside run A's (lighter and dashed) and A minus B (thin grey) on
 * the pair's axis, run B's events as lighter markers on the lower half. */

import uPlot from "../vendor/uplot/uPlot.esm.js";
import { OKABE_ITO, SERIES_COLOURS, MARKER_STYLES } from "./palette.js";

const STORE_KEY = "hilbench.traces";
const DEFAULT_CHARTS = [
  ["engine_speed_rpm"], ["vehicle_speed_kmh"], ["engine_mean_torque_nm", "torque_demand_nm"],
  ["charge_air_pressure_bar"], ["pulse_width_ms"],
];
const STACKED = matchMedia("(max-width: 1199px)"); // cockpit.css: the panels stacked, the page scrolls
const STACKED_CHART_PX = 130;
const LABEL_GAP_PX = 44; // a marker's label is left out where another one is nearer than this
const DASHES = [[], [6, 3], [2, 3], [10, 3, 2, 3]];
const OTHER_DASH = [3, 3]; // run B of a comparison, as the Rerun blueprint draws /other
const OTHER_ALPHA = "99";
const DIFFERENCE_COLOUR = OKABE_ITO.grey; // A minus B of a comparison, thin and solid

function loadCharts() {
  try {
    const saved = JSON.parse(localStorage.getItem(STORE_KEY));
    if (Array.isArray(saved) && saved.every((c) => Array.isArray(c))) return saved;
  } catch { /* a bad entry: the defaults */ }
  return DEFAULT_CHARTS.map((c) => [...c]);
}

/** Vertical lines at events (faults, DTCs, shifts, parameters, snapshots) drawn over a chart. */
function markerPlugin(traces) {
  return {
    hooks: {
      draw: [(u) => {
        const { ctx, bbox } = u;
        const [min, max] = [u.scales.x.min, u.scales.x.max];
        ctx.save();
        ctx.font = `${Math.round(10 * devicePixelRatio)}px sans-serif`;
        const shown = traces.view.markers.filter((m) => m.time_s >= min && m.time_s <= max && MARKER_STYLES[m.kind]);
        shown.sort((a, b) => MARKER_STYLES[a.kind].layer - MARKER_STYLES[b.kind].layer);
        for (const m of shown) {  // run A's (or the live run's) from the top, a compared run B's lower half
          const style = MARKER_STYLES[m.kind];
          const x = Math.round(u.valToPos(m.time_s, "x", true));
          const b = m.run === "b";
          ctx.globalAlpha = b ? 0.6 : 1;
          ctx.strokeStyle = style.colour;
          ctx.lineWidth = style.width * devicePixelRatio;
          ctx.setLineDash(style.dash.map((d) => d * devicePixelRatio));
          ctx.beginPath();
          ctx.moveTo(x, bbox.top + bbox.height * (style.tick ? 0.85 : b ? 0.5 : 0));
          ctx.lineTo(x, bbox.top + bbox.height * (style.tick && b ? 0.7 : 1));
          ctx.stroke();
        }
        ctx.globalAlpha = 1;
        const labelled = [];
        for (const m of shown.reverse()) {
          const style = MARKER_STYLES[m.kind];
          const x = Math.round(u.valToPos(m.time_s, "x", true));
          if (!style.label || labelled.some((other) => Math.abs(other - x) < LABEL_GAP_PX * devicePixelRatio)) continue;
          labelled.push(x);
          ctx.fillStyle = style.colour;
          const b = m.run === "b";
          ctx.fillText(b ? `${style.label} B` : style.label, x + 2 * devicePixelRatio,
            bbox.top + (b ? bbox.height * 0.5 + 10 * devicePixelRatio : 10 * devicePixelRatio));
        }
        ctx.restore();
      }],
    },
  };
}

/** The charts panel: see the module docstring. `draw()` is called from the page's animation frame. */
export class Traces {
  constructor(root, history) {
    this.root = root;
    this.live = { history, markers: [] };
    this.view = this.live;
    this.catalogue = [];
    this.units = new Map();
    this.charts = loadCharts();
    this.plots = [];
    this.windowS = 60;
    this.paused = false;
    this.zoomed = false;
    this._drawnVersion = -1;
    new ResizeObserver(() => this._resize()).observe(root.closest(".panel") ?? root);
  }

  /** The signals one may add (GET /api/signals): [{name, unit, description}]. */
  setCatalogue(signals) {
    this.catalogue = signals;
    this.units = new Map(signals.map((s) => [s.name, s.unit]));
    this.rebuild();
  }

  setWindow(seconds) {
    this.windowS = seconds;
    this._drawnVersion = -1;
  }

  setPaused(paused) {
    this.paused = paused;
    this._drawnVersion = -1;
  }

  follow() {
    this.zoomed = false;
    this.invalidate();
  }

  /** Draw again at the next frame even without new points (a moved replay position, a new window). */
  invalidate() {
    this._drawnVersion = -1;
  }

  /** Draw the live data (null), or another source such as a replay: {history, markers}, and with a
   * comparison `pair` ({a, b, difference: {time_s, values}}, POST /api/compare/runs's `series`) both runs'
   * series and their difference. */
  showSource(source) {
    this.view = source ?? this.live;
    this.rebuild();
    this.follow();
  }

  addMarkers(events) {
    const markers = this.live.markers;
    for (const e of events) if (MARKER_STYLES[e.kind]) markers.push(e);
    if (markers.length > 5000) markers.splice(0, markers.length - 5000);
    this.invalidate();
  }

  /** A restore went back to time t: forget the live markers after it. */
  truncateAfter(t) {
    this.live.markers = this.live.markers.filter((m) => m.time_s <= t);
  }

  clearMarkers() {
    this.live.markers = [];
  }

  addChart(signals = ["engine_speed_rpm"]) {
    this.charts.push(signals);
    this._save();
    this.rebuild();
  }

  _save() {
    localStorage.setItem(STORE_KEY, JSON.stringify(this.charts));
  }

  rebuild() {
    for (const p of this.plots) p.destroy();
    this.plots = [];
    this.root.replaceChildren();
    this.charts.forEach((signals, index) => this.root.append(this._chartElement(signals, index)));
    this._resize();
    this._drawnVersion = -1;
  }

  _chartElement(signals, index) {
    const box = document.createElement("div");
    box.className = "chart";
    box.dataset.chart = String(index);
    const head = document.createElement("div");
    head.className = "chart-head";
    signals.forEach((name, i) => {
      const chip = document.createElement("span");
      chip.className = "chip";
      chip.style.setProperty("--colour", SERIES_COLOURS[i % SERIES_COLOURS.length]);
      chip.textContent = name;
      const remove = document.createElement("button");
      remove.type = "button";
      remove.textContent = "×";
      remove.setAttribute("aria-label", `remove ${name} from chart ${index + 1}`);
      remove.onclick = () => {
        signals.splice(i, 1);
        if (!signals.length) this.charts.splice(index, 1);
        this._save();
        this.rebuild();
      };
      chip.append(remove);
      head.append(chip);
    });
    const picker = document.createElement("select");
    picker.setAttribute("aria-label", `add a signal to chart ${index + 1}`);
    picker.append(new Option("+ signal", ""));
    for (const s of this.catalogue) {
      if (s.name === "time_s" || signals.includes(s.name)) continue;
      const option = new Option(s.unit ? `${s.name} (${s.unit})` : s.name, s.name);
      option.title = s.description;
      picker.append(option);
    }
    picker.onchange = () => {
      if (!picker.value) return;
      signals.push(picker.value);
      this._save();
      this.rebuild();
    };
    head.append(picker);
    box.append(head);
    const plotBox = document.createElement("div");
    plotBox.className = "plot";
    box.append(plotBox);
    const plot = new uPlot(this._options(signals), this._data(signals), plotBox);
    plot.over.addEventListener("dblclick", () => this.follow());
    plot.signals = signals;
    this.plots.push(plot);
    return box;
  }

  _options(signals) {
    const unitOf = (name) => this.units.get(name) ?? "";
    const units = [...new Set(signals.map(unitOf))];
    const axisStyle = { stroke: "#c8c8c8", grid: { stroke: "#333a", width: 1 }, ticks: { stroke: "#555" } };
    const axes = [{ ...axisStyle, size: 30, values: (u, splits) => splits.map((v) => `${v.toFixed(v % 1 ? 1 : 0)} s`) }];
    units.slice(0, 2).forEach((unit, i) => axes.push({
      ...axisStyle, scale: unit || "1", side: i === 0 ? 3 : 1, size: 58, label: unit, labelSize: 14,
      grid: i === 0 ? axisStyle.grid : { show: false },
    }));
    const scales = { x: { time: false } };
    for (const unit of units) scales[unit || "1"] = { auto: true };
    const value = (u, v) => (v == null ? "—" : v.toPrecision(4));
    const other = this._otherSignals(signals).map((name) => {
      const colour = SERIES_COLOURS[signals.indexOf(name) % SERIES_COLOURS.length];
      return { label: `${name} (B)`, scale: unitOf(name) || "1", stroke: colour + OTHER_ALPHA, dash: OTHER_DASH,
        width: 1.5, points: { show: false }, value };
    });
    const difference = this._differenceSignals(signals).map((name) => ({ label: `${name} (A−B)`,
      scale: unitOf(name) || "1", stroke: DIFFERENCE_COLOUR, width: 1, points: { show: false }, value }));
    return {
      width: 400, height: 140, legend: { show: false },
      cursor: { drag: { x: true, y: false, setScale: false }, sync: { key: "hilbench" } },
      scales, axes,
      series: [{ label: "t s", value: (u, v) => (v == null ? "—" : v.toFixed(2)) },
        ...signals.map((name, i) => ({
          label: name, scale: unitOf(name) || "1", stroke: SERIES_COLOURS[i % SERIES_COLOURS.length],
          dash: DASHES[i % DASHES.length], width: 1.5, points: { show: false },
          value: (u, v) => (v == null ? "—" : Math.abs(v) >= 100 ? v.toFixed(0) : v.toPrecision(3)),
        })), ...other, ...difference],
      hooks: { setSelect: [(u) => this._zoomTo(u)] },
      plugins: [markerPlugin(this)],
    };
  }

  _zoomTo(u) {
    if (u.select.width < 5) return;
    const min = u.posToVal(u.select.left, "x");
    const max = u.posToVal(u.select.left + u.select.width, "x");
    this.zoomed = true;
    for (const p of this.plots) {
      p.setScale("x", { min, max });
      p.setSelect({ left: 0, width: 0, top: 0, height: 0 }, false);
    }
  }

  /** The chart's signals that run B of a comparison has (none without a comparison). */
  _otherSignals(signals) {
    const b = this.view.pair?.b.values ?? {};
    return signals.filter((n) => b[n]);
  }

  /** The chart's signals whose A minus B a comparison has (those both runs have). */
  _differenceSignals(signals) {
    const difference = this.view.pair?.difference.values ?? {};
    return signals.filter((n) => difference[n]);
  }

  _data(signals) {
    const pair = this.view.pair;
    if (pair) {  // both runs' rows as the server placed them on the pair's axis, joined on time
      const a = [pair.a.time_s, ...signals.map((n) => pair.a.values[n] ?? pair.a.time_s.map(() => null))];
      const b = [pair.b.time_s, ...this._otherSignals(signals).map((n) => pair.b.values[n])];
      const d = [pair.difference.time_s, ...this._differenceSignals(signals).map((n) => pair.difference.values[n])];
      return uPlot.join([a, b, d]);
    }
    const history = this.view.history;
    return [history.time(), ...signals.map((n) => history.column(n) ?? new Float32Array(history.length))];
  }

  _resize() {
    if (!this.plots.length) return;
    const width = Math.max(this.root.clientWidth - 4, 200);
    let each = STACKED_CHART_PX;
    if (!STACKED.matches) { // the traces fill their column's height, shared by the charts
      const panel = this.root.closest(".panel");
      const top = this.root.getBoundingClientRect().top - panel.getBoundingClientRect().top;
      each = Math.min(Math.max((panel.clientHeight - top - 36) / this.plots.length - 30, 80), 260);
    }
    for (const p of this.plots) p.setSize({ width, height: Math.round(each) });
    this._drawnVersion = -1;
  }

  /** Redraw if there is something new; at most once per animation frame (the page's loop calls it). */
  draw(nowS = null) {
    if (this.paused || this.zoomed) return false;
    const version = this.view.history.version;
    if (version === this._drawnVersion) return false;
    this._drawnVersion = version;
    const pair = this.view.pair;
    if (pair) {  // a comparison: the whole of both runs, drawn once (drag to zoom, double-click back)
      const times = [pair.a.time_s, pair.b.time_s].filter((t) => t.length);
      const min = Math.min(...times.map((t) => t[0]));
      const max = Math.max(...times.map((t) => t.at(-1)), min + 1e-3);
      for (const p of this.plots) p.batch(() => { p.setData(p.pairData ??= this._data(p.signals), false);
        p.setScale("x", { min, max }); });
      return true;
    }
    const end = nowS ?? this.view.history.lastTime;
    const min = Math.max(end - this.windowS, 0);
    const max = Math.max(end, min + this.windowS);
    for (const p of this.plots) {
      p.batch(() => {
        p.setData(this._data(p.signals), false);
        p.setScale("x", { min, max });
      });
    }
    return true;
  }
}
