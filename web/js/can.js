/** The CAN monitor: each message of the bus with its sender, rate, last arrival and decoded signals. */

import { api } from "./api.js";
import { el, fixed } from "./format.js";

export class CanMonitor {
  constructor() {
    this.body = document.querySelector("#can tbody");
  }

  async refresh() {
    const messages = await api("GET", "/can").catch(() => []);
    this.body.replaceChildren(...messages.map((m) => el("tr", { dataset: { message: m.name } },
      el("td", {}, m.name), el("td", {}, `0x${m.frame_id.toString(16).toUpperCase()}`), el("td", {}, m.sender),
      el("td", {}, fixed(m.rate_hz, 0)), el("td", {}, fixed(m.last_arrival_s, 2)),
      el("td", { className: "signals" }, Object.entries(m.signals).map(([k, v]) => `${k} ${fixed(v, 2)}`).join(", ")))));
    if (!messages.length) this.body.append(el("tr", {}, el("td", { colSpan: 6, className: "empty" }, "no run is live")));
  }
}
