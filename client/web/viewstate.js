// The shareable view state in the URL hash: `#v=` + base64url(JSON) of a small object
//   d: dataset name
//   c: [eye x, y, z, target x, y, z] (6 significant digits)
//   o: orthographic height (orthographic projection only), f: fov_y_deg (if not 40)
//   t: a preset name, or {p: [[x, r, g, b, a], ...], d: [lo, hi]} (edited points, domain)
//   m: mode "dvr" | "mip" | "iso", i: iso value (if chosen), s: shading 0/1
//   l: slices [on 0/1, axial, coronal, sagittal positions]
// Unknown keys are ignored and bad values dropped, so an old or hand-edited link still opens.

import { roundSig } from './camera.js';
import { MODES } from './protocol.js';

const HASH_KEY = 'v=';

function toBase64Url(str) {
  const bytes = new TextEncoder().encode(str);
  let bin = '';
  for (const b of bytes) bin += String.fromCharCode(b);
  return btoa(bin).replace(/\+/g, '-').replace(/\//g, '_').replace(/=+$/, '');
}

function fromBase64Url(s) {
  const b64 = s.replace(/-/g, '+').replace(/_/g, '/') + '='.repeat((4 - (s.length % 4)) % 4);
  const bin = atob(b64);
  const bytes = Uint8Array.from(bin, (c) => c.charCodeAt(0));
  return new TextDecoder().decode(bytes);
}

const r4 = (v) => Math.round(v * 1e4) / 1e4;
const finite = (v) => typeof v === 'number' && Number.isFinite(v);

/** state: {dataset, camera: {eye, target, projection, fovYDeg, orthoHeight}, tf, mode, iso, shading, slices} */
export function encodeViewState(state) {
  const o = {};
  if (state.dataset) o.d = state.dataset;
  if (state.camera) {
    const c = state.camera;
    o.c = [...c.eye, ...c.target].map((v) => roundSig(v));
    if (c.projection === 'orthographic') o.o = roundSig(c.orthoHeight);
    else if (c.fovYDeg && c.fovYDeg !== 40) o.f = roundSig(c.fovYDeg);
  }
  if (state.tf) {
    if (state.tf.preset) o.t = state.tf.preset;
    else if (state.tf.points) {
      o.t = { p: state.tf.points.map((p) => [r4(p.x), ...p.rgba.map(r4)]) };
      if (state.tf.domain) o.t.d = state.tf.domain.map((v) => roundSig(v));
    }
  }
  if (state.mode) o.m = state.mode;
  if (finite(state.iso)) o.i = roundSig(state.iso);
  if (typeof state.shading === 'boolean') o.s = state.shading ? 1 : 0;
  if (state.slices) o.l = [state.slices.on ? 1 : 0, ...state.slices.positions.map(r4)];
  return HASH_KEY + toBase64Url(JSON.stringify(o));
}

/** Parses a location.hash; returns the same shape as encodeViewState's input (fields may be absent). */
export function decodeViewState(hash) {
  const h = (hash || '').replace(/^#/, '');
  if (!h.startsWith(HASH_KEY)) return {};
  let o;
  try {
    o = JSON.parse(fromBase64Url(h.slice(HASH_KEY.length)));
  } catch {
    return {};
  }
  if (!o || typeof o !== 'object') return {};
  const s = {};
  if (typeof o.d === 'string' && o.d.length <= 64) s.dataset = o.d;
  if (Array.isArray(o.c) && o.c.length === 6 && o.c.every(finite)) {
    s.camera = { eye: o.c.slice(0, 3), target: o.c.slice(3, 6), projection: 'perspective' };
    if (finite(o.o) && o.o > 0) {
      s.camera.projection = 'orthographic';
      s.camera.orthoHeight = o.o;
    }
    if (finite(o.f) && o.f > 0 && o.f < 180) s.camera.fovYDeg = o.f;
  }
  if (typeof o.t === 'string') s.tf = { preset: o.t };
  else if (o.t && Array.isArray(o.t.p) && o.t.p.length >= 1 && o.t.p.length <= 1024) {
    const pts = o.t.p
      .filter((p) => Array.isArray(p) && p.length === 5 && p.every(finite))
      .map((p) => ({ x: clamp01(p[0]), rgba: p.slice(1).map(clamp01) }))
      .sort((a, b) => a.x - b.x);
    if (pts.length) {
      s.tf = { points: pts };
      if (Array.isArray(o.t.d) && o.t.d.length === 2 && o.t.d.every(finite) && o.t.d[0] < o.t.d[1]) s.tf.domain = o.t.d;
    }
  }
  if (MODES.includes(o.m)) s.mode = o.m;
  if (finite(o.i)) s.iso = o.i;
  if (o.s === 0 || o.s === 1) s.shading = o.s === 1;
  if (Array.isArray(o.l) && o.l.length === 4 && o.l.every(finite)) {
    s.slices = { on: o.l[0] === 1, positions: o.l.slice(1).map(clamp01) };
  }
  return s;
}

function clamp01(v) {
  return Math.max(0, Math.min(1, v));
}
