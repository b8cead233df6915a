// Browser test of the web viewer (client/web/) against the real server:
//   cd tests/browser && npm install && cd ../.. && node --test tests/browser/viewer.test.mjs
// Builds a 64³ Shepp-Logan store, starts `$VS_BUILD/server/volstream serve STORE --port 0`
// (VS_BUILD defaults to build/), drives Debian's chromium headless through playwright-core
// and checks: first frame, orbit drag changes the image, the stats overlay shows a frame
// rate, a TF preset and a dragged opacity point re-render, a server `error` is shown and
// the session goes on, the screenshot button downloads the final PNG, a reload restores
// the view from the URL hash, and after a server restart the page reconnects and restores
// the view. Saves tests/browser/artifacts/viewer.png (copied to $VS_BROWSER_ARTIFACTS if
// set). The server must exit 0 on SIGTERM. Fails when chromium is missing.

import { test } from 'node:test';
import assert from 'node:assert/strict';
import { spawn, execFile } from 'node:child_process';
import { once } from 'node:events';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import readline from 'node:readline';
import { fileURLToPath, pathToFileURL } from 'node:url';

const HERE = path.dirname(fileURLToPath(import.meta.url));
const ROOT = path.resolve(HERE, '..', '..');
const VS_BUILD = path.resolve(ROOT, process.env.VS_BUILD || 'build');
const VOLSTREAM = path.join(VS_BUILD, 'server', 'volstream');
const CHROMIUM = process.env.VS_CHROMIUM || '/usr/bin/chromium';
const ARTIFACTS = path.join(HERE, 'artifacts');
const STORE_SPEC = 'phantom:shepp-logan:64x64x64:u8';

// Image comparisons on a 64×64 grey thumbnail of the 3D canvas, mean |Δ| in 0..255.
const CHANGED = 2.0; // at least this: the image changed
const SAME = 1.5; // at most this: the same view (final frames of the same state)

// ------------------------------------------------------------------ helpers

function withTimeout(promise, ms, what) {
  let t;
  const timeout = new Promise((_, reject) => {
    t = setTimeout(() => reject(new Error(`timed out after ${ms} ms: ${what}`)), ms);
  });
  return Promise.race([promise, timeout]).finally(() => clearTimeout(t));
}

function run(cmd, args, ms) {
  return new Promise((resolve, reject) => {
    execFile(cmd, args, { timeout: ms, maxBuffer: 16 << 20 }, (err, stdout, stderr) => {
      if (err) reject(new Error(`${cmd} ${args.join(' ')} failed: ${err.message}\n${stderr}`));
      else resolve(stdout);
    });
  });
}

/** Starts `volstream serve`; resolves {proc, url, log()} once the URL line is printed. */
async function startServer(store, port = 0) {
  const proc = spawn(VOLSTREAM, ['serve', store, '--port', String(port)], { stdio: ['ignore', 'pipe', 'pipe'] });
  const lines = [];
  const log = () => lines.join('\n');
  proc.stderr.on('data', (d) => lines.push(...d.toString().trimEnd().split('\n').map((l) => `[stderr] ${l}`)));
  const rl = readline.createInterface({ input: proc.stdout });
  const first = new Promise((resolve, reject) => {
    rl.once('line', resolve);
    proc.once('exit', (code, sig) => reject(new Error(`volstream serve exited (${code ?? sig}) before printing its URL\n${log()}`)));
  });
  rl.on('line', (l) => lines.push(`[stdout] ${l}`));
  const url = (await withTimeout(first, 20000, 'the server URL on stdout')).trim();
  assert.match(url, /^http:\/\/[^/]+\/(\?token=.*)?$/, `first stdout line is the URL: ${url}`);
  const exited = once(proc, 'exit');
  return { proc, url, log, exited };
}

async function stopServer(server, what = '') {
  if (server.proc.exitCode !== null || server.proc.signalCode !== null) return server.proc.exitCode;
  server.proc.kill('SIGTERM');
  const [code, signal] = await withTimeout(server.exited, 15000, `the server to exit after SIGTERM${what}`);
  assert.equal(signal, null, `server killed by ${signal}\n${server.log()}`);
  return code;
}

