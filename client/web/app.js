// volstream web viewer: one WebSocket session (server/PROTOCOL.md, version 1).
// The server renders; this page sends camera / transfer function / mode / quality /
// size / slice messages, shows the binary frames it gets back and acknowledges them.

import {
  CLIENT_NAME, ERROR_HINTS, KIND_FINAL, LEVEL_NONE, MODES, PROTOCOL_VERSIONS, SLICE_VIEWS, VIEWS, parseFrame,
} from './protocol.js';
import { OrbitCamera } from './camera.js';
import { TFEditor } from './tfeditor.js';
import { PRESET_POINTS } from './presets.js';
import { decodeViewState, encodeViewState } from './viewstate.js';

const $ = (id) => document.getElementById(id);
const QUERY = new URLSearchParams(location.search);
const TOKEN = QUERY.get('token');
const SCALES = ['1', '0.75', '0.5', '0.25'];
const DEG = Math.PI / 180;
const ORBIT_RAD_PER_PX = 0.45 * DEG;
const STILL_MS = 250; // no input for this long: the view is still (send resize then)
const HASH_DEBOUNCE_MS = 300;
const BACKOFF_S = [1, 2, 3, 5, 8, 13, 20, 30];
const FALLBACK_GREY = [{ x: 0, rgba: [0, 0, 0, 0] }, { x: 1, rgba: [1, 1, 1, 0.1] }];

// ---------------------------------------------------------------- state
const S = {
  ws: null,
  ready: false, // welcome received
  limits: { max_image_edge: 2048, max_tf_points: 1024 },
  protocol: 1, // version agreed in `welcome`
  nextId: 1,
  datasets: [],
  dataset: null, // the opened dataset object
  openId: 0, // id of the newest `open`: older frames belong to the previous dataset
  wanted: decodeViewState(location.hash), // view to restore at the next `opened`
  camera: new OrbitCamera(),
  defaultCamera: null,
  presets: [],
  defaultPreset: null,
  tf: null, // {preset} or {points, domain}
  mode: 'dvr',
  iso: null, // chosen iso value (null: the server's default)
  shading: null, // null: not chosen (server default)
  quality: {}, // quality fields the user changed
  renderScale: 1,
  slicesOn: null, // null until decided by the layout
  slicePos: [0.5, 0.5, 0.5],
  sent: {}, // view -> "WxH" last resize sent
  dirty: { camera: false, tf: false, mode: false, quality: false, slices: new Set() },
  rafPending: false,
  lastInput: 0,
  pointers: new Map(),
  lastChange3d: 0, // id of the newest message that changed the 3D view
  sendTimes: new Map(), // request id -> performance.now() when sent
  awaitingFirst: true,
  frameChain: Promise.resolve(),
  bitmaps: {}, // view -> last ImageBitmap (redrawn on canvas resize)
  frames3d: 0,
  framesAll: 0,
  frameTimes: [], // shown 3D frames: [time, bytes]
  latencyMs: null,
  last3d: null, // header of the newest 3D frame shown
  lastFinal: null, // {requestId, payload, mime}
  screenshotPending: 0, // request id the screenshot's final frame must reach
  errors: [],
  byeReason: null,
  reconnect: { attempt: 0, timer: 0, tick: 0, deadline: 0, active: false },
  hashTimer: 0,
  ignoreHashChange: false,
};

// Exposed for tests and the console: read-only use.
window.volstream = {
  S,
  camera: () => ({ eye: [...S.camera.eye], target: [...S.camera.target], projection: S.camera.projection }),
  viewState,
  frames: () => ({ all: S.framesAll, view3d: S.frames3d, last: S.last3d && { ...S.last3d, payload: undefined } }),
  errors: () => S.errors.slice(),
};

// ---------------------------------------------------------------- elements
const canvas3d = $('view3d');
const sliceFigs = SLICE_VIEWS.map((v) => document.querySelector(`.slice[data-view="${v}"]`));
const sliceCanvases = sliceFigs.map((f) => f.querySelector('canvas'));
const sliceInputs = sliceFigs.map((f) => f.querySelector('input'));
const sliceOutputs = sliceFigs.map((f) => f.querySelector('output'));
const viewCanvas = { '3d': canvas3d, axial: sliceCanvases[0], coronal: sliceCanvases[1], sagittal: sliceCanvases[2] };

const editor = new TFEditor($('tf'), {
  onChange: (points, domain) => {
    S.tf = { points, domain };
    $('preset').value = '';
    markTF();
  },
  onSelect: (p) => {
    $('point-color').disabled = !p;
    $('point-del').disabled = !p || editor.points.length <= 2;
    if (p) $('point-color').value = rgbToHex(p.rgba);
  },
});

// ---------------------------------------------------------------- connection
function connect() {
  clearReconnect();
  S.byeReason = null;
  setConn('connecting', 'connecting');
  // The dataset to restore rides in the query: a reverse proxy may route the
  // session by it (config/nginx/volstream.conf); the server ignores it.
  const dataset = S.wanted.dataset;
  const query = dataset ? `?dataset=${encodeURIComponent(dataset)}` : '';
  const url = `${location.protocol === 'https:' ? 'wss:' : 'ws:'}//${location.host}/ws${query}`;
  let ws;
  try {
    ws = new WebSocket(url);
  } catch (e) {
    scheduleReconnect(String(e));
    return;
  }
  ws.binaryType = 'arraybuffer';
  S.ws = ws;
  ws.onopen = () => {
    const hello = { type: 'hello', protocol: PROTOCOL_VERSIONS, client: CLIENT_NAME };
    if (TOKEN) hello.token = TOKEN;
    send(hello);
  };
  ws.onmessage = (ev) => {
    if (ws !== S.ws) return;
    if (typeof ev.data === 'string') onText(ev.data);
    else onFrame(ev.data);
  };
  ws.onclose = (ev) => {
    if (ws !== S.ws) return;
    onClosed(ev);
  };
  ws.onerror = () => {}; // onclose follows
}

