// Fixed-size buffers for the live plots: memory never grows with the length of a run.

/** A ring of `capacity` rows over named Float64Array columns; the oldest row is overwritten. */
export class Ring {
  constructor(capacity, names) {
    this.capacity = capacity;
    this.names = names;
    this.cols = Object.fromEntries(names.map((n) => [n, new Float64Array(capacity)]));
    this.start = 0; // index of the oldest row
    this.length = 0;
  }

  clear() {
    this.start = 0;
    this.length = 0;
  }

  push(row) {
    const i = (this.start + this.length) % this.capacity;
    for (const n of this.names) this.cols[n][i] = row[n];
    if (this.length < this.capacity) this.length += 1;
    else this.start = (this.start + 1) % this.capacity;
  }

  /** Append columnar data ({name: array}); only the last `capacity` rows can survive. */
  pushColumns(columns, count) {
    const skip = Math.max(0, count - this.capacity);
    for (let k = skip; k < count; k += 1) {
      const i = (this.start + this.length) % this.capacity;
      for (const n of this.names) this.cols[n][i] = columns[n][k];
      if (this.length < this.capacity) this.length += 1;
      else this.start = (this.start + 1) % this.capacity;
    }
  }

  /** Value of column `name` at logical row `k` (0 = oldest). */
  at(name, k) {
    return this.cols[name][(this.start + k) % this.capacity];
  }

  last(name) {
    return this.length ? this.at(name, this.length - 1) : NaN;
  }

  /** First logical row whose `name` value is >= `value` (the column must be non-decreasing). */
  lowerBound(name, value) {
    let lo = 0;
    let hi = this.length;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      if (this.at(name, mid) < value) lo = mid + 1;
      else hi = mid;
    }
    return lo;
  }
}

/**
 * Whole-run overview in fixed memory: keeps every `stride`-th row; when full, it drops every
 * other row and doubles the stride, so it always spans the whole run with <= capacity rows.
 */
export class Decimator {
  constructor(capacity, names) {
    this.capacity = capacity;
    this.names = names;
    this.cols = Object.fromEntries(names.map((n) => [n, new Float64Array(capacity)]));
    this.length = 0;
    this.stride = 1;
    this.seen = 0;
  }

  clear() {
    this.length = 0;
    this.stride = 1;
    this.seen = 0;
  }

  push(row) {
    const keep = this.seen % this.stride === 0;
    this.seen += 1;
    if (!keep) return;
    if (this.length === this.capacity) {
      for (const n of this.names) {
        const c = this.cols[n];
        for (let k = 0; k < this.capacity / 2; k += 1) c[k] = c[2 * k];
      }
      this.length = this.capacity / 2;
      this.stride *= 2;
    }
    for (const n of this.names) this.cols[n][this.length] = row[n];
    this.length += 1;
  }

  at(name, k) {
    return this.cols[name][k];
  }
}

/**
 * Reusable output arrays for plotly: copy a slice of a buffer (with a stride) into a
 * preallocated Float64Array and hand plotly a view of it, so a redraw allocates nothing big.
 */
export class Scratch {
  constructor(capacity, names) {
    this.capacity = capacity;
    this.out = Object.fromEntries(names.map((n) => [n, new Float64Array(capacity)]));
  }

  /** Rows [from, to) of `buf` every `step` rows, mapped through fn(name, value) if given. */
  fill(buf, from, to, step, names, fn) {
    let m = 0;
    for (let k = from; k < to && m < this.capacity; k += step, m += 1) {
      for (const n of names) {
        const v = buf.at(n, k);
        this.out[n][m] = fn ? fn(n, v) : v;
      }
    }
    return m;
  }

  view(name, count) {
    return this.out[name].subarray(0, count);
  }
}
