/** The page's own figures: animation-frame intervals, drawing time per frame, frames received and drawn,
 * and input latency (an input event's time stamp to the end of the next frame that drew it). */

const KEEP = 2000;

function percentile(values, p) {
  if (!values.length) return null;
  const sorted = [...values].sort((a, b) => a - b);
  return sorted[Math.min(sorted.length - 1, Math.floor((p / 100) * sorted.length))];
}

function summary(values) {
  return { n: values.length, p50: percentile(values, 50), p95: percentile(values, 95),
    max: values.length ? Math.max(...values) : null };
}

export class PerfStats {
  constructor() {
    this.intervals = [];
    this.work = [];
    this.latency = [];
    this.framesDrawn = 0;
    this.animationFrames = 0;
    this._last = null;
    this._inputs = [];
  }

  reset() {
    this.intervals.length = this.work.length = this.latency.length = 0;
    this.framesDrawn = this.animationFrames = 0;
    this._last = null;
  }

  /** An input event happened at `timeStamp` (performance.now() time base). */
  input(timeStamp) {
    this._inputs.push(timeStamp);
  }

  /** One animation frame: it started at `start`, ended at `end`, and drew a new frame or not. */
  frame(start, end, drewFrame) {
    this.animationFrames += 1;
    if (drewFrame) this.framesDrawn += 1;
    if (this._last !== null) this._keep(this.intervals, start - this._last);
    this._last = start;
    this._keep(this.work, end - start);
    for (const t of this._inputs.splice(0)) this._keep(this.latency, end - t);
  }

  _keep(list, value) {
    list.push(value);
    if (list.length > KEEP) list.shift();
  }

  report(framesReceived) {
    return { frame_interval_ms: summary(this.intervals), frame_work_ms: summary(this.work),
      input_latency_ms: summary(this.latency), frames_received: framesReceived, frames_drawn: this.framesDrawn,
      animation_frames: this.animationFrames };
  }
}
