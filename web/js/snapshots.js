/** Snapshots: taken with one click, listed, restored with one click (a restore starts a branch: a new run
 * that goes on from the snapshot); the page says which run and branch is live. */

import { api } from "./api.js";
import { act } from "./notify.js";
import { el, fixed } from "./format.js";

export class Snapshots {
  constructor() {
    this.body = document.querySelector("#snapshots tbody");
    this.label = document.getElementById("snapshot-label");
    this.info = document.getElementById("branch-info");
    document.getElementById("snapshot-form").addEventListener("submit", async (e) => {
      e.preventDefault();
      if (await act(() => api("POST", "/snapshots", { label: this.label.value }))) this.label.value = "";
      this.refresh();
    });
  }

  async refresh() {
    const snapshots = await api("GET", "/snapshots");
    this.body.replaceChildren(...snapshots.slice().reverse().map((s) => {
      const restore = el("button", { type: "button", "aria-label": `restore snapshot ${s.id}` }, "Restore");
      restore.addEventListener("click", () => act(() => api("POST", `/snapshots/${s.id}/restore`)));
      return el("tr", { dataset: { snapshot: s.id } }, el("td", {}, s.id), el("td", {}, s.label),
        el("td", {}, s.run_id), el("td", {}, fixed(s.time_s, 2)), el("td", {}, restore));
    }));
    if (!snapshots.length) this.body.append(el("tr", {}, el("td", { colSpan: 5, className: "empty" }, "none yet")));
  }

  /** The live run, and the run it branched from. */
  showRun(state) {
    const text = !state?.run_id ? "No run is live."
      : state.branch_of ? `Live: branch ${state.run_id}, branched from ${state.branch_of}`
        : `Live: run ${state.run_id} (not a branch)`;
    if (this.info.textContent !== text) this.info.textContent = text;
  }
}
