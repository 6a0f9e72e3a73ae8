/** The J1939 vehicle network of the live run: each parameter group with its name, PGN, source and destination,
 * rate and decoded signals with units; a DM1's or DM2's DTCs as SPN/FMI with their text; a filter by source
 * address or PGN. */

import { api } from "./api.js";
import { el, fixed } from "./format.js";

const COLUMNS = 6;

function address(number, name) {
  return name ? `${number} ${name}` : String(number);
}

/** A DM's DTCs one a line, else the signals with their units (a group without a layout: its bytes). */
function decoded(row) {
  if (row.dtcs) {
    if (!row.dtcs.length) return [el("div", {}, "no DTC")];
    return row.dtcs.map((d) => el("div", {}, `SPN ${d.spn} FMI ${d.fmi} ×${d.occurrences}: ${d.text}`));
  }
  const value = (s) => (s.value === null ? "n/a" : `${fixed(s.value, 2)}${s.unit ? ` ${s.unit}` : ""}`);
  if (row.signals.length) return [row.signals.map((s) => `${s.name} ${value(s)}`).join(" · ")];
  return [row.data];
}

export class VehicleNetwork {
  constructor() {
    this.table = document.getElementById("vehicle-network");
    this.head = this.table.querySelector("thead");
    this.source = document.getElementById("vn-source");
    this.pgn = document.getElementById("vn-pgn");
    this.rows = [];
    this.source.addEventListener("change", () => this.draw());
    this.pgn.addEventListener("input", () => this.draw());
  }

  async refresh() {
    this.rows = await api("GET", "/vehicle-network").catch(() => []);
    this.sourceOptions();
    this.draw();
  }

  sourceOptions() {
    const chosen = this.source.value;
    const sources = new Map(this.rows.map((r) => [r.source, r.source_name]));
    const options = [...sources].sort((a, b) => a[0] - b[0])
      .map(([number, name]) => el("option", { value: String(number) }, address(number, name)));
    this.source.replaceChildren(el("option", { value: "" }, "all"), ...options);
    this.source.value = [...this.source.options].some((o) => o.value === chosen) ? chosen : "";
  }

  draw() {
    const source = this.source.value === "" ? null : Number(this.source.value);
    const pgn = this.pgn.value.trim() === "" ? null : Number(this.pgn.value);
    const rows = this.rows.filter((r) => (source === null || r.source === source) && (pgn === null || r.pgn === pgn));
    // a tbody per group: its identity on one line, what it carries on the next across the whole table
    this.table.replaceChildren(this.head, ...rows.map((r) => el("tbody", { dataset: { pgn: String(r.pgn), source: String(r.source) } },
      el("tr", { className: "identity" }, el("td", {}, r.name), el("td", {}, String(r.pgn)), el("td", {}, address(r.source, r.source_name)),
        el("td", {}, address(r.destination, r.destination_name)), el("td", {}, fixed(r.rate_hz, 1)), el("td", {}, fixed(r.last_s, 2))),
      el("tr", { className: "decoded" }, el("td", { colSpan: COLUMNS, className: "signals wrap" }, ...decoded(r))))));
    if (!rows.length) {
      const text = this.rows.length ? "no group matches the filter" : "no run is live";
      this.table.append(el("tbody", {}, el("tr", {}, el("td", { colSpan: COLUMNS, className: "empty" }, text))));
    }
  }
}
