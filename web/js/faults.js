/** Faults and DTCs: a relay on any sensor (with its value where the kind has one), each injection valve on
 * or off, the active faults with their start, the DTCs with set and clear times, and "clear DTCs". */

import { api } from "./api.js";
import { act } from "./notify.js";
import { el, fixed } from "./format.js";

export class Faults {
  constructor() {
    this.sensor = document.getElementById("fault-sensor");
    this.kind = document.getElementById("fault-kind");
    this.value = document.getElementById("fault-value");
    this.valves = document.getElementById("valves");
    this.activeBody = document.querySelector("#active-faults tbody");
    this.dtcBody = document.querySelector("#dtcs tbody");
    this.catalogue = null;
    this.active = [];
    this.kind.addEventListener("change", () => this._kindChanged());
    document.getElementById("fault-form").addEventListener("submit", (e) => {
      e.preventDefault();
      act(() => api("POST", "/faults", { target: this.sensor.value, kind: this.kind.value,
        value: Number(this.value.value) })).then(() => this.refresh());
    });
    document.getElementById("dtcs-clear").addEventListener("click",
      () => act(() => api("POST", "/dtcs/clear")).then(() => this.refresh()));
  }

  /** Ask the server what can be switched, what is, and which DTCs were set. */
  async refresh() {
    const [catalogue, dtcs] = await Promise.all([api("GET", "/faults"), api("GET", "/dtcs").catch(() => null)]);
    if (JSON.stringify(catalogue.sensors) !== JSON.stringify(this.catalogue?.sensors) ||
        catalogue.cylinders !== this.catalogue?.cylinders) this._build(catalogue);
    this.catalogue = catalogue;
    this.active = catalogue.active;
    this._showActive();
    this._showDtcs(dtcs ? dtcs.history : []);
  }

  _build(catalogue) {
    this.sensor.replaceChildren(...catalogue.sensors.map((s) => new Option(s, s)));
    this.kind.replaceChildren(...catalogue.kinds.filter((k) => k !== "injector_off").map((k) => new Option(k, k)));
    this.withValue = catalogue.kinds_with_value;
    this._kindChanged();
    this.valves.replaceChildren(...Array.from({ length: catalogue.cylinders }, (_, i) => {
      const button = el("button", { type: "button", dataset: { cylinder: String(i + 1) } });
      button.addEventListener("click", () => this._toggleValve(i + 1));
      return button;
    }));
  }

  _kindChanged() {
    const hasValue = (this.withValue ?? []).includes(this.kind.value);
    this.value.disabled = !hasValue;
    this.value.title = hasValue ? "in the sensor's unit" : "this relay kind has no value";
  }

  _toggleValve(cylinder) {
    const fault = this.active.find((f) => f.target === `cyl${cylinder}` && f.kind === "injector_off");
    const call = fault ? () => api("DELETE", `/faults/${fault.id}`)
      : () => api("POST", "/faults", { target: `cyl${cylinder}`, kind: "injector_off", value: 0 });
    act(call).then(() => this.refresh());
  }

  _showActive() {
    for (const button of this.valves.children) {
      const n = button.dataset.cylinder;
      const off = this.active.some((f) => f.target === `cyl${n}` && f.kind === "injector_off");
      button.textContent = `Valve ${n}: ${off ? "off" : "on"}`;
      button.setAttribute("aria-pressed", String(off));
      button.setAttribute("aria-label", `injection valve ${n} is ${off ? "off" : "on"}: switch it ${off ? "on" : "off"}`);
    }
    this.activeBody.replaceChildren(...this.active.map((f) => {
      const remove = el("button", { type: "button", "aria-label": `switch fault ${f.id} off` }, "Switch off");
      remove.addEventListener("click", () => act(() => api("DELETE", `/faults/${f.id}`)).then(() => this.refresh()));
      return el("tr", { dataset: { fault: f.id } }, el("td", {}, f.id), el("td", {}, f.target), el("td", {}, f.kind),
        el("td", {}, f.kind === "injector_off" ? "" : fixed(f.value, 2)), el("td", {}, fixed(f.start_s, 2)),
        el("td", {}, f.source), el("td", {}, remove));
    }));
    if (!this.active.length) this.activeBody.append(el("tr", {}, el("td", { colSpan: 7, className: "empty" }, "none")));
  }

  _showDtcs(history) {
    this.dtcBody.replaceChildren(...history.map((d) => el("tr", { dataset: { code: d.code } },
      el("td", {}, d.code), el("td", {}, d.source), el("td", {}, d.check), el("td", {}, fixed(d.set_time_s, 2)),
      el("td", {}, d.clear_time_s == null ? "active" : fixed(d.clear_time_s, 2)))));
    if (!history.length) this.dtcBody.append(el("tr", {}, el("td", { colSpan: 5, className: "empty" }, "none")));
  }
}
