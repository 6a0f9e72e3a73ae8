/** The traces' memory: simulated time and every signal's values in typed arrays, thinned when full. */

const CAPACITY = 65536;

/** Points in time order; when full, the older half keeps every second point, so a long window stays
 * covered at a coarser step while the newest data keeps its full resolution. */
export class History {
  constructor(capacity = CAPACITY) {
    this.capacity = capacity;
    this.reset([]);
  }

  reset(names) {
    this.names = names;
    this.length = 0;
    this.version = 0;
    this.t = new Float64Array(this.capacity);
    this.columns = new Map(names.map((n) => [n, new Float32Array(this.capacity)]));
  }

  /** Append one frame's values at time t; a time before the newest point is ignored. */
  push(t, values) {
    if (this.length && t <= this.t[this.length - 1]) return;
    if (this.length === this.capacity) this._thin();
    const i = this.length++;
    this.t[i] = t;
    for (const [name, column] of this.columns) column[i] = values[name] ?? NaN;
    this.version += 1;
  }

  /** Forget the points after time t (a restore went back to t). */
  truncateAfter(t) {
    let n = this.length;
    while (n > 0 && this.t[n - 1] > t) n -= 1;
    this.length = n;
    this.version += 1;
  }

  time() {
    return this.t.subarray(0, this.length);
  }

  column(name) {
    return this.columns.get(name)?.subarray(0, this.length) ?? null;
  }

  get lastTime() {
    return this.length ? this.t[this.length - 1] : 0;
  }

  /** The value of `name` at the last point not after time t (for a replay's instruments). */
  valueAt(name, t) {
    const column = this.columns.get(name);
    if (!column || !this.length) return NaN;
    let lo = 0;
    let hi = this.length - 1;
    while (lo < hi) {
      const mid = (lo + hi + 1) >> 1;
      if (this.t[mid] <= t) lo = mid;
      else hi = mid - 1;
    }
    return column[lo];
  }

  _thin() {
    const half = this.length >> 1;
    const arrays = [this.t, ...this.columns.values()];
    for (const a of arrays) {
      let j = 0;
      for (let i = 0; i < half; i += 2) a[j++] = a[i];
      a.copyWithin(j, half, this.length);
    }
    this.length = (half >> 1) + (half & 1) + (this.length - half);
  }
}
