/** The viewers beside the service (GET /api/state's `viewers`): Rerun's web viewer in its tab
 * (rerun_tab.js), viser in a frame. A frame narrower than viser's desktop layout is drawn at that width and
 * scaled down to fit: below it viser shows its phone layout, whose open control sheet covers the scene. */

const SCENE_MIN_WIDTH_PX = 640; // above viser's phone breakpoint (Mantine's xs, 36em = 576 px)

import { RerunTab } from "./rerun_tab.js";

export class Viewers {
  constructor() {
    this.rerun = new RerunTab();
    this.sceneState = document.getElementById("scene-state");
    this.frame = document.getElementById("scene-frame");
    this.shown = {};
    new ResizeObserver(([entry]) => this._fit(entry.contentRect)).observe(document.getElementById("scene-box"));
  }

  _fit({ width }) {
    const scale = width > 0 && width < SCENE_MIN_WIDTH_PX ? width / SCENE_MIN_WIDTH_PX : 1;
    this.frame.style.width = `${100 / scale}%`;
    this.frame.style.height = `${100 / scale}%`;
    this.frame.style.transform = scale === 1 ? "" : `scale(${scale})`;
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