function send(msg, { track = false } = {}) {
  const ws = S.ws;
  if (!ws || ws.readyState !== WebSocket.OPEN) return 0;
  let id = 0;
  if (msg.type !== 'ack') {
    id = S.nextId++;
    msg = { ...msg, id };
  }
  ws.send(JSON.stringify(msg));
  if (track) {
    S.sendTimes.set(id, performance.now());
    if (S.sendTimes.size > 256) S.sendTimes.delete(S.sendTimes.keys().next().value);
  }
  return id;
}

function onText(text) {
  let m;
  try {
    m = JSON.parse(text);
  } catch {
    showError('bad_json', 'the server sent a text message that is not JSON');
    return;
  }
  switch (m.type) {
    case 'welcome':
      S.ready = true;
      S.protocol = Number.isInteger(m.protocol) ? m.protocol : 1;
      if (m.limits) Object.assign(S.limits, m.limits);
      S.reconnect.attempt = 0;
      hideBanner();
      setConn('open', `connected · ${m.server || 'volstream'}`);
      send({ type: 'list' });
      break;
    case 'datasets':
      onDatasets(m.datasets || []);
      break;
    case 'opened':
      onOpened(m);
      break;
    case 'closed':
      break;
    case 'error':
      onServerError(m);
      break;
    case 'bye':
      S.byeReason = m.reason;
      break;
    case 'stats':
      break;
    default:
      break; // unknown server messages are ignored (forward compatibility)
  }
}

function onClosed(ev) {
  if (S.dataset) S.wanted = viewState(); // restored after reconnecting
  S.ready = false;
  S.ws = null;
  S.dataset = null;
  S.screenshotPending = 0;
  const reason = S.byeReason;
  const fatal = reason === 'unauthorized' || reason === 'unsupported_version';
  setLoading(true, fatal ? 'Not connected' : 'Reconnecting…', true);
  if (fatal) {
    setConn('closed', reason);
    showBanner(`Server closed the session: ${reason}${reason === 'unauthorized' ? ' (add ?token=… to the URL)' : ''}.`, true);
    return;
  }
  if (reason === 'idle') {
    // no automatic reconnect for a tab left alone; any input or the button reconnects
    setConn('closed', 'idle');
    showBanner('Session closed after inactivity.', false);
    S.reconnect.idle = true;
    return;
  }
  const why = reason === 'shutdown' ? 'Server shut down' : reason ? `Server closed the session (${reason})` : `Connection lost${ev.code ? ` (${ev.code})` : ''}`;
  scheduleReconnect(why);
}

// Reconnect with exponential back-off: a visible countdown, then poll /api/health
// (no token needed) and open the socket only once the server answers.
function scheduleReconnect(why) {
  const rc = S.reconnect;
  clearReconnect();
  const delay = BACKOFF_S[Math.min(rc.attempt, BACKOFF_S.length - 1)];
  rc.attempt++;
  rc.active = true;
  if (rc.attempt === 1) rc.why = why; // keep the first reason (e.g. "Server shut down")
  rc.deadline = performance.now() + delay * 1000;
  setConn('closed', 'disconnected');
  const tick = () => {
    const left = Math.max(0, Math.ceil((rc.deadline - performance.now()) / 1000));
    showBanner(`${rc.why}. Reconnecting in ${left} s…${rc.attempt > 1 ? ` (attempt ${rc.attempt})` : ''}`, false);
  };
  tick();
  rc.tick = setInterval(tick, 250);
  rc.timer = setTimeout(tryReconnect, delay * 1000);
}

async function tryReconnect() {
  const rc = S.reconnect;
  clearReconnect();
  rc.active = true;
  showBanner('Reconnecting…', false);
  setConn('connecting', 'reconnecting');
  let healthy = false;
  try {
    const ctl = new AbortController();
    const t = setTimeout(() => ctl.abort(), 3000);
    const r = await fetch('/api/health', { cache: 'no-store', signal: ctl.signal });
    clearTimeout(t);
    healthy = r.ok;
  } catch {
    healthy = false;
  }
  if (healthy) connect();
  else scheduleReconnect('Server unreachable');
}

function clearReconnect() {
  const rc = S.reconnect;
  clearTimeout(rc.timer);
  clearInterval(rc.tick);
  rc.active = false;
}

function showBanner(text, fatal) {
  $('rc-text').textContent = text;
  $('reconnect').classList.toggle('fatal', !!fatal);
  $('reconnect').hidden = false;
}
function hideBanner() {
  $('reconnect').hidden = true;
}

function setConn(state, text) {
  const c = $('conn');
  c.dataset.state = state;
  c.querySelector('span').textContent = text;
}

// ---------------------------------------------------------------- datasets
function onDatasets(list) {
  S.datasets = list;
  const sel = $('dataset');
  sel.replaceChildren(...list.map((d) => new Option(d.name, d.name)));
  if (!list.length) {
    setLoading(true, 'The server serves no datasets', false);
    return;
  }
  const names = list.map((d) => d.name);
  const name = names.includes(S.wanted.dataset) ? S.wanted.dataset : names[0];
  if (S.wanted.dataset && S.wanted.dataset !== name) {
    toast(`Dataset “${S.wanted.dataset}” is not on this server; opening “${name}”.`, 'info');
    S.wanted = {};
  }
  openDataset(name);
}

function openDataset(name) {
  $('dataset').value = name;
  S.dataset = null;
  S.awaitingFirst = true;
  S.lastFinal = null;
  S.last3d = null;
  S.sent = {};
  setLoading(true, `Opening ${name}…`, !!S.bitmaps['3d']);
  $('quality').hidden = true;
  S.openId = send({ type: 'open', dataset: name }, { track: true });
  S.lastChange3d = S.openId;
  const openId = S.openId;
  clearTimeout(S.slowOpenTimer);
  S.slowOpenTimer = setTimeout(() => {
    if (S.awaitingFirst && S.openId === openId && S.ws) setLoading(true, `Opening ${name}… still waiting for the first frame`, !!S.bitmaps['3d']);
  }, 10000);
}

