/** Tachometer, speedometer, readouts, gear indicator and warning lamps, from the newest frame. */

import { OKABE_ITO } from "./palette.js";
import { fixed } from "./format.js";

const SVG = "http://www.w3.org/2000/svg";
const SWEEP_DEG = 270;

function svg(tag, attrs) {
  const node = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  return node;
}

function polar(angleDeg, radius) {
  const a = ((angleDeg - 90) * Math.PI) / 180;
  return [100 + radius * Math.cos(a), 100 + radius * Math.sin(a)];
}

function arc(fromDeg, toDeg, radius) {
  const [x0, y0] = polar(fromDeg, radius);
  const [x1, y1] = polar(toDeg, radius);
  return `M ${x0} ${y0} A ${radius} ${radius} 0 ${toDeg - fromDeg > 180 ? 1 : 0} 1 ${x1} ${y1}`;
}

/** A round dial, 0..max, with a needle, labelled ticks, an optional warning zone and the value in figures. */
class Gauge {
  constructor(figure, { label, unit, max, step, warnFrom = null, decimals = 0 }) {
    this.max = max;
    this.decimals = decimals;
    this.angleOf = (v) => -SWEEP_DEG / 2 + (SWEEP_DEG * Math.min(Math.max(v, 0), max)) / max;
    const root = svg("svg", { viewBox: "0 0 200 180", role: "img", "aria-label": label });
    root.append(svg("path", { d: arc(-135, 135, 88), class: "dial" }));
    if (warnFrom != null) {
      root.append(svg("path", { d: arc(this.angleOf(warnFrom), 135, 88), class: "dial-warn",
        stroke: OKABE_ITO.vermillion }));
    }
    for (let v = 0; v <= max + 1e-9; v += step) {
      const a = this.angleOf(v);
      const [x0, y0] = polar(a, 80);
      const [x1, y1] = polar(a, 90);
      root.append(svg("line", { x1: x0, y1: y0, x2: x1, y2: y1, class: "tick" }));
      const [tx, ty] = polar(a, 66);
      const text = svg("text", { x: tx, y: ty + 4, class: "tick-label" });
      text.textContent = step >= 1000 ? String(v / 1000) : String(v);
      root.append(text);
    }
    const caption = svg("text", { x: 100, y: 62, class: "gauge-unit" });
    caption.textContent = step >= 1000 ? `${unit} ×1000` : unit;
    this.needle = svg("line", { x1: 100, y1: 112, x2: 100, y2: 22, class: "needle", stroke: OKABE_ITO.orange });
    this.value = svg("text", { x: 100, y: 150, class: "gauge-value" });
    const name = svg("text", { x: 100, y: 172, class: "gauge-name" });
    name.textContent = label;
    root.append(caption, this.needle, svg("circle", { cx: 100, cy: 100, r: 6, class: "hub" }), this.value, name);
    figure.replaceChildren(root);
    figure.dataset.value = "";
    this.figure = figure;
    this.set(null);
  }

  set(value) {
    const shown = value ?? 0;
    this.needle.setAttribute("transform", `rotate(${this.angleOf(shown)} 100 100)`);
    this.value.textContent = fixed(value, this.decimals);
    this.figure.dataset.value = value == null ? "" : String(value);
  }
}

const LAMPS = ["dtc", "limp_home", "smoke_limit", "speed_limit", "cruise", "ecu_silent"];

/** The instruments panel. */
export class Instruments {
  constructor() {
    this.tacho = new Gauge(document.getElementById("tacho"),
      { label: "engine speed", unit: "rpm", max: 3000, step: 500, warnFrom: 2300 });
    this.speedo = new Gauge(document.getElementById("speedo"),
      { label: "vehicle speed", unit: "km/h", max: 120, step: 20, warnFrom: 90 });
    this.out = Object.fromEntries(["gear-indicator", "boost", "torque", "torque-demand", "fuel-rate", "clock-time",
      "clock-rtf"].map((id) => [id, document.getElementById(id)]));
    this.lamps = Object.fromEntries(LAMPS.map((name) => [name, document.getElementById(`lamp-${name}`)]));
  }

  /** Values of a frame (or nothing while no run is live) and its state (lamps, selector). */
  show(values, state, timeS) {
    const v = values ?? {};
    this.tacho.set(v.engine_speed_rpm);
    this.speedo.set(v.vehicle_speed_kmh);
    this.out.boost.textContent = fixed(v.charge_air_pressure_bar, 2);
    this.out.torque.textContent = fixed(v.engine_mean_torque_nm);  // the cycle mean: the crank torque pulses with every stroke
    this.out["torque-demand"].textContent = fixed(v.torque_demand_nm);
    this.out["fuel-rate"].textContent = fixed(v.fuel_rate_gph == null ? null : v.fuel_rate_gph / 1000, 1);
    this.out["gear-indicator"].textContent = gearText(state?.selector, v.gear);
    this.out["clock-time"].textContent = values ? fixed(timeS, 2) : "—";
    for (const name of LAMPS) {
      const value = state?.lamps?.[name];
      const on = value === null ? "null" : String(Boolean(value)); // null: a recording does not tell
      const lamp = this.lamps[name];
      if (lamp.dataset.on !== on) {
        lamp.dataset.on = on;
        const said = { true: "on", false: "off", null: "not recorded" }[on];
        lamp.setAttribute("aria-label", `${lamp.textContent.slice(1)}: ${said}`);
        lamp.title = on === "null" ? "not in the recording" : (on === "true" && lamp.dataset.message) || "";
      }
    }
  }

  showRate(rate) {
    this.out["clock-rtf"].textContent = fixed(rate, 2);
  }
}

/** The gear indicator: the selector (N, D, a gear, auto for the driver model) and the gear engaged. */
export function gearText(selector, gear) {
  if (selector == null || gear == null) return "—";
  const engaged = gear ? String(gear) : "N";
  if (selector === "auto") return `auto ${engaged}`;
  if (selector === "D") return `D ${engaged}`;
  return selector === engaged ? engaged : `${selector} → ${engaged}`;
}
