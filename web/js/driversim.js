/** Driver simulation: choose who drives (by hand, a driver profile, a VECTO cycle with a truck), start it,
 * follow the cycle's progress and target speed, and each expectation's verdict. */

import { api } from "./api.js";
import { act } from "./notify.js";
import { el, fixed } from "./format.js";

const VERDICT = { true: ["✓ passed", "pass"], false: ["✗ failed", "fail"], null: ["… pending", "pending"] };

function range(min, max) {
  if (min != null && max != null) return `${fixed(min, 1)} … ${fixed(max, 1)}`;
  if (min != null) return `≥ ${fixed(min, 1)}`;
  if (max != null) return `≤ ${fixed(max, 1)}`;
  return "";
}

function valueText(value) {
  if (Array.isArray(value)) return value.map((v) => fixed(v, 2)).join(" … ");
  return value == null ? "—" : fixed(value, Math.abs(value) >= 100 ? 0 : 2);
}

/** The run's FMR and vehicle bus in a line: where they are, the FMR link's counts (frames the bench did not
 * expect by id: a replayed log's other traffic) and the frames sent on the vehicle bus. */
function ecuText(state) {
  const ecu = state.ecu;
  const link = state.ecu_link;
  let text = ecu ? `FMR ${ecu.kind}${ecu.lockstep ? " (lockstep)" : ""}` : "";
  if (ecu?.interface) text += ` on ${ecu.interface} ${ecu.channel}`;
  if (link) {
    const ids = Object.entries(link.unexpected_ids).map(([id, n]) => `${id} ×${n}`).join(", ");
    text += `: ${link.tasks} tasks, ${link.frames_received} frames in, ${link.frames_missing} missing, ` +
      `${link.frames_unexpected} unexpected${ids ? ` (${ids})` : ""}, ${link.bus_errors} bus errors`;
  }
  const bus = state.vehicle_bus;
  if (bus) text += `${text ? " · " : ""}vehicle bus ${bus.interface} ${bus.channel}: ${bus.sent} frames sent`;
  return text;
}

export class DriverSim {
  constructor() {
    this.form = document.getElementById("start-form");
    this.profile = document.getElementById("start-profile");
    this.cycle = document.getElementById("start-cycle");
    this.truck = document.getElementById("start-truck");
    this.description = document.getElementById("profile-description");
    this.result = document.getElementById("run-result");
    this.table = document.querySelector("#expectations tbody");
    this.profiles = [];
    this.form.addEventListener("submit", (e) => {
      e.preventDefault();
      this.start();
    });
    this.form.addEventListener("change", () => this._formChanged());
    this._shownExpectations = "";
  }

  async load() {
    const [profiles, trucks, cycles] = await Promise.all([api("GET", "/profiles"), api("GET", "/trucks"),
      api("GET", "/cycles")]);
    this.profiles = profiles;
    this.profile.replaceChildren(...profiles.map((p) => new Option(p.name, p.name)));
    this.truck.replaceChildren(new Option("the profile's or the preset", ""),
      ...trucks.map((t) => new Option(`${t.name} (${t.gears} gears, ${Math.round(t.mass_kg / 1000)} t)`, t.name)));
    this.cycle.replaceChildren(...cycles.map((c) => new Option(c, c)));
    if (!cycles.length) this.cycle.append(new Option("no VECTO cycles found", ""));
    this._formChanged();
    return trucks;
  }

  get source() {
    return this.form.elements.source.value;
  }

  _formChanged() {
    const source = this.source;
    this.profile.disabled = source !== "profile";
    this.cycle.disabled = source !== "cycle";
    document.getElementById("start-vehicle-channel").disabled = !document.getElementById("start-vehicle-bus").value;
    const chosen = this.profiles.find((p) => p.name === this.profile.value);
    this.description.textContent = source === "profile" && chosen
      ? `${chosen.description}${chosen.duration_s ? ` (${chosen.duration_s} s)` : ""}` : "";
  }

