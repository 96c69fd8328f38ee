// The server's APIs as the console uses them: the REST calls (with the API key, when one
// is set) and the operator WebSocket (docs/console.md, the contract in ws-protocol).

const KEY = 'posebridge.api_key';

/** The API key kept for this tab (sessionStorage: gone when the tab closes). */
export function apiKey() {
  return sessionStorage.getItem(KEY) || null;
}

/** Keeps (or, when empty, forgets) the API key. */
export function setApiKey(key) {
  if (key) sessionStorage.setItem(KEY, key);
  else sessionStorage.removeItem(KEY);
}

/** An error the server answered with: its status and JSON body ({error, kind, field}). */
export class ApiError extends Error {
  constructor(status, body) {
    super(body && body.error ? `${status}: ${body.error}` : `HTTP ${status}`);
    this.status = status;
    this.kind = body && body.kind;
    this.field = body && body.field;
  }
}

async function call(path, init = {}) {
  const headers = new Headers(init.headers || {});
  const key = apiKey();
  if (key) headers.set('Authorization', `Bearer ${key}`);
  const response = await fetch(path, { ...init, headers });
  if (!response.ok) {
    let body = null;
    try { body = await response.json(); } catch (_) { /* not JSON: the status says it */ }
    throw new ApiError(response.status, body);
  }
  return response;
}

/** `GET /v1/robots`. */
export async function robots() {
  return (await call('/v1/robots')).json();
}

/** `GET /v1/urdf/{robot}`, as text. */
export async function robotUrdf(name) {
  return (await call(`/v1/urdf/${encodeURIComponent(name)}`)).text();
}

/** `POST /v1/frames` (the stateless preview): the JPEG, optionally a robot to command. */
export async function postFrame(jpeg, { robot, hands }) {
  const q = new URLSearchParams();
  if (robot) q.set('robot', robot);
  if (hands) q.set('hands', 'true');
  const r = await call(`/v1/frames?${q}`, {
    method: 'POST', headers: { 'Content-Type': 'image/jpeg' }, body: jpeg,
  });
  return r.json();
}

/** The client clock for `capture_us`, in µs since the epoch. */
export function nowUs() {
  return Math.round((performance.timeOrigin + performance.now()) * 1000);
}

/**
 * The operator WebSocket (`/v1/robots/{robot_id}/operate`). `on` receives every server
 * message as parsed JSON, and `{type: 'closed', code, reason}` when the socket closes.
 */
export class Operator {
  constructor(robotId, { hands, takeOver }, on) {
    const scheme = location.protocol === 'https:' ? 'wss:' : 'ws:';
    this.ws = new WebSocket(`${scheme}//${location.host}/v1/robots/${encodeURIComponent(robotId)}/operate`);
    this.ws.binaryType = 'arraybuffer';
    this.attached = false;
    this.ws.onopen = () => {
      // Browsers cannot set headers on a WebSocket: the key goes in the hello.
      this.send({ type: 'hello', api_key: apiKey(), take_over: !!takeOver, hands: !!hands });
    };
    this.ws.onmessage = (m) => {
      if (typeof m.data !== 'string') return;
      let msg;
      try { msg = JSON.parse(m.data); } catch (_) { return; }
      if (msg.type === 'attached') this.attached = true;
      on(msg);
    };
    this.ws.onclose = (e) => { this.attached = false; on({ type: 'closed', code: e.code, reason: e.reason }); };
  }

  /** Whether frames can go now: attached, and the previous frame has left the socket
   *  (newest wins on the server, so queueing here would only add latency). */
  ready() {
    return this.attached && this.ws.readyState === WebSocket.OPEN && this.ws.bufferedAmount === 0;
  }

  send(msg) {
    if (this.ws.readyState === WebSocket.OPEN) this.ws.send(JSON.stringify(msg));
  }

  /** One frame: 8 bytes little-endian `capture_us`, then the JPEG. */
  async sendFrame(captureUs, jpeg) {
    const body = new Uint8Array(await jpeg.arrayBuffer());
    const msg = new Uint8Array(8 + body.length);
    new DataView(msg.buffer).setBigUint64(0, BigInt(captureUs), true);
    msg.set(body, 8);
    if (this.ws.readyState === WebSocket.OPEN) this.ws.send(msg);
  }

  estop(reason) { this.send({ type: 'estop', reason }); }
  resume() { this.send({ type: 'resume' }); }
  close() { this.ws.close(1000, 'operator stopped'); }
}