function onOpened(m) {
  if (m.id !== undefined && m.id !== S.openId) return; // a newer `open` is on its way
  const ds = m.dataset;
  S.dataset = ds;
  S.presets = m.presets || [];
  S.defaultPreset = m.tf;
  S.defaultCamera = m.camera;
  const extent = ds.dims.map((d, i) => d * (ds.spacing ? ds.spacing[i] : 1));
  S.camera.extent = Math.hypot(...extent) || 1;
  const w = S.wanted;
  S.wanted = {};

  // camera
  S.camera.set(m.camera);
  let camChanged = false;
  if (w.camera) {
    S.camera.eye = [...w.camera.eye];
    S.camera.target = [...w.camera.target];
    S.camera.projection = w.camera.projection || 'perspective';
    if (w.camera.orthoHeight) S.camera.orthoHeight = w.camera.orthoHeight;
    if (w.camera.fovYDeg) S.camera.fovYDeg = w.camera.fovYDeg;
    camChanged = true;
  }

  // transfer function
  fillPresets();
  const vr = valueRange();
  if (w.tf && w.tf.preset && !S.presets.includes(w.tf.preset)) w.tf = null;
  S.tf = w.tf || { preset: m.tf };
  loadTFIntoEditor();
  const tfChanged = !(S.tf.preset && S.tf.preset === m.tf);

  // mode
  S.mode = w.mode || 'dvr';
  S.iso = Number.isFinite(w.iso) ? w.iso : null;
  if (typeof w.shading === 'boolean') S.shading = w.shading;
  const isoIn = $('iso');
  isoIn.min = vr[0];
  isoIn.max = vr[1];
  isoIn.step = (vr[1] - vr[0]) / 1000 || 0.001;
  updateModeUI();

  // slices
  if (w.slices) {
    S.slicesOn = w.slices.on;
    S.slicePos = [...w.slices.positions];
  }
  layoutSlices();
  updateDatasetInfo();

  // send the restored state (size first, so that the first full frames have it);
  // slice views exist only once enabled, so their sizes follow their `slice`
  sendResize('3d', canvas3d, true);
  if (camChanged) sendCamera();
  if (tfChanged) sendTF();
  if (S.mode !== 'dvr' || S.iso !== null || S.shading !== null) sendMode();
  if (Object.keys(S.quality).length) sendQuality();
  if (S.slicesOn) SLICE_VIEWS.forEach((_, i) => sendSlice(i));
  markHash();
}

function updateDatasetInfo() {
  const ds = S.dataset;
  if (!ds) return;
  const rows = [
    ['name', ds.name],
    ['dims', ds.dims.join(' × ')],
    ['type', ds.type],
    ['spacing', (ds.spacing || [1, 1, 1]).map((v) => +v.toPrecision(4)).join(' × ')],
    ['values', (ds.value_range || []).map((v) => +(+v).toPrecision(5)).join(' … ')],
    ['levels', `${ds.levels} · brick ${ds.brick_size}`],
  ];
  $('ds-info').replaceChildren(...rows.flatMap(([k, v]) => {
    const a = document.createElement('span');
    a.textContent = k;
    const b = document.createElement('b');
    b.textContent = v;
    return [a, b];
  }));
}

function valueRange() {
  const ds = S.dataset;
  const r = (ds && (ds.value_range || (ds.histogram && ds.histogram.range))) || [0, 1];
  return r[1] > r[0] ? r : [r[0], r[0] + 1];
}

// ---------------------------------------------------------------- frames
function onFrame(buffer) {
  let f;
  try {
    f = parseFrame(buffer, S.protocol);
  } catch (e) {
    showError('bad_frame', e.message);
    if (e.frameId) sendAck(e.frameId); // keep flow control going
    return;
  }
  const now = performance.now();
  if (f.view === 0) {
    const t = S.sendTimes.get(f.requestId);
    if (t !== undefined) {
      S.latencyMs = now - t;
      for (const id of S.sendTimes.keys()) if (id <= f.requestId) S.sendTimes.delete(id);
    }
  }
  const stale = f.requestId < S.openId || !S.dataset;
  if (f.view === 0 && f.kind === KIND_FINAL && !stale) {
    S.lastFinal = { requestId: f.requestId, payload: f.payload.slice(), mime: f.mime, frameId: f.frameId };
  }
  S.frameChain = S.frameChain.then(() => showFrame(f, stale)).catch((e) => {
    showError('bad_frame', `frame ${f.frameId}: could not decode the ${f.mime} image (${e.message || e})`);
    sendAck(f.frameId);
  });
}

async function showFrame(f, stale) {
  if (stale) {
    sendAck(f.frameId);
    return;
  }
  const bmp = await createImageBitmap(new Blob([f.payload], { type: f.mime }));
  const view = VIEWS[f.view];
  const c = viewCanvas[view];
  if (S.bitmaps[view]) S.bitmaps[view].close();
  S.bitmaps[view] = bmp;
  drawBitmap(c, bmp);
  sendAck(f.frameId);
  S.framesAll++;
  if (f.view !== 0) return;
  S.frames3d++;
  S.last3d = f;
  S.frameTimes.push([performance.now(), f.totalBytes]);
  if (S.awaitingFirst) {
    S.awaitingFirst = false;
    setLoading(false);
  }
  updateQualityUI(f);
  updateStats();
  if (S.screenshotPending && f.kind === KIND_FINAL && f.requestId >= S.screenshotPending) {
    S.screenshotPending = 0;
    download(f.payload, f.mime);
  }
}

function sendAck(frameId) {
  send({ type: 'ack', frame: frameId });
}

