/** The viewers beside the service (GET /api/state's `viewers`): Rerun's web viewer in its tab
 * (rerun_tab.js), viser in a frame. */

import { RerunTab } from "./rerun_tab.js";

export class Viewers {
  constructor() {
    this.rerun = new RerunTab();
    this.sceneState = document.getElementById("scene-state");
    this.frame = document.getElementById("scene-frame");
    this.shown = {};
  }

  show(viewers) {
    const rerun = viewers?.rerun ?? null;
    const viser = viewers?.viser ?? null;
    this.rerun.show(rerun);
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
