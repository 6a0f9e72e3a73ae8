/** The driver's controls: pedals, gear selector, clutch, cruise, engine brake and retarder, from the mouse,
 * the keyboard and a gamepad's triggers; each change goes to the server over the WebSocket. */

import { percent } from "./format.js";

const HOLD_MS = 700; // a control the user just moved shows the user's value, not the frame's, this long
const KEY_STEP = 0.1;
const GAMEPAD_DEADBAND = 0.02;

/** Sends controls one message at a time; updates made meanwhile merge into the next (cruise presses
 * stay separate, each is a press). */
class ControlSender {
  constructor(link, onAck, onError) {
    this.link = link;
    this.onAck = onAck;
    this.onError = onError;
    this.queue = [];
    this.busy = false;
  }

  update(partial) {
    const last = this.queue.at(-1);
    if (last && !(partial.cruise && last.cruise)) Object.assign(last, partial);
    else this.queue.push({ ...partial });
    this._pump();
  }

  async _pump() {
    if (this.busy || !this.queue.length) return;
    const body = this.queue.shift();
    this.busy = true;
    try {
      this.onAck((await this.link.send({ controls: body })).result);
    } catch (error) {
      this.onError(error);
    } finally {
      this.busy = false;
      this._pump();
    }
  }
}

function typing(target) {
  return target instanceof HTMLElement && (target.isContentEditable ||
    ["INPUT", "SELECT", "TEXTAREA"].includes(target.tagName));
}

export class Drive {
  constructor(link, { onInput, onMessage }) {
    this.onInput = onInput;
    this.onMessage = onMessage;
    this.enabled = false;
    this.byModel = false;
    this.person = { pedal: 0, brake: 0, gear: "N", clutch: "auto", clutch_pedal: 0, engine_brake_stage: 0,
      retarder: 0 };
    this.touched = {};
    this.engaged = 0;
    this.gamepad = { pedal: null, brake: null };
    this.sender = new ControlSender(link, (result) => this._acked(result), (error) => this._refused(error));
    this.fieldset = document.getElementById("drive-controls");
    this.sliders = {
      pedal: this._slider("pedal", "pedal-value", (v) => percent(v), 100),
      brake: this._slider("brake", "brake-value", (v) => percent(v), 100),
      clutch_pedal: this._slider("clutch-pedal", "clutch-value", (v) => percent(v), 100),
      engine_brake_stage: this._slider("engine-brake", "engine-brake-value", (v) => String(v), 1),
      retarder: this._slider("retarder", "retarder-value", (v) => percent(v), 100),
    };
    this.clutchManual = document.getElementById("clutch-manual");
    this.clutchManual.addEventListener("change", (e) => {
      this.onInput(e.timeStamp);
      this.send({ clutch: this.clutchManual.checked ? "pedal" : "auto" });
    });
    for (const button of document.querySelectorAll("[data-cruise]")) {
      button.addEventListener("click", (e) => {
        this.onInput(e.timeStamp);
        this.send({ cruise: button.dataset.cruise });
      });
    }
    this.takeOver = document.getElementById("take-over");
    this.takeOver.addEventListener("click", () => this.send({ gear: "D" }));
    this.selectorOut = document.getElementById("selector-value");
    this.cruiseOut = document.getElementById("cruise-value");
    this.gearBox = document.getElementById("gear-buttons");
    this.setTruck({ gears: 12, engine_brake_stages: 3 });
    document.addEventListener("keydown", (e) => this._key(e));
    addEventListener("gamepadconnected", (e) => this._gamepadStatus(e.gamepad));
    addEventListener("gamepaddisconnected", () => this._gamepadStatus(null));
  }

  _slider(id, outputId, format, scale) {
    const input = document.getElementById(id);
    const output = document.getElementById(outputId);
    const name = { "clutch-pedal": "clutch_pedal", "engine-brake": "engine_brake_stage" }[id] ?? id;
    input.addEventListener("input", (e) => {
      this.onInput(e.timeStamp);
      const value = Number(input.value) / scale;
      output.textContent = format(value);
      this.touched[name] = performance.now();
      this.send({ [name]: value });
    });
    return { input, output, format, scale };
  }

  /** The gear buttons and the engine brake's stages for the live run's truck (GET /api/trucks). */
  setTruck(truck) {
    if (truck.gears === this.gears && String(truck.engine_brake_stages) === this.sliders.engine_brake_stage.input.max) {
      return;
    }
    const names = ["N", "D", ...Array.from({ length: truck.gears }, (_, i) => String(i + 1))];
    this.gears = truck.gears;
    this.gearBox.replaceChildren(...names.map((name) => {
      const button = document.createElement("button");
      button.type = "button";
      button.textContent = name;
      button.dataset.gear = name;
      button.setAttribute("aria-pressed", "false");
      button.setAttribute("aria-label", name === "N" ? "neutral" : name === "D" ? "drive (automated)" : `gear ${name}`);
      button.addEventListener("click", (e) => {
        this.onInput(e.timeStamp);
        this.send({ gear: name === "N" || name === "D" ? name : Number(name) });
      });
      return button;
    }));
    this.sliders.engine_brake_stage.input.max = String(truck.engine_brake_stages);
  }