function drawBitmap(c, bmp) {
  const g = c.getContext('2d');
  const cw = c.width;
  const ch = c.height;
  g.fillStyle = '#000';
  g.fillRect(0, 0, cw, ch);
  if (!bmp || !bmp.width) return;
  const s = Math.min(cw / bmp.width, ch / bmp.height);
  const w = Math.round(bmp.width * s);
  const h = Math.round(bmp.height * s);
  g.imageSmoothingEnabled = true;
  g.imageSmoothingQuality = 'high';
  g.drawImage(bmp, Math.floor((cw - w) / 2), Math.floor((ch - h) / 2), w, h);
}

// ---------------------------------------------------------------- sending view state
function schedule() {
  if (S.rafPending) return;
  S.rafPending = true;
  requestAnimationFrame(flush);
}

// At most one message of each kind per animation frame (the server coalesces too).
function flush() {
  S.rafPending = false;
  if (!S.dataset) return;
  const d = S.dirty;
  if (d.camera) sendCamera();
  if (d.tf) sendTF();
  if (d.mode) sendMode();
  if (d.quality) sendQuality();
  for (const i of d.slices) sendSlice(i);
  d.slices.clear();
}

function markCamera() {
  S.dirty.camera = true;
  S.lastInput = performance.now();
  schedule();
  markHash();
}
function markTF() {
  S.dirty.tf = true;
  schedule();
  markHash();
}
function markMode() {
  S.dirty.mode = true;
  schedule();
  markHash();
}

function sendCamera() {
  S.dirty.camera = false;
  const id = send({ type: 'camera', ...S.camera.message() }, { track: true });
  if (id) S.lastChange3d = id;
}

function tfMessage() {
  if (S.tf.preset) return { type: 'tf', preset: S.tf.preset };
  const pts = S.tf.points.map((p) => ({ x: clamp01(p.x), rgba: p.rgba.map(clamp01) }));
  pts.sort((a, b) => a.x - b.x);
  return { type: 'tf', points: pts, domain: S.tf.domain };
}

function sendTF() {
  S.dirty.tf = false;
  const id = send(tfMessage(), { track: true });
  if (id) S.lastChange3d = id;
}

function sendMode() {
  S.dirty.mode = false;
  const m = { type: 'mode', mode: S.mode };
  if (S.mode === 'iso' && S.iso !== null) m.iso = S.iso;
  if (S.mode === 'dvr' && S.shading !== null) m.shading = S.shading;
  const id = send(m, { track: true });
  if (id) S.lastChange3d = id;
}

function sendQuality() {
  S.dirty.quality = false;
  if (!Object.keys(S.quality).length) return;
  const id = send({ type: 'quality', ...S.quality }, { track: true });
  if (id) S.lastChange3d = id;
}

function sendSlice(i) {
  const view = SLICE_VIEWS[i];
  send({ type: 'slice', view, enabled: !!S.slicesOn, position: S.slicePos[i] });
  if (S.slicesOn) sendResize(view, sliceCanvases[i]);
}

// Image sizes: canvas size × devicePixelRatio (× the resolution setting), sent when still.
function renderSize(c, scale) {
  const dpr = Math.min(2, window.devicePixelRatio || 1); // HiDPI, but not 3× phone screens
  let w = Math.max(1, c.clientWidth * dpr * scale);
  let h = Math.max(1, c.clientHeight * dpr * scale);
  const maxEdge = S.limits.max_image_edge || 2048;
  const k = Math.min(1, maxEdge / Math.max(w, h));
  w = Math.max(16, Math.min(maxEdge, Math.round(w * k)));
  h = Math.max(16, Math.min(maxEdge, Math.round(h * k)));
  return [w, h];
}

function sendResize(view, c, force = false) {
  if (!c.clientWidth || !c.clientHeight) return;
  const [w, h] = renderSize(c, view === '3d' ? S.renderScale : 1);
  const key = `${w}x${h}`;
  if (!force && S.sent[view] === key) return;
  S.sent[view] = key;
  const id = send({ type: 'resize', view, width: w, height: h }, { track: view === '3d' });
  if (view === '3d' && id) S.lastChange3d = id;
}

function sendResizes(force = false) {
  if (!S.dataset) return;
  sendResize('3d', canvas3d, force);
  if (S.slicesOn) SLICE_VIEWS.forEach((v, i) => sendResize(v, sliceCanvases[i], force));
}

let resizeTimer = 0;
function scheduleResize() {
  clearTimeout(resizeTimer);
  resizeTimer = setTimeout(function check() {
    if (S.pointers.size || performance.now() - S.lastInput < STILL_MS) {
      resizeTimer = setTimeout(check, STILL_MS);
      return;
    }
    sendResizes();
  }, STILL_MS);
}

// Canvas backing stores follow their CSS size × devicePixelRatio.
const ro = new ResizeObserver((entries) => {
  const dpr = window.devicePixelRatio || 1;
  for (const e of entries) {
    const c = e.target;
    const w = Math.max(1, Math.round(c.clientWidth * dpr));
    const h = Math.max(1, Math.round(c.clientHeight * dpr));
    if (c.width !== w || c.height !== h) {
      c.width = w;
      c.height = h;
      const view = Object.keys(viewCanvas).find((k) => viewCanvas[k] === c);
      drawBitmap(c, S.bitmaps[view]);
    }
  }
  scheduleResize();
});
ro.observe(canvas3d);
sliceCanvases.forEach((c) => ro.observe(c));

