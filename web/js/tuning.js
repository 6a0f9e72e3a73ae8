/** Tuning: the parameter catalogue with its ranges as inputs; a value is sent as typed, and a value the
 * server refuses is shown beside it in the server's words. The curves and maps below it: tables.js. */

import { api } from "./api.js";
import { act } from "./notify.js";
import { el, fixed } from "./format.js";
import { TableEditor } from "./tables.js";

export class Tuning {
  constructor() {
    this.body = document.querySelector("#params tbody");
    this.rows = new Map();
    this.tables = new TableEditor();
  }

  async refresh() {
    const params = await api("GET", "/params");
    if (this.rows.size !== params.length) this._build(params);
    for (const p of params) {
      const row = this.rows.get(p.name);
      if (document.activeElement !== row.input && !row.editing) row.input.value = p.value == null ? "" : String(p.value);
      row.input.placeholder = p.value == null ? "no run" : "";
      row.input.disabled = p.value == null;
      row.apply.disabled = p.value == null;
    }
    await this.tables.refresh();
  }

  _build(params) {
    this.rows.clear();
    this.body.replaceChildren(...params.map((p) => {
      const id = `param-${p.name}`;
      const input = el("input", { id, type: "number", min: p.min, max: p.max, step: "any",
        "aria-describedby": `${id}-message` });
      const apply = el("button", { type: "button", "aria-label": `apply ${p.name}` }, "Apply");
      const message = el("div", { id: `${id}-message`, className: "message", role: "status" });
      const row = { input, apply, message, editing: false };
      const send = async () => {
        message.classList.remove("error");
        const done = await act(() => api("PATCH", "/params", { values: { [p.name]: Number(input.value) } }), message);
        row.editing = false;
        if (done) message.textContent = `set to ${input.value} at ${fixed(done.time_s, 2)} s`;
      };
      input.addEventListener("input", () => { row.editing = true; });
      input.addEventListener("keydown", (e) => { if (e.key === "Enter") send(); });
      apply.addEventListener("click", send);
      this.rows.set(p.name, row);
      return el("tr", { dataset: { param: p.name } },
        el("td", {}, el("label", { htmlFor: id }, p.name), el("div", { className: "hint" }, p.description)),
        el("td", {}, el("span", { className: "nowrap" }, input, " ", p.unit), message),
        el("td", {}, `${p.min} … ${p.max} ${p.unit}`), el("td", {}, apply));
    }));
  }
}
