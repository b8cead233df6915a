// Orbit camera around a target, world z up (PROTOCOL.md `camera`). The eye and
// target are the state (so a camera restored from the URL is sent back exactly);
// orbit, pan and zoom derive the spherical angles from them on every step.

const DEG = Math.PI / 180;
const MAX_ELEVATION = 89 * DEG; // up [0,0,1] must never be parallel to the view direction

const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
const scale = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const len = (a) => Math.sqrt(dot(a, a));
const norm = (a) => {
  const l = len(a);
  return l > 0 ? scale(a, 1 / l) : [0, 0, 0];
};

export class OrbitCamera {
  constructor() {
    this.eye = [0, -3, 0];
    this.target = [0, 0, 0];
    this.up = [0, 0, 1];
    this.projection = 'perspective';
    this.fovYDeg = 40;
    this.orthoHeight = 1;
    this.extent = 1; // diagonal of the volume, bounds the zoom
  }

  /** Sets the camera from a PROTOCOL.md camera object (e.g. `opened.camera`). */
  set(cam) {
    this.eye = [...cam.eye];
    this.target = [...cam.target];
    this.up = cam.up ? [...cam.up] : [0, 0, 1];
    this.projection = cam.projection || 'perspective';
    if (cam.fov_y_deg) this.fovYDeg = cam.fov_y_deg;
    if (cam.ortho_height) this.orthoHeight = cam.ortho_height;
  }

  /** The `camera` message body (without type/id). */
  message() {
    const m = { eye: this.eye, target: this.target, up: this.up, projection: this.projection };
    if (this.projection === 'orthographic') m.ortho_height = this.orthoHeight;
    else m.fov_y_deg = this.fovYDeg;
    return m;
  }

  distance() {
    return len(sub(this.eye, this.target));
  }

  /** Rotates by `dAz`, `dEl` radians around the target (turntable about world z). */
  orbit(dAz, dEl) {
    const off = sub(this.eye, this.target);
    const r = len(off) || 1;
    let az = Math.atan2(off[1], off[0]);
    let el = Math.asin(Math.max(-1, Math.min(1, off[2] / r)));
    az += dAz;
    el = Math.max(-MAX_ELEVATION, Math.min(MAX_ELEVATION, el + dEl));
    this.eye = add(this.target, [r * Math.cos(el) * Math.cos(az), r * Math.cos(el) * Math.sin(az), r * Math.sin(el)]);
  }

  /** World units per pixel at the target for a viewport `heightPx` pixels high. */
  worldPerPixel(heightPx) {
    const h = this.projection === 'orthographic'
      ? this.orthoHeight
      : 2 * this.distance() * Math.tan((this.fovYDeg * DEG) / 2);
    return h / Math.max(1, heightPx);
  }

  /** Moves eye and target so that the scene follows the pointer by (dx, dy) pixels. */
  pan(dx, dy, heightPx) {
    const f = norm(sub(this.target, this.eye));
    let right = cross(f, this.up);
    if (len(right) < 1e-9) right = [1, 0, 0];
    right = norm(right);
    const camUp = cross(right, f);
    const s = this.worldPerPixel(heightPx);
    const d = add(scale(right, -dx * s), scale(camUp, dy * s));
    this.eye = add(this.eye, d);
    this.target = add(this.target, d);
  }

  /** Multiplies the distance (or orthographic height) by `factor` (< 1 zooms in). */
  zoom(factor) {
    if (!(factor > 0) || !Number.isFinite(factor)) return;
    if (this.projection === 'orthographic') {
      this.orthoHeight = Math.max(this.extent * 1e-3, Math.min(this.extent * 50, this.orthoHeight * factor));
      return;
    }
    const off = sub(this.eye, this.target);
    const r = len(off) || 1;
    const nr = Math.max(this.extent * 0.02, Math.min(this.extent * 30, r * factor));
    this.eye = add(this.target, scale(off, nr / r));
  }
}

/** Rounds to 6 significant digits (compact URL state; restore sends these exact values). */
export function roundSig(v, digits = 6) {
  if (!Number.isFinite(v) || v === 0) return 0;
  return Number(v.toPrecision(digits));
}
