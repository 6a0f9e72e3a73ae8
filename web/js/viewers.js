/** The viewers beside the service (GET /api/state's `viewers`): Rerun in a new tab, viser in a frame. */

import { el } from "./format.js";

export class Viewers {
  constructor() {
    this.rerun = document.getElementById("rerun-link");
    this.sceneState = document.getElementById("scene-state");
    this.frame = document.getElementById("scene-frame");
    this.shown = {};
  }

  show(viewers) {
    const rerun = viewers?.rerun ?? null;
    const viser = viewers?.viser ?? null;
    if (rerun !== this.shown.rerun) {
      this.rerun.replaceChildren(rerun
        ? el("a", { href: rerun, target: "_blank", rel: "noopener" }, "Open Rerun (new tab)")
        : "not running");
    }
    if (viser !== this.shown.viser) {
      this.sceneState.textContent = viser ? "" : "not running";
      this.sceneState.hidden = Boolean(viser);
      this.frame.hidden = !viser;
      if (viser) this.frame.src = viser;
      else this.frame.removeAttribute("src");
    }
    this.shown = { rerun, viser };
  }
}