  /** The start request of the form (POST /api/sim/start). */
  spec() {
    const number = (id) => Number(document.getElementById(id).value);
    const spec = { mode: document.getElementById("start-mode").value, rate: number("start-rate"),
      step_us: number("start-step"), seed: number("start-seed"), record_hz: number("start-record"),
      compensation: document.getElementById("start-compensation").checked,
      ecu: { kind: document.getElementById("start-ecu").value,
        lockstep: document.getElementById("start-lockstep").checked } };
    if (spec.ecu.kind === "builtin") spec.ecu.lockstep = false;
    const vehicleBus = document.getElementById("start-vehicle-bus").value;
    if (vehicleBus) spec.vehicle_bus = { interface: vehicleBus,
      channel: document.getElementById("start-vehicle-channel").value.trim() };
    if (this.source === "profile") spec.profile = this.profile.value;
    if (this.source === "cycle") spec.cycle = this.cycle.value;
    if (this.truck.value) spec.truck = this.truck.value;
    return spec;
  }

  async start() {
    this.result.textContent = "";
    this.result.classList.remove("error");
    await act(() => api("POST", "/sim/start", this.spec()), this.result);
  }

  /** A live frame: the cycle's position and target speed, the driver's phase, expectations so far. */
  show(frame) {
    const state = frame?.run_id ? frame.state : null;
    const cycle = state?.cycle;
    const bar = document.getElementById("cycle-bar");
    const unit = cycle?.kind === "distance" ? "m" : "s";
    bar.value = cycle ? Math.min(cycle.position / cycle.end, 1) : 0;
    document.getElementById("cycle-position").textContent = cycle
      ? `${fixed(cycle.position)} / ${fixed(cycle.end)} ${unit} (${fixed((100 * cycle.position) / cycle.end)} %), ` +
        `${fixed(frame.t, 1)} s, ${fixed((frame.values.distance_m ?? 0) / 1000, 2)} km`
      : state ? "no cycle: driven by hand" : "—";
    document.getElementById("target-speed").textContent = cycle ? fixed(cycle.target_speed_kmh, 1) : "—";
    document.getElementById("actual-speed").textContent = state ? fixed(frame.values.vehicle_speed_kmh, 1) : "—";
    document.getElementById("driver-phase").textContent = state?.driver || "—";
    document.getElementById("run-ecu").textContent = state ? ecuText(state) : "";
    if (state) this.showExpectations(state.expectations, false);
  }

  /** Expectations with their verdicts (live, or a finished run's from the registry). */
  showExpectations(expectations, finished) {
    const key = JSON.stringify(expectations) + finished;
    if (key === this._shownExpectations) return;
    this._shownExpectations = key;
    this.table.replaceChildren(...expectations.map((e) => {
      const [text, kind] = VERDICT[e.passed === undefined ? null : e.passed];
      return el("tr", { dataset: { verdict: kind } }, el("td", { className: `verdict ${kind}` }, text),
        el("td", {}, e.expectation), el("td", {}, valueText(e.value)), el("td", {}, range(e.min, e.max)),
        el("td", {}, e.note ?? ""));
    }));
    if (!finished) {
      const done = expectations.filter((e) => e.passed !== null).length;
      this.result.textContent = expectations.length ? `${done} of ${expectations.length} expectations decided` : "";
    }
  }

  /** A run ended: its verdicts as the registry keeps them. */
  showFinished(run) {
    const results = run.summary?.expectations ?? [];
    this.showExpectations(results, true);
    const failed = results.filter((r) => !r.passed).length;
    this.result.classList.toggle("error", failed > 0);
    this.result.textContent = !results.length ? `Run ${run.id} ${run.status} at ${fixed(run.duration_s, 1)} s`
      : failed ? `Run ${run.id} ${run.status}: ${failed} of ${results.length} expectations failed`
        : `Run ${run.id} ${run.status}: every expectation passed (${results.length} of ${results.length})`;
  }
}