  /** A partial update of the controls; on a run the driver model drives, it takes over in D. */
  send(update) {
    if (!this.enabled) return;
    const body = this.byModel && update.gear === undefined ? { gear: "D", ...update } : update;
    this.sender.update(body);
  }

  setEnabled(enabled) {
    this.enabled = enabled;
    this.fieldset.disabled = !enabled;
  }

  /** Released pedals on the page (the connection is lost; the server releases them when the lease lapses). */
  safeState() {
    for (const name of ["pedal", "brake", "retarder"]) this._showSlider(name, 0);
  }

  _acked(result) {
    if (result?.result?.controls) Object.assign(this.person, result.result.controls);
    this.onMessage("");
  }

  _refused(error) {
    this.onMessage(error.message, true);
  }

  _showSlider(name, value) {
    const s = this.sliders[name];
    s.input.value = String(Math.round(value * s.scale));
    s.output.textContent = s.format(value);
  }

  _held(name) {
    return performance.now() - (this.touched[name] ?? -1e9) < HOLD_MS;
  }

  /** The frame's view of the controls (the driver model's pedals on a profile run). */
  show(values, state) {
    if (state?.controls) this.person = { ...state.controls };
    this.byModel = state?.selector === "auto";
    this.takeOver.hidden = !this.byModel;
    this.engaged = values?.gear ?? 0;
    if (values) {
      for (const name of ["pedal", "brake"]) if (!this._held(name)) this._showSlider(name, values[name] ?? 0);
    }
    for (const name of ["clutch_pedal", "engine_brake_stage", "retarder"]) {
      if (!this._held(name)) this._showSlider(name, this.person[name]);
    }
    this.clutchManual.checked = this.person.clutch === "pedal";
    this.sliders.clutch_pedal.input.disabled = this.person.clutch !== "pedal";
    const selector = state?.selector ?? "—";
    this.selectorOut.textContent = selector;
    const chosen = this.byModel ? null : String(this.person.gear);
    for (const b of this.gearBox.children) b.setAttribute("aria-pressed", String(b.dataset.gear === chosen));
    const setKmh = values?.cruise_set_kmh ?? 0;
    this.cruiseOut.textContent = state?.lamps?.cruise ? `active at ${setKmh.toFixed(0)} km/h`
      : setKmh > 0 ? `set ${setKmh.toFixed(0)} km/h, not active` : "off";
  }

  _key(e) {
    if (!this.enabled || e.ctrlKey || e.altKey || e.metaKey || typing(e.target)) return;
    const pedal = Number(this.sliders.pedal.input.value) / 100;
    const brake = Number(this.sliders.brake.input.value) / 100;
    let update = null;
    switch (e.key) {
      case "ArrowUp":
        update = brake > 0 ? { brake: 0 } : { pedal: Math.min(pedal + KEY_STEP, 1) };
        break;
      case "ArrowDown":
        update = pedal > 0 ? { pedal: Math.max(pedal - KEY_STEP, 0) } : { brake: Math.min(brake + KEY_STEP, 1) };
        break;
      case " ":
        if (e.target instanceof HTMLButtonElement) return;
        update = { pedal: 0, brake: 0 };
        break;
      case "PageUp":
      case "PageDown":
        update = { gear: this._nextGear(e.key === "PageUp" ? 1 : -1) };
        break;
      case "n": case "N":
        update = { gear: "N" };
        break;
      case "d": case "D":
        update = { gear: "D" };
        break;
      case "c": case "C":
        update = { cruise: document.getElementById("lamp-cruise").dataset.on === "true" ? "off" : "set" };
        break;
      default:
        return;
    }
    e.preventDefault();
    this.onInput(e.timeStamp);
    for (const [name, value] of Object.entries(update)) {
      if (name in this.sliders) {
        this._showSlider(name, value);
        this.touched[name] = performance.now();
      }
    }
    this.send(update);
  }

  _nextGear(direction) {
    const gear = this.person.gear;
    const now = gear === "N" ? 0 : gear === "D" || this.byModel ? this.engaged : gear;
    const next = Math.min(Math.max(now + direction, 0), this.gears);
    return next === 0 ? "N" : next;
  }

  /** Read a connected gamepad's triggers (right: accelerator, left: brake); called once per animation frame. */
  pollGamepad() {
    const pad = navigator.getGamepads?.().find((g) => g && g.connected);
    if (!pad || !this.enabled) return;
    const read = (index) => pad.buttons[index]?.value ?? 0;
    const update = {};
    for (const [name, index] of [["pedal", 7], ["brake", 6]]) {
      const value = Math.round(read(index) * 100) / 100;
      if (this.gamepad[name] === null || Math.abs(value - this.gamepad[name]) > GAMEPAD_DEADBAND) {
        this.gamepad[name] = value;
        update[name] = value;
        this._showSlider(name, value);
        this.touched[name] = performance.now();
      }
    }
    if (Object.keys(update).length) this.send(update);
  }

  _gamepadStatus(pad) {
    document.getElementById("gamepad-status").textContent = pad
      ? `Gamepad: ${pad.id} (right trigger accelerator, left trigger brake)` : "Gamepad: none connected";
    this.gamepad = { pedal: null, brake: null };
  }
}
