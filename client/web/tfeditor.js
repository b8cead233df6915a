// Transfer-function editor: a canvas over the dataset histogram (log-scaled counts).
// The horizontal axis is the histogram's value range (store units); the TF's x in
// [0, 1] maps onto its domain [lo, hi] (window/level move the domain, so the curve
// slides over the fixed histogram). The vertical axis is opacity on a square-root
// scale (the useful opacities per voxel step are small). Points: drag to move, double
// click to add, right click or Delete to remove; the selected point's colour is edited
// outside (onSelect / setSelectedColor).

const HIT_RADIUS = 9; // CSS pixels
const BAR_HEIGHT = 12; // colour strip below the plot
const PAD_X = 7; // the end points stay grabbable

export class TFEditor {
  constructor(canvas, { onChange, onSelect } = {}) {
    this.canvas = canvas;
    this.ctx = canvas.getContext('2d');
    this.onChange = onChange || (() => {});
    this.onSelect = onSelect || (() => {});
    this.points = [{ x: 0, rgba: [0, 0, 0, 0] }, { x: 1, rgba: [1, 1, 1, 0.1] }];
    this.domain = [0, 1];
    this.range = [0, 1];
    this.counts = null;
    this.selected = -1;
    this.hover = -1;
    this.drag = null;
    this.cssW = 0;
    this.cssH = 0;
    canvas.tabIndex = 0;
    canvas.addEventListener('pointerdown', (e) => this.#down(e));
    canvas.addEventListener('pointermove', (e) => this.#move(e));
    canvas.addEventListener('pointerup', (e) => this.#up(e));
    canvas.addEventListener('pointercancel', (e) => this.#up(e));
    canvas.addEventListener('pointerleave', () => {
      if (!this.drag) {
        this.hover = -1;
        this.draw();
      }
    });
    canvas.addEventListener('dblclick', (e) => this.#dblclick(e));
    canvas.addEventListener('contextmenu', (e) => this.#contextmenu(e));
    canvas.addEventListener('keydown', (e) => this.#keydown(e));
    new ResizeObserver(() => this.draw()).observe(canvas);
  }

  /** histogram: {range: [lo, hi], counts: [256]} from `opened.dataset`. */
  setHistogram(histogram, valueRange) {
    this.counts = histogram && Array.isArray(histogram.counts) ? histogram.counts : null;
    const r = (histogram && histogram.range) || valueRange || [0, 1];
    this.range = r[1] > r[0] ? [r[0], r[1]] : [r[0], r[0] + 1];
    this.draw();
  }

  setTF(points, domain) {
    this.points = points.map((p) => ({ x: p.x, rgba: [...p.rgba] }));
    this.domain = [...domain];
    this.selected = -1;
    this.onSelect(null);
    this.draw();
  }

  setDomain(domain) {
    this.domain = [...domain];
    this.draw();
  }

  setSelectedColor(rgb) {
    if (this.selected < 0) return;
    const p = this.points[this.selected];
    p.rgba = [rgb[0], rgb[1], rgb[2], p.rgba[3]];
    this.draw();
    this.#changed();
  }

  /** Point i's position in CSS pixels of the canvas (tests drive the editor with it). */
  pointPosition(i) {
    const p = this.points[i];
    return p ? [this.#xToPx(p.x), this.#alphaToPy(p.rgba[3])] : null;
  }

  selectedPoint() {
    return this.selected >= 0 ? this.points[this.selected] : null;
  }

  // --- coordinates (CSS pixels of the plot area) ---
  #plotH() {
    return Math.max(10, this.cssH - BAR_HEIGHT - 2);
  }
  #valueToPx(v) {
    return PAD_X + ((v - this.range[0]) / (this.range[1] - this.range[0])) * (this.cssW - 2 * PAD_X);
  }
  #pxToValue(px) {
    return this.range[0] + ((px - PAD_X) / (this.cssW - 2 * PAD_X)) * (this.range[1] - this.range[0]);
  }
  #xToPx(x) {
    return this.#valueToPx(this.domain[0] + x * (this.domain[1] - this.domain[0]));
  }
  #pxToX(px) {
    return (this.#pxToValue(px) - this.domain[0]) / (this.domain[1] - this.domain[0]);
  }
  #alphaToPy(a) {
    return this.#plotH() * (1 - Math.sqrt(Math.max(0, Math.min(1, a))));
  }
  #pyToAlpha(py) {
    const t = 1 - Math.max(0, Math.min(this.#plotH(), py)) / this.#plotH();
    return Math.round(t * t * 1e4) / 1e4;
  }
  #eventPos(e) {
    const r = this.canvas.getBoundingClientRect();
    return [e.clientX - r.left, e.clientY - r.top];
  }
  #hit(px, py) {
    let best = -1;
    let bestD = HIT_RADIUS;
    this.points.forEach((p, i) => {
      const d = Math.hypot(this.#xToPx(p.x) - px, this.#alphaToPy(p.rgba[3]) - py);
      if (d <= bestD) {
        best = i;
        bestD = d;
      }
    });
    return best;
  }

  // --- events ---
  #down(e) {
    const [px, py] = this.#eventPos(e);
    const i = this.#hit(px, py);
    if (e.button === 2) return; // handled by contextmenu
    this.canvas.focus({ preventScroll: true });
    this.#select(i);
    if (i >= 0 && e.button === 0) {
      this.drag = { index: i, pointerId: e.pointerId };
      this.canvas.setPointerCapture(e.pointerId);
      e.preventDefault();
    }
  }
  #move(e) {
    const [px, py] = this.#eventPos(e);
    if (this.drag && this.drag.pointerId === e.pointerId) {
      const i = this.drag.index;
      const lo = i > 0 ? this.points[i - 1].x : 0;
      const hi = i < this.points.length - 1 ? this.points[i + 1].x : 1;
      const x = Math.round(Math.max(lo, Math.min(hi, this.#pxToX(px))) * 1e4) / 1e4;
      const p = this.points[i];
      p.x = x;
      p.rgba[3] = this.#pyToAlpha(py);
      this.draw();
      this.#changed();
      return;
    }
    const h = this.#hit(px, py);
    if (h !== this.hover) {
      this.hover = h;
      this.canvas.style.cursor = h >= 0 ? 'grab' : 'crosshair';
      this.draw();
    }
  }
  #up(e) {
    if (this.drag && this.drag.pointerId === e.pointerId) {
      this.drag = null;
      this.onSelect(this.selectedPoint());
    }
  }
  #dblclick(e) {
    const [px, py] = this.#eventPos(e);
    if (this.#hit(px, py) >= 0 || this.points.length >= 1024) return;
    const x = Math.round(Math.max(0, Math.min(1, this.#pxToX(px))) * 1e4) / 1e4;
    const rgb = this.#colorAt(x);
    let at = this.points.findIndex((p) => p.x > x);
    if (at < 0) at = this.points.length;
    this.points.splice(at, 0, { x, rgba: [...rgb, this.#pyToAlpha(py)] });
    this.#select(at);
    this.draw();
    this.#changed();
  }
  #contextmenu(e) {
    e.preventDefault();
    const [px, py] = this.#eventPos(e);
    const i = this.#hit(px, py);
    if (i >= 0) this.removePoint(i);
  }
  #keydown(e) {
    if ((e.key === 'Delete' || e.key === 'Backspace') && this.selected >= 0) {
      e.preventDefault();
      e.stopPropagation();
      this.removePoint(this.selected);
    }
  }

  removePoint(i) {
    if (this.points.length <= 2 || i < 0 || i >= this.points.length) return;
    this.points.splice(i, 1);
    this.#select(-1);
    this.draw();
    this.#changed();
  }

  #select(i) {
    this.selected = i;
    this.onSelect(this.selectedPoint());
    this.draw();
  }

  #changed() {
    this.onChange(this.points.map((p) => ({ x: p.x, rgba: [...p.rgba] })), [...this.domain]);
  }

  #colorAt(x) {
    const pts = this.points;
    if (x <= pts[0].x) return pts[0].rgba.slice(0, 3);
    for (let i = 1; i < pts.length; i++) {
      if (x <= pts[i].x) {
        const a = pts[i - 1];
        const b = pts[i];
        const t = b.x > a.x ? (x - a.x) / (b.x - a.x) : 1;
        return [0, 1, 2].map((k) => a.rgba[k] + t * (b.rgba[k] - a.rgba[k]));
      }
    }
    return pts[pts.length - 1].rgba.slice(0, 3);
  }

  // --- drawing ---
  draw() {
    const c = this.canvas;
    const dpr = window.devicePixelRatio || 1;
    const w = c.clientWidth;
    const h = c.clientHeight;
    if (!w || !h) return;
    if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) {
      c.width = Math.round(w * dpr);
      c.height = Math.round(h * dpr);
    }
    this.cssW = w;
    this.cssH = h;
    const g = this.ctx;
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    const plotH = this.#plotH();
    g.fillStyle = '#11151c';
    g.fillRect(0, 0, w, plotH);

    // opacity grid (square-root scale)
    g.strokeStyle = 'rgba(255,255,255,0.07)';
    g.fillStyle = 'rgba(255,255,255,0.35)';
    g.font = '10px system-ui, sans-serif';
    g.lineWidth = 1;
    g.textAlign = 'right';
    for (const a of [0.02, 0.1, 0.3, 0.6]) {
      const y = Math.round(this.#alphaToPy(a)) + 0.5;
      g.beginPath();
      g.moveTo(0, y);
      g.lineTo(w, y);
      g.stroke();
      g.fillText(String(a), w - PAD_X, y - 2);
    }
    g.textAlign = 'left';

    // histogram, log-scaled counts
    if (this.counts && this.counts.length) {
      const n = this.counts.length;
      const maxLog = Math.log1p(Math.max(...this.counts)) || 1;
      g.fillStyle = 'rgba(140,160,190,0.35)';
      const bw = (w - 2 * PAD_X) / n;
      for (let i = 0; i < n; i++) {
        const hh = (Math.log1p(this.counts[i]) / maxLog) * plotH;
        if (hh > 0) g.fillRect(PAD_X + i * bw, plotH - hh, Math.max(1, bw - 0.3), hh);
      }
    }

    // domain (window) bounds
    const d0 = this.#xToPx(0);
    const d1 = this.#xToPx(1);
    g.fillStyle = 'rgba(0,0,0,0.35)';
    if (d0 > 0) g.fillRect(0, 0, Math.min(w, d0), plotH);
    if (d1 < w) g.fillRect(Math.max(0, d1), 0, w - Math.max(0, d1), plotH);

    // curve, filled with the TF colours
    const pts = this.points;
    const xs = pts.map((p) => this.#xToPx(p.x));
    const ys = pts.map((p) => this.#alphaToPy(p.rgba[3]));
    const grad = g.createLinearGradient(0, 0, w, 0);
    const stop = (px, rgba, alpha) => {
      const t = Math.max(0, Math.min(1, px / w));
      grad.addColorStop(t, css(rgba, alpha));
    };
    stop(0, pts[0].rgba, 0.55);
    pts.forEach((p, i) => stop(xs[i], p.rgba, 0.55));
    stop(w, pts[pts.length - 1].rgba, 0.55);
    g.beginPath();
    g.moveTo(Math.min(0, xs[0]), plotH);
    g.lineTo(Math.min(0, xs[0]), ys[0]);
    pts.forEach((p, i) => g.lineTo(xs[i], ys[i]));
    g.lineTo(Math.max(w, xs[xs.length - 1]), ys[ys.length - 1]);
    g.lineTo(Math.max(w, xs[xs.length - 1]), plotH);
    g.closePath();
    g.fillStyle = grad;
    g.fill();
    g.beginPath();
    g.moveTo(Math.min(0, xs[0]), ys[0]);
    pts.forEach((p, i) => g.lineTo(xs[i], ys[i]));
    g.lineTo(Math.max(w, xs[xs.length - 1]), ys[ys.length - 1]);
    g.strokeStyle = 'rgba(235,240,250,0.9)';
    g.lineWidth = 1.5;
    g.stroke();

    // points
    pts.forEach((p, i) => {
      const sel = i === this.selected;
      const hov = i === this.hover;
      g.beginPath();
      g.arc(xs[i], ys[i], sel ? 6 : hov ? 5.5 : 4.5, 0, Math.PI * 2);
      g.fillStyle = css(p.rgba, 1);
      g.fill();
      g.lineWidth = sel ? 2.5 : 1.5;
      g.strokeStyle = sel ? '#4fb3ff' : '#e8ecf3';
      g.stroke();
    });

    // colour strip: the TF colour premultiplied by (boosted) opacity over black
    const barY = plotH + 2;
    const cg = g.createLinearGradient(0, 0, w, 0);
    pts.forEach((p, i) => {
      const t = Math.max(0, Math.min(1, xs[i] / w));
      const k = Math.min(1, 0.25 + Math.sqrt(p.rgba[3]) * 1.5);
      cg.addColorStop(t, css(p.rgba.map((v, j) => (j < 3 ? v * k : 1)), 1));
    });
    g.fillStyle = cg;
    g.fillRect(0, barY, w, BAR_HEIGHT);

    // readout of the selected / hovered point
    const i = this.selected >= 0 ? this.selected : this.hover;
    if (i >= 0 && i < pts.length) {
      const p = pts[i];
      const v = this.domain[0] + p.x * (this.domain[1] - this.domain[0]);
      g.fillStyle = 'rgba(230,236,245,0.9)';
      g.font = '11px system-ui, sans-serif';
      g.fillText(`value ${fmt(v)}  opacity ${p.rgba[3].toFixed(3)}`, 6, 13);
    }
  }
}

function css(rgba, alpha) {
  const c = (v) => Math.round(Math.max(0, Math.min(1, v)) * 255);
  return `rgba(${c(rgba[0])},${c(rgba[1])},${c(rgba[2])},${alpha})`;
}

function fmt(v) {
  const a = Math.abs(v);
  if (a >= 1000 || a === 0) return v.toFixed(0);
  if (a >= 10) return v.toFixed(1);
  return v.toPrecision(3);
}