// ---------------------------------------------------------------- 3D interaction
canvas3d.addEventListener('contextmenu', (e) => e.preventDefault());
canvas3d.addEventListener('pointerdown', (e) => {
  if (S.reconnect.idle && !S.ws) {
    S.reconnect.idle = false;
    tryReconnect();
  }
  canvas3d.setPointerCapture(e.pointerId);
  const pan = e.pointerType === 'mouse' && (e.button === 2 || e.button === 1 || e.shiftKey);
  S.pointers.set(e.pointerId, { x: e.clientX, y: e.clientY, pan });
  canvas3d.classList.add('dragging');
  S.lastInput = performance.now();
  e.preventDefault();
});
canvas3d.addEventListener('pointermove', (e) => {
  const p = S.pointers.get(e.pointerId);
  if (!p) return;
  const h = canvas3d.clientHeight;
  if (S.pointers.size === 1) {
    const dx = e.clientX - p.x;
    const dy = e.clientY - p.y;
    if (p.pan || (e.pointerType === 'mouse' && e.shiftKey)) S.camera.pan(dx, dy, h);
    else S.camera.orbit(-dx * ORBIT_RAD_PER_PX, dy * ORBIT_RAD_PER_PX);
    p.x = e.clientX;
    p.y = e.clientY;
    markCamera();
    return;
  }
  if (S.pointers.size === 2) {
    // two fingers: pinch zooms, the midpoint pans
    const [a, b] = [...S.pointers.values()];
    const d0 = Math.hypot(a.x - b.x, a.y - b.y);
    const m0 = [(a.x + b.x) / 2, (a.y + b.y) / 2];
    p.x = e.clientX;
    p.y = e.clientY;
    const d1 = Math.hypot(a.x - b.x, a.y - b.y);
    const m1 = [(a.x + b.x) / 2, (a.y + b.y) / 2];
    if (d0 > 0 && d1 > 0) S.camera.zoom(d0 / d1);
    S.camera.pan(m1[0] - m0[0], m1[1] - m0[1], h);
    markCamera();
  }
});
const endPointer = (e) => {
  if (!S.pointers.delete(e.pointerId)) return;
  if (!S.pointers.size) canvas3d.classList.remove('dragging');
  S.lastInput = performance.now();
  scheduleResize();
};
canvas3d.addEventListener('pointerup', endPointer);
canvas3d.addEventListener('pointercancel', endPointer);
canvas3d.addEventListener('wheel', (e) => {
  e.preventDefault();
  const unit = e.deltaMode === 1 ? 33 : e.deltaMode === 2 ? 400 : 1;
  const k = e.ctrlKey ? 0.01 : 0.0015; // ctrl+wheel: trackpad pinch
  S.camera.zoom(Math.exp(Math.max(-1, Math.min(1, e.deltaY * unit * k))));
  markCamera();
  scheduleResize();
}, { passive: false });

// ---------------------------------------------------------------- controls
function fillPresets() {
  const sel = $('preset');
  const opts = S.presets.map((p) => new Option(p, p));
  const custom = new Option('custom', '');
  custom.disabled = true;
  sel.replaceChildren(...opts, custom);
}

function presetTF(name) {
  const p = PRESET_POINTS[name];
  const vr = valueRange();
  if (!p) return { points: FALLBACK_GREY.map((q) => ({ x: q.x, rgba: [...q.rgba] })), domain: [...vr], known: false };
  return { points: p.points.map((q) => ({ x: q[0], rgba: q.slice(1) })), domain: p.domain ? [...p.domain] : [...vr], known: true };
}

// Puts S.tf into the editor, preset menu and window/level sliders.
function loadTFIntoEditor() {
  const ds = S.dataset;
  editor.setHistogram(ds.histogram, valueRange());
  let pts;
  let dom;
  const note = $('tf-note');
  note.hidden = true;
  if (S.tf.preset) {
    const p = presetTF(S.tf.preset);
    pts = p.points;
    dom = p.domain;
    $('preset').value = S.tf.preset;
    if (!p.known) {
      note.textContent = `The viewer does not know the points of “${S.tf.preset}”; editing starts from a grey ramp.`;
      note.hidden = false;
    }
  } else {
    pts = S.tf.points;
    dom = S.tf.domain || valueRange();
    S.tf.domain = dom;
    $('preset').value = '';
  }
  editor.setTF(pts, dom);
  updateWLFromDomain(dom);
}

// window / level over the value range: domain = [level - window/2, level + window/2]
function wlSpan() {
  const vr = valueRange();
  return { lo: vr[0], span: vr[1] - vr[0] };
}
function updateWLFromDomain(dom) {
  const { lo, span } = wlSpan();
  const win = dom[1] - dom[0];
  const lev = (dom[0] + dom[1]) / 2;
  // window slider: 1/200 .. 2 × span on a log scale; level: lo - span/2 .. hi + span/2
  const wt = Math.log(win / (span / 200)) / Math.log(400);
  $('tf-window').value = String(Math.round(clamp01(wt) * 1000));
  $('tf-level').value = String(Math.round(clamp01((lev - (lo - span / 2)) / (2 * span)) * 1000));
  $('tf-window-out').textContent = fmtNum(win);
  $('tf-level-out').textContent = fmtNum(lev);
}
function domainFromWL() {
  const { lo, span } = wlSpan();
  const wt = Number($('tf-window').value) / 1000;
  const lt = Number($('tf-level').value) / 1000;
  const win = (span / 200) * Math.pow(400, wt);
  const lev = lo - span / 2 + lt * 2 * span;
  return [lev - win / 2, lev + win / 2];
}
function onWL() {
  if (!S.dataset) return;
  const dom = domainFromWL();
  $('tf-window-out').textContent = fmtNum(dom[1] - dom[0]);
  $('tf-level-out').textContent = fmtNum((dom[0] + dom[1]) / 2);
  S.tf = { points: editor.points.map((p) => ({ x: p.x, rgba: [...p.rgba] })), domain: dom };
  $('preset').value = '';
  editor.setDomain(dom);
  markTF();
}
$('tf-window').addEventListener('input', onWL);
$('tf-level').addEventListener('input', onWL);

$('preset').addEventListener('change', (e) => {
  if (!e.target.value) return;
  choosePreset(e.target.value);
});
function choosePreset(name) {
  if (!S.dataset) return;
  S.tf = { preset: name };
  loadTFIntoEditor();
  markTF();
}

$('point-color').addEventListener('input', (e) => editor.setSelectedColor(hexToRgb(e.target.value)));
$('point-del').addEventListener('click', () => editor.removePoint(editor.selected));

