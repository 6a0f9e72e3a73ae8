/** The ECU's curves and maps in the Tuning tab (GET /api/params/tables): one table at a time as a grid of
 * inputs over its axes, set whole by PATCH /api/params; a table the server refuses keeps the edits and
 * shows the refusal in the server's words. */

import { api } from "./api.js";
import { act } from "./notify.js";
import { el, fixed } from "./format.js";

export class TableEditor {
  constructor() {
    this.select = document.getElementById("table-select");
    this.grid = document.getElementById("table-grid");
    this.description = document.getElementById("table-description");
    this.message = document.getElementById("table-message");
    this.apply = document.getElementById("table-apply");
    this.revert = document.getElementById("table-revert");
    this.tables = new Map();
    this.inputs = []; // rows of inputs (a curve: one row)
    this.edited = false;
    this.select.addEventListener("change", () => { this.edited = false; this.message.textContent = ""; this._draw(); });
    this.apply.addEventListener("click", () => this._send());
    this.revert.addEventListener("click", () => { this.edited = false; this.refresh(); });
  }

  async refresh() {
    const tables = await api("GET", "/params/tables");
    this.tables = new Map(tables.map((t) => [t.name, t]));
    const names = tables.map((t) => t.name);
    if ([...this.select.options].map((o) => o.value).join() !== names.join()) {
      const chosen = this.select.value;
      this.select.replaceChildren(...names.map((n) => el("option", { value: n }, n)));
      if (names.includes(chosen)) this.select.value = chosen;
    }
    if (!this.edited) this._draw();
  }

  get current() {
    return this.tables.get(this.select.value);
  }

  _draw() {
    const table = this.current;
    this.inputs = [];
    if (!table) { this.grid.replaceChildren(); return; }
    const [first, second] = table.axes;
    this.description.textContent = `${table.description}; ${table.min} … ${table.max} ${table.unit}` +
      (table.rising ? `, rising ${table.rising} along ${first.name}` : "");
    const rows = table.values == null ? null : (second ? table.values : [table.values]);
    const noRun = rows == null;
    this.apply.disabled = noRun;
    this.revert.disabled = noRun;
    const cell = (value, label) => {
      const input = el("input", { type: "number", step: "any", min: table.min, max: table.max,
        disabled: noRun, placeholder: noRun ? "no run" : "", "aria-label": label });
      if (!noRun) input.value = String(value);
      input.addEventListener("input", () => { this.edited = true; input.classList.add("edited"); });
      input.addEventListener("keydown", (e) => { if (e.key === "Enter") this._send(); });
      return input;
    };
    const point = (axis, i) => (axis.points ? fixed(axis.points[i], axis.unit === "" ? 2 : 0) : String(i));
    const count = (axis, fallback) => axis.points?.length ?? fallback;
    let head;
    let body;
    if (second) {
      const columns = count(second, rows?.[0]?.length ?? 0);
      head = el("tr", {}, el("th", { scope: "col" }, `${first.name} \\ ${second.name}`),
        ...Array.from({ length: columns }, (_, j) => el("th", { scope: "col" }, point(second, j))));
      body = Array.from({ length: count(first, rows?.length ?? 0) }, (_, i) => {
        const inputs = Array.from({ length: columns }, (_, j) => cell(rows?.[i]?.[j],
          `${table.name} at ${first.name} ${point(first, i)}, ${second.name} ${point(second, j)}`));
        this.inputs.push(inputs);
        return el("tr", {}, el("th", { scope: "row" }, `${point(first, i)} ${first.unit}`),
          ...inputs.map((input) => el("td", {}, input)));
      });
    } else {
      const columns = count(first, rows?.[0]?.length ?? 0);
      head = el("tr", {}, el("th", { scope: "col" }, `${first.name} (${first.unit})`),
        ...Array.from({ length: columns }, (_, j) => el("th", { scope: "col" }, point(first, j))));
      const inputs = Array.from({ length: columns }, (_, j) => cell(rows?.[0]?.[j],
        `${table.name} at ${first.name} ${point(first, j)}`));
      this.inputs.push(inputs);
      body = [el("tr", {}, el("th", { scope: "row" }, table.unit || "value"),
        ...inputs.map((input) => el("td", {}, input)))];
    }
    this.grid.replaceChildren(el("table", { dataset: { table: table.name } }, el("thead", {}, head),
      el("tbody", {}, ...body)));
  }

  async _send() {
    const table = this.current;
    if (!table || table.values == null) return;
    this.message.classList.remove("error");
    // an empty or unreadable cell goes as null, which the server refuses naming the point: never as 0
    const rows = this.inputs.map((inputs) => inputs.map((input) => (input.value === "" ? null : Number(input.value))));
    const values = table.axes.length > 1 ? rows : rows[0];
    const done = await act(() => api("PATCH", "/params", { values: { [table.name]: values } }), this.message);
    if (!done) return;
    this.message.textContent = `${table.name} set at ${fixed(done.time_s, 2)} s`;
    this.edited = false;
    await this.refresh();
  }
}
