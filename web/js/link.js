/** The WebSocket /ws: newest frame, events, replies to what the page sends, and reconnection by itself. */

import { ApiError, identify } from "./api.js";

const RETRY_MS = [250, 500, 1000, 2000, 3000];
const PING_MS = 2000; // the holder's pings renew its lease (a sign of life): this page is open and running
const UNKNOWN_CLIENT = 4403; // the server does not know this page's id (it restarted): ask for a new one

/** Events it dispatches: `status` (detail: connecting | open | closed), `frame` (detail: the frame). */
export class Link extends EventTarget {
  constructor(rateHz) {
    super();
    this.rateHz = rateHz;
    this.status = "connecting";
    this.frame = null;
    this.received = 0;
    this._pending = [];
    this._attempt = 0;
    this._socket = null;
    this._pinger = null;
  }

  /** Open the socket as this page's client (its id from the server first), and again whenever it closes. */
  connect(fresh = false) {
    this._setStatus("connecting");
    identify(fresh).then((me) => this._open(me), () => this._retry());
  }

  _retry(fresh = false) {
    const delay = RETRY_MS[Math.min(this._attempt++, RETRY_MS.length - 1)];
    setTimeout(() => this.connect(fresh), delay);
  }

  _open(me) {
    const scheme = location.protocol === "https:" ? "wss:" : "ws:";
    const socket = new WebSocket(`${scheme}//${location.host}/ws?client_id=${encodeURIComponent(me.client_id)}`);
    this._socket = socket;
    socket.onopen = () => {
      this._attempt = 0;
      this._setStatus("open");
      this.send({ rate_hz: this.rateHz }).catch(() => {});
      this._pinger = setInterval(() => this.send({ ping: Date.now() }).catch(() => {}), PING_MS);
    };
    socket.onmessage = (message) => this._receive(JSON.parse(message.data));
    socket.onclose = (event) => {
      clearInterval(this._pinger);
      for (const waiting of this._pending.splice(0)) waiting.reject(new ApiError(0, "connection lost"));
      this._setStatus("closed");
      this._retry(event.code === UNKNOWN_CLIENT);
    };
  }

  /** Send a message; resolves to the server's ack or pong, rejects with its error (as ApiError). */
  send(message) {
    if (this.status !== "open") return Promise.reject(new ApiError(0, "not connected to the bench"));
    return new Promise((resolve, reject) => {
      this._pending.push({ resolve, reject });
      this._socket.send(JSON.stringify(message));
    });
  }

  /** Ask for frames at another rate (1..200 Hz). */
  setRate(rateHz) {
    this.rateHz = rateHz;
    return this.send({ rate_hz: rateHz });
  }

  _receive(message) {
    if (message.type === "frame") {
      this.frame = message;
      this.received += 1;
      this.dispatchEvent(new CustomEvent("frame", { detail: message }));
      return;
    }
    if (message.type === "hello") return;
    const waiting = this._pending.shift();
    if (!waiting) return;
    if (message.type === "error") waiting.reject(new ApiError(message.status, message.message, message.reason));
    else waiting.resolve(message);
  }

  _setStatus(status) {
    this.status = status;
    this.dispatchEvent(new CustomEvent("status", { detail: status }));
  }
}