function decodeHash(hash) {
  const h = hash.replace(/^#/, '');
  assert.ok(h.startsWith('v='), `hash holds the view state: ${hash}`);
  const b64 = h.slice(2).replace(/-/g, '+').replace(/_/g, '/');
  return JSON.parse(Buffer.from(b64, 'base64').toString('utf8'));
}

/** 64×64 grey thumbnail of a canvas (in the page). */
async function thumb(page, selector = '#view3d') {
  return page.evaluate((sel) => {
    const src = document.querySelector(sel);
    const c = document.createElement('canvas');
    c.width = 64;
    c.height = 64;
    const g = c.getContext('2d', { willReadFrequently: true });
    g.drawImage(src, 0, 0, 64, 64);
    const d = g.getImageData(0, 0, 64, 64).data;
    const out = new Array(64 * 64);
    for (let i = 0; i < out.length; i++) out[i] = (d[i * 4] + d[i * 4 + 1] + d[i * 4 + 2]) / 3;
    return out;
  }, selector);
}
const meanAbsDiff = (a, b) => a.reduce((s, v, i) => s + Math.abs(v - b[i]), 0) / a.length;
const mean = (a) => a.reduce((s, v) => s + v, 0) / a.length;

/** Waits until the 3D view shows a final frame of its current state (every change sent). */
async function waitFinal(page, ms, what) {
  await withTimeout(
    page.waitForFunction(() => {
      const v = window.volstream;
      const f = v.frames().last;
      return f && f.kind === 2 && !v.S.dirty.camera && !v.S.dirty.tf && f.requestId >= v.S.lastChange3d;
    }, null, { timeout: ms, polling: 50 }),
    ms + 1000,
    what,
  );
}

const lastChange = (page) => page.evaluate(() => window.volstream.S.lastChange3d);

// ------------------------------------------------------------------ tests without a browser

test('presets.js holds the points of config/tf/*.json', async () => {
  const { PRESET_POINTS } = await import(pathToFileURL(path.join(ROOT, 'client/web/presets.js')).href);
  const dir = path.join(ROOT, 'config/tf');
  const names = fs.readdirSync(dir).filter((f) => f.endsWith('.json')).map((f) => f.slice(0, -5)).sort();
  assert.deepEqual(Object.keys(PRESET_POINTS).sort(), names);
  for (const n of names) {
    const j = JSON.parse(fs.readFileSync(path.join(dir, `${n}.json`), 'utf8'));
    assert.deepEqual(PRESET_POINTS[n].points, j.points.map((p) => [p.x, ...p.rgba]), n);
    assert.deepEqual(PRESET_POINTS[n].domain, j.domain, `${n} domain`);
  }
});

test('frame header parsing follows PROTOCOL.md', async () => {
  const { parseFrame, buildFrame, FrameError } = await import(pathToFileURL(path.join(ROOT, 'client/web/protocol.js')).href);
  const payload = new Uint8Array([1, 2, 3, 4, 5]);
  const good = buildFrame({ frameId: 7, requestId: 42, width: 320, height: 200, encoding: 2, kind: 2, view: 3, flags: 3, completeness: 0.5, finestLevel: 1, coarsestLevel: 2, bricksDrawn: 9 }, payload);
  const f = parseFrame(good);
  assert.equal(f.frameId, 7);
  assert.equal(f.requestId, 42);
  assert.equal(f.width, 320);
  assert.equal(f.height, 200);
  assert.equal(f.mime, 'image/png');
  assert.equal(f.kindName, 'final');
  assert.equal(f.viewName, 'sagittal');
  assert.ok(f.complete && f.lossless);
  assert.equal(f.completeness, 0.5);
  assert.ok(Number.isNaN(f.maxError));
  assert.equal(f.finestLevel, 1);
  assert.equal(f.coarsestLevel, 2);
  assert.equal(f.bricksDrawn, 9);
  assert.deepEqual([...f.payload], [...payload]);
  const mutate = (off, setter) => {
    const b = good.slice(0);
    setter(new DataView(b), off);
    return b;
  };
  const bad = {
    short: good.slice(0, 63),
    magic: mutate(0, (d) => d.setUint8(0, 0x58)),
    header_bytes: mutate(4, (d, o) => d.setUint16(o, 63, true)),
    header_bytes_over_length: mutate(4, (d, o) => d.setUint16(o, 70, true)),
    version: mutate(6, (d, o) => d.setUint16(o, 2, true)),
    reserved: mutate(60, (d, o) => d.setUint32(o, 1, true)),
    encoding: mutate(20, (d, o) => d.setUint8(o, 3)),
    kind: mutate(21, (d, o) => d.setUint8(o, 3)),
    view: mutate(22, (d, o) => d.setUint8(o, 4)),
    flags: mutate(23, (d, o) => d.setUint8(o, 4)),
    payload_bytes: mutate(56, (d, o) => d.setUint32(o, 4, true)),
  };
  for (const [what, b] of Object.entries(bad)) assert.throws(() => parseFrame(b), FrameError, what);
  // a later version may append header fields: readers use header_bytes
  const longer = new ArrayBuffer(72 + 5);
  new Uint8Array(longer).set(new Uint8Array(good, 0, 64));
  new Uint8Array(longer, 72).set(payload);
  new DataView(longer).setUint16(4, 72, true);
  assert.deepEqual([...parseFrame(longer).payload], [...payload]);
});

// ------------------------------------------------------------------ the browser test

test('web viewer against volstream serve', { timeout: 170000 }, async (t) => {
  // No silent skip: scripts/setup installs chromium, so its absence is a failure.
  assert.ok(fs.existsSync(CHROMIUM), `no chromium at ${CHROMIUM} (apt-get install chromium)`);
  assert.ok(fs.existsSync(VOLSTREAM), `no server binary at ${VOLSTREAM} (build first, or set VS_BUILD)`);
  let chromium;
  try {
    ({ chromium } = await import('playwright-core'));
  } catch (e) {
    assert.fail(`playwright-core is not installed: run npm install in tests/browser (${e.message})`);
  }

  const tmp = fs.mkdtempSync(path.join(os.tmpdir(), 'volstream-browser-'));
  const store = path.join(tmp, 'phantom.vbs');
  await run(VOLSTREAM, ['build', STORE_SPEC, '-o', store], 60000);
  assert.ok(fs.existsSync(store), 'store built');

  let server = await startServer(store);
  const browser = await chromium.launch({
    executablePath: CHROMIUM,
    args: ['--no-sandbox', '--disable-dev-shm-usage', '--use-angle=swiftshader', '--enable-unsafe-swiftshader'],
    timeout: 30000,
  });
  const pageErrors = [];
  const consoleErrors = [];
  try {
    const context = await browser.newContext({ viewport: { width: 1000, height: 640 }, deviceScaleFactor: 1, acceptDownloads: true });
    const page = await context.newPage();
    page.setDefaultTimeout(20000);
    page.on('pageerror', (e) => pageErrors.push(e.message));
    page.on('console', (m) => {
      if (m.type() === 'error') consoleErrors.push(m.text());
    });
    // a small image (llvmpipe renders slowly): half the canvas size, about 275 × 300
    const pageUrl = new URL(server.url);
    pageUrl.searchParams.set('scale', '0.5');

    await t.test('page loads and shows a first frame', async () => {
      await page.goto(pageUrl.href, { timeout: 20000 });
      await withTimeout(page.waitForFunction(() => window.volstream && window.volstream.frames().view3d > 0, null, { timeout: 30000 }), 31000, 'first frame');
      const hello = await page.evaluate(() => ({ ready: window.volstream.S.ready, dataset: window.volstream.S.dataset && window.volstream.S.dataset.name }));
      assert.ok(hello.ready, 'welcome received');
      assert.ok(hello.dataset, 'a dataset is open');
      await waitFinal(page, 30000, 'final frame of the default view');
      const img = await thumb(page);
      assert.ok(mean(img) > 3, `the first final frame is not black (mean ${mean(img).toFixed(2)})`);
      assert.equal(await page.locator('#loading').getAttribute('data-show'), '0', 'the loading overlay is gone');
    });

    let before;
    let afterDrag;
    await t.test('orbit drag changes the image', async () => {
      before = await thumb(page);
      const box = await page.locator('#view3d').boundingBox();
      const cx = box.x + box.width / 2;
      const cy = box.y + box.height / 2;
      const changeBefore = await lastChange(page);
      await page.mouse.move(cx, cy);
      await page.mouse.down();
      await page.mouse.move(cx + 140, cy + 30, { steps: 14 });
      await page.mouse.up();
      assert.ok((await lastChange(page)) > changeBefore, 'camera messages were sent');
      await waitFinal(page, 30000, 'final frame after the drag');
      afterDrag = await thumb(page);
      const d = meanAbsDiff(before, afterDrag);
      t.diagnostic(`drag: mean |Δ| ${d.toFixed(2)}`);
      assert.ok(d > CHANGED, `image changed after orbiting (mean |Δ| ${d.toFixed(2)})`);
    });

    await t.test('stats overlay shows a frame rate', async () => {
      const text = await page.locator('#stats').textContent();
      assert.match(text, /fps\s*[0-9]/);
      assert.match(text, /latency \d+ ms/, 'a round-trip latency was measured');
    });

    let afterTf;
    await t.test('TF preset change re-renders', async () => {
      const presets = await page.evaluate(() => window.volstream.S.presets);
      const current = await page.evaluate(() => window.volstream.S.tf.preset);
      const other = presets.includes('bone') && current !== 'bone' ? 'bone' : presets.find((p) => p !== current);
      assert.ok(other, `another preset exists (${presets.join(', ')})`);
      const framesBefore = await page.evaluate(() => window.volstream.frames().view3d);
      await page.selectOption('#preset', other);
      await waitFinal(page, 30000, `final frame with preset ${other}`);
      assert.ok((await page.evaluate(() => window.volstream.frames().view3d)) > framesBefore, 'new frames arrived');
      afterTf = await thumb(page);
      const d = meanAbsDiff(afterDrag, afterTf);
      t.diagnostic(`preset ${other}: mean |Δ| ${d.toFixed(2)}`);
      assert.ok(d > CHANGED, `image changed with preset ${other} (mean |Δ| ${d.toFixed(2)})`);
    });

    await t.test('dragging an opacity point re-renders', async () => {
      // the point of highest opacity, dragged down to a third of it
      const { index, pos, box } = await page.evaluate(() => {
        const ed = window.volstream.editor;
        let index = 0;
        ed.points.forEach((p, i) => {
          if (p.rgba[3] >= ed.points[index].rgba[3]) index = i;
        });
        const r = ed.canvas.getBoundingClientRect();
        return { index, pos: ed.pointPosition(index), box: { x: r.left, y: r.top, h: r.height } };
      });
      const alphaBefore = await page.evaluate((i) => window.volstream.editor.points[i].rgba[3], index);
      const x = box.x + pos[0];
      const y = box.y + pos[1];
      await page.mouse.move(x, y);
      await page.mouse.down();
      await page.mouse.move(x, y + (box.h - 14 - pos[1]) * 0.6, { steps: 8 });
      await page.mouse.up();
      const tf = await page.evaluate(() => window.volstream.S.tf);
      assert.ok(Array.isArray(tf.points), 'the TF is now custom points');
      assert.ok(tf.points[index].rgba[3] < alphaBefore, `opacity lowered (${alphaBefore} → ${tf.points[index].rgba[3]})`);
      await waitFinal(page, 30000, 'final frame after moving a TF point');
      const img = await thumb(page);
      const d = meanAbsDiff(afterTf, img);
      t.diagnostic(`opacity point: mean |Δ| ${d.toFixed(2)}`);
      assert.ok(d > 0.3, `image changed after the opacity edit (mean |Δ| ${d.toFixed(2)})`);
      afterTf = img;
    });

    await t.test('a server error is shown and the session continues', async () => {
      await page.evaluate(() => window.volstream.S.ws.send(JSON.stringify({ type: 'camera', eye: [1, 1, 1], target: [1, 1, 1], id: 4000000000 })));
      await page.waitForSelector('#toasts .toast code', { timeout: 10000 });
      const toastText = await page.locator('#toasts .toast').last().textContent();
      assert.match(toastText, /bad_camera/, `toast names the error code: ${toastText}`);
      const errors = await page.evaluate(() => window.volstream.errors());
      assert.ok(errors.some((e) => e.code === 'bad_camera'), JSON.stringify(errors));
      // still usable: an arrow key orbits and a new final frame arrives
      const framesBefore = await page.evaluate(() => window.volstream.frames().view3d);
      await page.locator('#view3d').focus().catch(() => {});
      await page.keyboard.press('ArrowLeft');
      await page.keyboard.press('ArrowRight');
      await waitFinal(page, 30000, 'final frame after the error');
      assert.ok((await page.evaluate(() => window.volstream.frames().view3d)) > framesBefore, 'frames after the error');
      await page.evaluate(() => document.querySelectorAll('#toasts .toast').forEach((e) => e.remove()));
    });

    await t.test('screenshot button downloads the final PNG', async () => {
      const downloading = page.waitForEvent('download', { timeout: 20000 });
      await page.click('#btn-shot');
      const dl = await downloading;
      const file = path.join(tmp, dl.suggestedFilename());
      await dl.saveAs(file);
      const bytes = fs.readFileSync(file);
      assert.deepEqual([...bytes.subarray(0, 8)], [0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a], 'a PNG');
      const w = bytes.readUInt32BE(16);
      const h = bytes.readUInt32BE(20);
      const last = await page.evaluate(() => window.volstream.frames().last);
      assert.deepEqual([w, h], [last.width, last.height], 'the final frame itself');
      fs.mkdirSync(ARTIFACTS, { recursive: true });
      fs.copyFileSync(file, path.join(ARTIFACTS, 'final-frame.png'));
    });

    let hash;
    let shown;
    await t.test('reload restores the view from the URL hash', async () => {
      await page.waitForTimeout(700); // the hash is written debounced
      hash = await page.evaluate(() => location.hash);
      const state = decodeHash(hash);
      const cam = await page.evaluate(() => window.volstream.camera());
      const round = (v) => Number(v.toPrecision(6));
      assert.deepEqual(state.c, [...cam.eye, ...cam.target].map(round), 'camera in the hash');
      assert.ok(state.t && Array.isArray(state.t.p), 'edited TF points in the hash');
      shown = await thumb(page);

      await page.reload({ timeout: 20000 });
      await withTimeout(page.waitForFunction(() => window.volstream && window.volstream.frames().view3d > 0, null, { timeout: 30000 }), 31000, 'first frame after reload');
      await waitFinal(page, 30000, 'final frame after reload');
      const cam2 = await page.evaluate(() => window.volstream.camera());
      assert.deepEqual([...cam2.eye, ...cam2.target], state.c, 'camera restored exactly from the hash');
      const tf2 = await page.evaluate(() => window.volstream.S.tf);
      assert.deepEqual(tf2.points.map((p) => [p.x, ...p.rgba]), state.t.p, 'TF points restored');
      await page.waitForTimeout(700);
      assert.equal(await page.evaluate(() => location.hash), hash, 'the page keeps the same view state');
      const d = meanAbsDiff(shown, await thumb(page));
      t.diagnostic(`reload: mean |Δ| ${d.toFixed(2)}`);
      assert.ok(d < SAME, `the restored view looks the same (mean |Δ| ${d.toFixed(2)})`);
    });

    await t.test('screenshot artifact', async () => {
      fs.mkdirSync(ARTIFACTS, { recursive: true });
      const out = path.join(ARTIFACTS, 'viewer.png');
      await page.screenshot({ path: out });
      if (process.env.VS_BROWSER_ARTIFACTS) {
        fs.mkdirSync(process.env.VS_BROWSER_ARTIFACTS, { recursive: true });
        fs.copyFileSync(out, path.join(process.env.VS_BROWSER_ARTIFACTS, 'viewer.png'));
        fs.copyFileSync(path.join(ARTIFACTS, 'final-frame.png'), path.join(process.env.VS_BROWSER_ARTIFACTS, 'final-frame.png'));
      }
    });

    await t.test('server restart: countdown, reconnect, view restored', async () => {
      const port = new URL(server.url).port;
      // the page is still connected (WebSocket and keep-alive HTTP): shutdown must not wait for it
      const code = await stopServer(server, ' with a browser page connected');
      assert.equal(code, 0, `server exit status after SIGTERM\n${server.log()}`);
      await page.waitForSelector('#reconnect:not([hidden])', { timeout: 10000 });
      const text = await page.locator('#rc-text').textContent();
      assert.match(text, /reconnect/i, `reconnect banner: ${text}`);
      server = await startServer(store, port);
      const framesBefore = await page.evaluate(() => window.volstream.frames().view3d);
      await page.click('#rc-now').catch(() => {}); // no need to wait out the back-off
      await withTimeout(page.waitForFunction((n) => window.volstream.S.ready && window.volstream.frames().view3d > n, framesBefore, { timeout: 30000 }), 31000, 'frames after reconnecting');
      await waitFinal(page, 30000, 'final frame after reconnecting');
      assert.ok(await page.locator('#reconnect').isHidden(), 'the banner is gone');
      await page.waitForTimeout(700);
      assert.equal(await page.evaluate(() => location.hash), hash, 'the view state survived the restart');
      const d = meanAbsDiff(shown, await thumb(page));
      t.diagnostic(`restart: mean |Δ| ${d.toFixed(2)}`);
      assert.ok(d < SAME, `the restored view looks the same after the restart (mean |Δ| ${d.toFixed(2)})`);
    });

    await t.test('server SIGKILLed while the view rotates: automatic reconnect, frames continue', async () => {
      const port = new URL(server.url).port;
      const box = await page.locator('#view3d').boundingBox();
      const cx = box.x + box.width / 2, cy = box.y + box.height / 2;
      // rotate continuously (a drag in small steps) while the server is killed
      let rotating = true;
      const drag = (async () => {
        await page.mouse.move(cx - 60, cy);
        await page.mouse.down();
        for (let i = 0; rotating && i < 400; i++) {
          await page.mouse.move(cx - 60 + (i % 120), cy + ((i * 7) % 20));
          await page.waitForTimeout(25);
        }
        await page.mouse.up();
      })();
      const framesBeforeKill = await page.evaluate(() => window.volstream.frames().view3d);
      await withTimeout(page.waitForFunction((n) => window.volstream.frames().view3d > n + 2, framesBeforeKill, { timeout: 20000 }), 21000, 'frames while rotating');
      server.proc.kill('SIGKILL');
      const [, signal] = await withTimeout(server.exited, 10000, 'the server to die on SIGKILL');
      assert.equal(signal, 'SIGKILL');
      await page.waitForSelector('#reconnect:not([hidden])', { timeout: 10000 });
      server = await startServer(store, port);
      const framesBefore = await page.evaluate(() => window.volstream.frames().view3d);
      // no click: the back-off (1 s, then 2 s, ...) must bring it back by itself
      await withTimeout(page.waitForFunction((n) => window.volstream.S.ready && window.volstream.frames().view3d > n, framesBefore, { timeout: 30000 }), 31000, 'frames after the automatic reconnect');
      rotating = false;
      await drag;
      await waitFinal(page, 30000, 'final frame after the automatic reconnect');
      assert.ok(await page.locator('#reconnect').isHidden(), 'the banner is gone');
    });

    assert.deepEqual(pageErrors, [], 'no uncaught errors in the page');
    const unexpected = consoleErrors.filter((m) => !/WebSocket|Failed to load resource|ERR_CONNECTION_REFUSED/.test(m));
    assert.deepEqual(unexpected, [], 'no console errors');
  } finally {
    await browser.close().catch(() => {});
    if (server) {
      const code = await stopServer(server);
      assert.equal(code, 0, `server exit status after SIGTERM\n${server.log()}`);
    }
    fs.rmSync(tmp, { recursive: true, force: true });
  }
});
