/** The Rerun tab: Rerun's web viewer (served by the rerun program beside the service, on its own loopback
 * port) embedded in a frame, following the live run, with a link to open it in a tab of its own. The
 * viewer (WebAssembly, tens of MB) loads the first time the tab is shown, not with every cockpit page. */

import { el } from "./format.js";

export class RerunTab {
  constructor() {
    this.tab = document.getElementById("tab-rerun");
    this.state = document.getElementById("rerun-state");
    this.link = document.getElementById("rerun-link");
    this.frame = document.getElementById("rerun-frame");
    this.url = null;
    new MutationObserver(() => this.load()).observe(this.tab, { attributes: true, attributeFilter: ["hidden"] });
  }

  /** The viewer's address from /api/state (`viewers.rerun`), or null when Rerun does not run. */
  show(url) {
    if (url === this.url) return;
    this.url = url;
    this.state.textContent = url ? "" : "not running";
    this.state.hidden = Boolean(url);
    this.link.replaceChildren(url ? el("a", { href: url, target: "_blank", rel: "noopener" }, "Open in a new tab") : "");
    this.frame.hidden = !url;
    this.frame.removeAttribute("src");
    this.load();
  }

  load() {
    if (this.url && !this.tab.hidden && !this.frame.getAttribute("src")) this.frame.src = this.url;
  }
}