document.querySelectorAll('#mode button').forEach((b) => b.addEventListener('click', () => setMode(b.dataset.mode)));
function setMode(mode) {
  if (!MODES.includes(mode)) return;
  S.mode = mode;
  updateModeUI();
  markMode();
}
function updateModeUI() {
  document.querySelectorAll('#mode button').forEach((b) => b.setAttribute('aria-checked', String(b.dataset.mode === S.mode)));
  $('iso-row').hidden = S.mode !== 'iso';
  $('shading-row').hidden = S.mode !== 'dvr';
  $('shading').checked = !!S.shading;
  const iso = S.iso !== null ? S.iso : lowestVisibleValue();
  $('iso').value = String(iso);
  $('iso-out').textContent = fmtNum(iso);
}
$('iso').addEventListener('input', (e) => {
  S.iso = Number(e.target.value);
  $('iso-out').textContent = fmtNum(S.iso);
  markMode();
});
$('shading').addEventListener('change', (e) => {
  S.shading = e.target.checked;
  markMode();
});

// The server's default iso value: the lowest value the TF makes visible.
function lowestVisibleValue() {
  const pts = editor.points;
  const dom = editor.domain;
  for (let i = 0; i < pts.length; i++) {
    if (pts[i].rgba[3] > 0) {
      const x = i > 0 ? pts[i - 1].x : pts[i].x;
      return dom[0] + x * (dom[1] - dom[0]);
    }
  }
  return valueRange()[0];
}

function bindQuality(id, field, fmt, parse = Number) {
  const el = $(id);
  const out = $(`${id}-out`);
  el.addEventListener('input', () => {
    const v = parse(el.value);
    S.quality[field] = v;
    if (out) out.textContent = fmt(v);
    S.dirty.quality = true;
    schedule();
  });
}
bindQuality('q-lod', 'lod_tolerance', (v) => `${v} px`);
bindQuality('q-step', 'step', (v) => String(v));
bindQuality('q-jpeg', 'jpeg_quality', (v) => String(v), (s) => Math.round(Number(s)));
for (const [id, field] of [['q-lossless', 'lossless'], ['q-preintegration', 'preintegration']]) {
  $(id).addEventListener('change', (e) => {
    S.quality[field] = e.target.checked;
    S.dirty.quality = true;
    schedule();
  });
}
$('q-scale').addEventListener('change', (e) => {
  S.renderScale = Number(e.target.value) || 1;
  sendResize('3d', canvas3d);
});

$('dataset').addEventListener('change', (e) => {
  if (!S.ready) return;
  S.wanted = { slices: { on: !!S.slicesOn, positions: [0.5, 0.5, 0.5] } };
  S.mode = 'dvr';
  S.iso = null;
  openDataset(e.target.value);
  markHash();
});

$('btn-reset').addEventListener('click', resetCamera);
$('btn-shot').addEventListener('click', screenshot);
$('btn-slices').addEventListener('click', () => toggleSlices());
$('btn-help').addEventListener('click', () => toggleHelp());
$('help-close').addEventListener('click', () => toggleHelp(false));
$('help').addEventListener('click', (e) => {
  if (e.target === $('help')) toggleHelp(false);
});
$('rc-now').addEventListener('click', () => {
  if (S.ws) return;
  S.reconnect.idle = false;
  tryReconnect();
});

function resetCamera() {
  if (!S.defaultCamera) return;
  S.camera.set(S.defaultCamera);
  markCamera();
}

function toggleProjection() {
  const c = S.camera;
  if (c.projection === 'perspective') {
    c.orthoHeight = 2 * c.distance() * Math.tan((c.fovYDeg * DEG) / 2);
    c.projection = 'orthographic';
  } else {
    c.projection = 'perspective';
  }
  markCamera();
  toast(`${c.projection} projection`, 'info', 1500);
}

function cyclePreset() {
  if (!S.presets.length) return;
  const i = S.tf.preset ? S.presets.indexOf(S.tf.preset) : -1;
  choosePreset(S.presets[(i + 1) % S.presets.length]);
  toast(`preset ${S.tf.preset}`, 'info', 1500);
}

// ---------------------------------------------------------------- slices
function layoutSlices() {
  if (S.slicesOn === null) S.slicesOn = window.innerWidth >= 1000 && window.innerHeight >= 560;
  $('slices').hidden = !S.slicesOn;
  $('btn-slices').setAttribute('aria-pressed', String(!!S.slicesOn));
  const ds = S.dataset;
  if (ds) {
    const e = ds.dims.map((d, i) => d * (ds.spacing ? ds.spacing[i] : 1));
    // axial: x across, y down; coronal: x across, z; sagittal: y across, z
    const aspects = [[e[0], e[1]], [e[0], e[2]], [e[1], e[2]]];
    sliceCanvases.forEach((c, i) => (c.style.aspectRatio = `${aspects[i][0]} / ${aspects[i][1]}`));
  }
  sliceInputs.forEach((inp, i) => {
    inp.value = String(S.slicePos[i]);
    sliceOutputs[i].textContent = `${Math.round(S.slicePos[i] * 100)}%`;
  });
}

function toggleSlices(on = !S.slicesOn) {
  S.slicesOn = on;
  layoutSlices();
  if (!on) sliceCanvases.forEach((c, i) => {
    if (S.bitmaps[SLICE_VIEWS[i]]) S.bitmaps[SLICE_VIEWS[i]].close();
    delete S.bitmaps[SLICE_VIEWS[i]];
  });
  SLICE_VIEWS.forEach((_, i) => S.dirty.slices.add(i));
  schedule();
  scheduleResize();
  markHash();
}

