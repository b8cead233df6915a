// volstream wire protocol, version 1 (server/PROTOCOL.md): the binary frame
// header and the names the viewer uses. No DOM here, so Node can import it too.

export const PROTOCOL_VERSIONS = [1];
export const CLIENT_NAME = 'volstream-web';
export const FRAME_MAGIC = [0x56, 0x53, 0x46, 0x52]; // "VSFR"
export const FRAME_HEADER_BYTES = 64;

export const ENCODINGS = { 1: 'image/jpeg', 2: 'image/png' };
export const KINDS = ['interaction', 'refinement', 'final'];
export const VIEWS = ['3d', 'axial', 'coronal', 'sagittal'];
export const SLICE_VIEWS = ['axial', 'coronal', 'sagittal'];
export const MODES = ['dvr', 'mip', 'iso'];
export const KIND_FINAL = 2;
export const FLAG_COMPLETE = 1;
export const FLAG_LOSSLESS = 2;
export const LEVEL_NONE = 65535;

export class FrameError extends Error {}

/**
 * Parses one binary frame (an ArrayBuffer) per PROTOCOL.md "Server → client frames";
 * `expectedVersion` is the version agreed in `welcome`. Returns {header fields..., payload: Uint8Array, mime}. Throws FrameError for a
 * message a reader MUST reject; `err.frameId` is set when the id was readable.
 */
export function parseFrame(buffer, expectedVersion = 1) {
  const length = buffer.byteLength;
  if (length < FRAME_HEADER_BYTES) {
    throw new FrameError(`frame of ${length} bytes is shorter than the ${FRAME_HEADER_BYTES}-byte header`);
  }
  const dv = new DataView(buffer);
  for (let i = 0; i < 4; i++) {
    if (dv.getUint8(i) !== FRAME_MAGIC[i]) throw new FrameError('frame has a wrong magic (not "VSFR")');
  }
  const frameId = dv.getUint32(8, true);
  const fail = (msg) => {
    const e = new FrameError(`frame ${frameId}: ${msg}`);
    e.frameId = frameId;
    return e;
  };
  const headerBytes = dv.getUint16(4, true);
  if (headerBytes < FRAME_HEADER_BYTES) throw fail(`header_bytes ${headerBytes} < ${FRAME_HEADER_BYTES}`);
  if (headerBytes > length) throw fail(`header_bytes ${headerBytes} exceeds the message length ${length}`);
  const version = dv.getUint16(6, true);
  if (version !== expectedVersion) throw fail(`version ${version}, not the agreed ${expectedVersion}`);
  const encoding = dv.getUint8(20);
  const kind = dv.getUint8(21);
  const view = dv.getUint8(22);
  const flags = dv.getUint8(23);
  if (!(encoding in ENCODINGS)) throw fail(`unknown encoding ${encoding}`);
  if (kind >= KINDS.length) throw fail(`unknown kind ${kind}`);
  if (view >= VIEWS.length) throw fail(`unknown view ${view}`);
  if (flags & ~0x03) throw fail(`reserved flag bits set (flags 0x${flags.toString(16)})`);
  const reserved = dv.getUint32(60, true);
  if (reserved !== 0) throw fail(`reserved field ${reserved} is not zero`);
  const payloadBytes = dv.getUint32(56, true);
  if (payloadBytes !== length - headerBytes) {
    throw fail(`payload_bytes ${payloadBytes} disagrees with the message (${length - headerBytes} bytes after the header)`);
  }
  return {
    version,
    headerBytes,
    frameId,
    requestId: dv.getUint32(12, true),
    width: dv.getUint16(16, true),
    height: dv.getUint16(18, true),
    encoding,
    mime: ENCODINGS[encoding],
    kind,
    kindName: KINDS[kind],
    view,
    viewName: VIEWS[view],
    flags,
    complete: (flags & FLAG_COMPLETE) !== 0,
    lossless: (flags & FLAG_LOSSLESS) !== 0,
    completeness: dv.getFloat32(24, true),
    maxError: dv.getFloat32(28, true),
    renderMs: dv.getFloat32(32, true),
    encodeMs: dv.getFloat32(36, true),
    serverMs: dv.getFloat32(40, true),
    cacheHitRate: dv.getFloat32(44, true),
    finestLevel: dv.getUint16(48, true),
    coarsestLevel: dv.getUint16(50, true),
    bricksDrawn: dv.getUint32(52, true),
    payloadBytes,
    payload: new Uint8Array(buffer, headerBytes, payloadBytes),
    totalBytes: length,
  };
}

/** Builds a frame (used by tests and mocks; the server is the real writer). */
export function buildFrame(fields, payload) {
  const hb = FRAME_HEADER_BYTES;
  const buf = new ArrayBuffer(hb + payload.byteLength);
  const dv = new DataView(buf);
  FRAME_MAGIC.forEach((b, i) => dv.setUint8(i, b));
  dv.setUint16(4, hb, true);
  dv.setUint16(6, 1, true);
  dv.setUint32(8, fields.frameId >>> 0, true);
  dv.setUint32(12, (fields.requestId ?? 0) >>> 0, true);
  dv.setUint16(16, fields.width, true);
  dv.setUint16(18, fields.height, true);
  dv.setUint8(20, fields.encoding);
  dv.setUint8(21, fields.kind ?? 0);
  dv.setUint8(22, fields.view ?? 0);
  dv.setUint8(23, fields.flags ?? 0);
  dv.setFloat32(24, fields.completeness ?? 1, true);
  dv.setFloat32(28, fields.maxError ?? NaN, true);
  dv.setFloat32(32, fields.renderMs ?? 0, true);
  dv.setFloat32(36, fields.encodeMs ?? 0, true);
  dv.setFloat32(40, fields.serverMs ?? 0, true);
  dv.setFloat32(44, fields.cacheHitRate ?? 1, true);
  dv.setUint16(48, fields.finestLevel ?? 0, true);
  dv.setUint16(50, fields.coarsestLevel ?? 0, true);
  dv.setUint32(52, fields.bricksDrawn ?? 0, true);
  dv.setUint32(56, payload.byteLength, true);
  dv.setUint32(60, 0, true);
  new Uint8Array(buf, hb).set(payload);
  return buf;
}

/** The error-code → short human hint shown beside a server `error`. */
export const ERROR_HINTS = {
  bad_json: 'the viewer sent malformed JSON',
  bad_field: 'a field was out of range',
  missing_field: 'a required field was missing',
  unknown_type: 'unknown message type',
  unsupported_version: 'the server speaks another protocol version',
  unauthorized: 'wrong or missing token (add ?token=… to the page URL)',
  not_ready: 'message sent before the session was ready',
  unknown_dataset: 'no such dataset on this server',
  bad_name: 'invalid dataset name',
  bad_camera: 'degenerate camera',
  bad_tf: 'the renderer rejected the transfer function',
  unknown_preset: 'no such transfer-function preset',
  internal: 'the server failed to render',
  too_large: 'message too large',
};
