/** Panels shown or hidden (the choice kept in the browser's localStorage) and the tool tabs. */

const PANELS_KEY = "hilbench.panels";
const TAB_KEY = "hilbench.tab";

function load(key, fallback) {
  try {
    return JSON.parse(localStorage.getItem(key)) ?? fallback;
  } catch {
    return fallback;
  }
}

export class Layout {
  constructor(onTab) {
    this.onTab = onTab;
    this.visible = load(PANELS_KEY, {});
    this.panels = [...document.querySelectorAll("[data-panel]")];
    this.tabs = this.panels.filter((p) => p.classList.contains("tab"));
    this.tablist = document.getElementById("tablist");
    this.active = load(TAB_KEY, "driver");
    const toggles = document.getElementById("panel-toggles");
    for (const panel of this.panels) {
      const name = panel.dataset.panel;
      const title = panel.dataset.title ?? panel.querySelector("h2").textContent;
      const box = document.createElement("input");
      box.type = "checkbox";
      box.id = `show-${name}`;
      box.checked = this.visible[name] !== false;
      box.addEventListener("change", () => this.show(name, box.checked));
      const label = document.createElement("label");
      label.className = "check";
      label.htmlFor = box.id;
      label.append(box, ` ${title}`);
      toggles.append(label);
    }
    this._apply();
  }

  show(name, visible) {
    this.visible[name] = visible;
    localStorage.setItem(PANELS_KEY, JSON.stringify(this.visible));
    this._apply();
  }

  isShown(name) {
    return this.visible[name] !== false && (!this.tabs.some((t) => t.dataset.panel === name) || name === this.active);
  }

  select(name) {
    this.active = name;
    localStorage.setItem(TAB_KEY, JSON.stringify(name));
    this._apply();
    this.onTab(name);
  }

  _apply() {
    for (const panel of this.panels) panel.hidden = this.visible[panel.dataset.panel] === false;
    const shownTabs = this.tabs.filter((t) => !t.hidden);
    if (shownTabs.length && !shownTabs.some((t) => t.dataset.panel === this.active)) this.active = shownTabs[0].dataset.panel;
    document.getElementById("panel-tabs").hidden = !shownTabs.length;
    this.tablist.replaceChildren(...shownTabs.map((tab) => {
      const name = tab.dataset.panel;
      const selected = name === this.active;
      const button = document.createElement("button");
      button.type = "button";
      button.role = "tab";
      button.id = `tabbutton-${name}`;
      button.textContent = tab.dataset.title;
      button.setAttribute("aria-selected", String(selected));
      button.setAttribute("aria-controls", tab.id);
      button.tabIndex = selected ? 0 : -1;
      button.addEventListener("click", () => this.select(name));
      button.addEventListener("keydown", (e) => this._tabKey(e, shownTabs, name));
      tab.setAttribute("aria-labelledby", button.id);
      return button;
    }));
    for (const tab of shownTabs) tab.hidden = tab.dataset.panel !== this.active;
    dispatchEvent(new Event("resize"));
  }

  _tabKey(e, shownTabs, name) {
    if (e.key !== "ArrowRight" && e.key !== "ArrowLeft") return;
    e.preventDefault();
    e.stopPropagation();
    const i = shownTabs.findIndex((t) => t.dataset.panel === name);
    const next = shownTabs[(i + (e.key === "ArrowRight" ? 1 : shownTabs.length - 1)) % shownTabs.length];
    this.select(next.dataset.panel);
    document.getElementById(`tabbutton-${next.dataset.panel}`).focus();
  }
}