sliceInputs.forEach((inp, i) => {
  inp.addEventListener('input', () => setSlicePos(i, Number(inp.value)));
});
sliceCanvases.forEach((c, i) => {
  c.addEventListener('wheel', (e) => {
    e.preventDefault();
    const ds = S.dataset;
    const axis = [2, 1, 0][i];
    const n = ds ? Math.max(1, ds.dims[axis]) : 100;
    const stepCount = Math.sign(e.deltaY) * (e.shiftKey ? 10 : 1);
    setSlicePos(i, S.slicePos[i] - stepCount / n);
  }, { passive: false });
});
function setSlicePos(i, v) {
  S.slicePos[i] = clamp01(v);
  sliceInputs[i].value = String(S.slicePos[i]);
  sliceOutputs[i].textContent = `${Math.round(S.slicePos[i] * 100)}%`;
  if (!S.slicesOn) return;
  S.dirty.slices.add(i);
  schedule();
  markHash();
}

// ---------------------------------------------------------------- screenshot
function screenshot() {
  if (!S.dataset) return;
  const f = S.lastFinal;
  if (f && f.requestId >= S.lastChange3d && !S.dirty.camera && !S.dirty.tf) {
    download(f.payload, f.mime);
    return;
  }
  S.screenshotPending = S.lastChange3d || 1; // the first final frame of the view as it is now
  toast('Screenshot: waiting for the final frame…', 'info', 2500);
}

function download(payload, mime) {
  const ext = mime === 'image/png' ? 'png' : 'jpg';
  const stamp = new Date().toISOString().replace(/[:.]/g, '-').slice(0, 19);
  const a = document.createElement('a');
  a.href = URL.createObjectURL(new Blob([payload], { type: mime }));
  a.download = `volstream-${S.dataset ? S.dataset.name : 'view'}-${stamp}.${ext}`;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(a.href), 10000);
}

// ---------------------------------------------------------------- keyboard
document.addEventListener('keydown', (e) => {
  const t = e.target;
  if (e.ctrlKey || e.metaKey || e.altKey) return;
  // text fields and menus keep every key; sliders, checkboxes and buttons keep only
  // the keys they use themselves, letters still reach the shortcuts
  if (t instanceof HTMLSelectElement || t instanceof HTMLTextAreaElement) return;
  if (t instanceof HTMLInputElement && !['range', 'checkbox', 'color', 'button'].includes(t.type)) return;
  if (t instanceof HTMLInputElement && t.type === 'range' && /^(Arrow|Page|Home|End)/.test(e.key)) return;
  if ((t instanceof HTMLInputElement || t instanceof HTMLButtonElement) && (e.key === ' ' || e.key === 'Enter')) return;
  const helpOpen = !$('help').hidden;
  if (e.key === 'Escape') {
    if (helpOpen) toggleHelp(false);
    return;
  }
  if (e.key === '?') {
    toggleHelp();
    e.preventDefault();
    return;
  }
  if (helpOpen) return;
  const step = (e.shiftKey ? 15 : 5) * DEG;
  let handled = true;
  switch (e.key) {
    case 'ArrowLeft': S.camera.orbit(step, 0); markCamera(); break;
    case 'ArrowRight': S.camera.orbit(-step, 0); markCamera(); break;
    case 'ArrowUp': S.camera.orbit(0, -step); markCamera(); break; // as dragging up
    case 'ArrowDown': S.camera.orbit(0, step); markCamera(); break;
    case '+': case '=': S.camera.zoom(0.85); markCamera(); break;
    case '-': case '_': S.camera.zoom(1 / 0.85); markCamera(); break;
    case 'r': case 'R': resetCamera(); break;
    case 's': case 'S': screenshot(); break;
    case 'm': case 'M': setMode(MODES[(MODES.indexOf(S.mode) + 1) % MODES.length]); toast(`mode ${S.mode}`, 'info', 1200); break;
    case 'p': case 'P': cyclePreset(); break;
    case 'o': case 'O': toggleProjection(); break;
    case 'l': case 'L': toggleSlices(); break;
    case 'h': case 'H': toggleUI(); break;
    case 'i': case 'I': $('stats').classList.toggle('brief'); break;
    default: handled = false;
  }
  if (handled) {
    e.preventDefault();
    if (e.key.startsWith('Arrow') || e.key === '+' || e.key === '-' || e.key === '=') scheduleResize();
  }
});

function toggleHelp(show = $('help').hidden) {
  $('help').hidden = !show;
  if (show) $('help-close').focus();
}

function toggleUI() {
  const hidden = document.body.classList.toggle('ui-hidden');
  const hint = $('hint');
  hint.textContent = hidden ? 'UI hidden — press h to show it' : '';
  hint.hidden = !hidden;
  if (hidden) setTimeout(() => (hint.hidden = true), 2500);
}

// ---------------------------------------------------------------- overlays
function setLoading(show, text, dim = false) {
  const l = $('loading');
  l.dataset.show = show ? '1' : '0';
  l.dataset.dim = dim ? '1' : '0';
  if (text) $('loading-text').textContent = text;
}

function updateQualityUI(f) {
  const q = $('quality');
  q.hidden = false;
  const kind = f.kindName === 'refinement' ? 'refining' : f.kindName;
  q.dataset.kind = f.kindName;
  $('q-kind').textContent = kind;
  const pct = Math.round(Math.max(0, Math.min(1, f.completeness)) * 100);
  $('q-bar').style.width = `${pct}%`;
  $('q-text').textContent = `${pct}% · ${levelText(f)}`;
}

function levelText(f) {
  if (f.finestLevel === LEVEL_NONE) return 'no bricks';
  return f.finestLevel === f.coarsestLevel ? `level ${f.finestLevel}` : `levels ${f.finestLevel}–${f.coarsestLevel}`;
}

function updateStats() {
  const now = performance.now();
  const win = 2000;
  while (S.frameTimes.length && S.frameTimes[0][0] < now - win) S.frameTimes.shift();
  const n = S.frameTimes.length;
  const span = n > 1 ? Math.max(500, now - S.frameTimes[0][0]) : win;
  const fps = n ? (n / span) * 1000 : 0;
  const bytes = S.frameTimes.reduce((a, b) => a + b[1], 0);
  const f = S.last3d;
  const lines = [];
  lines.push(`fps ${fps.toFixed(1).padStart(4)}   latency ${S.latencyMs === null ? '  –' : `${Math.round(S.latencyMs)} ms`}`);
  if (f) {
    lines.push(`${f.kindName.padEnd(11)} ${f.width}×${f.height} ${f.mime === 'image/png' ? 'PNG' : 'JPEG'}`);
    lines.push(`complete ${(f.completeness * 100).toFixed(0).padStart(3)}%  ${levelText(f)}`);
    lines.push(`cache hit ${(f.cacheHitRate * 100).toFixed(0).padStart(3)}%  bricks ${f.bricksDrawn}`);
    lines.push(`${fmtBytes(f.totalBytes)}/frame  ${fmtBytes((bytes / span) * 1000)}/s`);
    lines.push(`server ${f.serverMs.toFixed(0)} ms  gpu ${f.renderMs.toFixed(0)} ms  enc ${f.encodeMs.toFixed(0)} ms`);
  }
  const el = $('stats');
  if (el.firstChild && el.firstChild.nodeType === Node.TEXT_NODE) el.firstChild.remove();
  while (el.childElementCount > lines.length) el.lastElementChild.remove();
  lines.forEach((text, i) => {
    let d = el.children[i];
    if (!d) {
      d = document.createElement('div');
      if (i >= 2) d.className = 'more';
      el.append(d);
    }
    if (d.textContent !== text) d.textContent = text;
  });
}
setInterval(updateStats, 250);
updateStats();

let toastCount = 0;
function toast(text, cls = '', ms = 8000, code = null, hint = null) {
  const box = $('toasts');
  const el = document.createElement('div');
  el.className = `toast ${cls}`;
  if (code) {
    const c = document.createElement('code');
    c.textContent = code;
    el.append(c);
  }
  el.append(document.createTextNode(text));
  if (hint) {
    const h = document.createElement('span');
    h.className = 'toast-hint';
    h.textContent = hint;
    el.append(h);
  }
  const x = document.createElement('button');
  x.textContent = '×';
  x.title = 'Dismiss';
  x.onclick = () => el.remove();
  el.append(x);
  box.append(el);
  while (box.children.length > 4) box.firstChild.remove();
  el.dataset.n = String(++toastCount);
  if (ms) setTimeout(() => el.remove(), ms);
}

function showError(code, message) {
  S.errors.push({ code, message });
  if (S.errors.length > 50) S.errors.shift();
  toast(message, 'error', 10000, code, ERROR_HINTS[code] || null);
  console.warn(`volstream ${code}: ${message}`);
}

function onServerError(m) {
  showError(m.code || 'error', m.message || '(no message)');
  // recover from a restored state that does not fit this server / dataset
  if (m.id !== undefined && m.id === S.openId && (m.code === 'unknown_dataset' || m.code === 'bad_name')) {
    const first = S.datasets[0];
    if (first && first.name !== $('dataset').value) openDataset(first.name);
  } else if (m.code === 'unknown_preset' && S.dataset) {
    S.tf = { preset: S.defaultPreset };
    loadTFIntoEditor();
    markTF();
  }
}

// ---------------------------------------------------------------- URL state
function viewState() {
  return {
    dataset: S.dataset ? S.dataset.name : S.wanted.dataset,
    camera: { eye: S.camera.eye, target: S.camera.target, projection: S.camera.projection, fovYDeg: S.camera.fovYDeg, orthoHeight: S.camera.orthoHeight },
    tf: S.tf,
    mode: S.mode,
    iso: S.iso,
    shading: S.shading === null ? undefined : S.shading,
    slices: { on: !!S.slicesOn, positions: S.slicePos },
  };
}

function markHash() {
  clearTimeout(S.hashTimer);
  S.hashTimer = setTimeout(writeHash, HASH_DEBOUNCE_MS);
}
function writeHash() {
  if (!S.dataset) return;
  const h = `#${encodeViewState(viewState())}`;
  if (h === location.hash) return;
  S.ignoreHashChange = true;
  history.replaceState(null, '', `${location.pathname}${location.search}${h}`);
  S.ignoreHashChange = false;
}

// A pasted link (new hash) applies without a reload.
window.addEventListener('hashchange', () => {
  if (S.ignoreHashChange || !S.ready) return;
  const w = decodeViewState(location.hash);
  if (!w.dataset && !w.camera) return;
  S.wanted = w;
  const names = S.datasets.map((d) => d.name);
  openDataset(names.includes(w.dataset) ? w.dataset : S.dataset ? S.dataset.name : names[0]);
});

// ---------------------------------------------------------------- helpers
function clamp01(v) {
  return Math.max(0, Math.min(1, Number.isFinite(v) ? v : 0));
}
function fmtNum(v) {
  if (!Number.isFinite(v)) return '–';
  const a = Math.abs(v);
  if (a >= 10000) return v.toExponential(2);
  if (a >= 100) return v.toFixed(0);
  if (a >= 1) return v.toFixed(2);
  return v.toPrecision(3);
}
function fmtBytes(b) {
  if (b >= 1e6) return `${(b / 1e6).toFixed(2)} MB`;
  if (b >= 1e3) return `${(b / 1e3).toFixed(1)} kB`;
  return `${Math.round(b)} B`;
}
function rgbToHex(rgba) {
  return `#${rgba.slice(0, 3).map((v) => Math.round(clamp01(v) * 255).toString(16).padStart(2, '0')).join('')}`;
}
function hexToRgb(hex) {
  const n = parseInt(hex.slice(1), 16);
  return [(n >> 16) & 255, (n >> 8) & 255, n & 255].map((v) => Math.round((v / 255) * 1e4) / 1e4);
}

// ---------------------------------------------------------------- start
window.volstream.editor = editor;
if (SCALES.includes(QUERY.get('scale'))) {
  S.renderScale = Number(QUERY.get('scale'));
  $('q-scale').value = QUERY.get('scale');
}
layoutSlices();
connect();
