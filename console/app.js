// The operator console: camera → JPEG frames → the robot's session over the WebSocket (or
// the stateless preview), and everything the server answers drawn back. The page's state
// is mirrored in data attributes on <body> for tests and tools (docs/console.md).

import * as api from './api.js';
import * as camera from './camera.js';
import { draw } from './overlay.js';
import * as panels from './panels.js';

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);

const state = {
  running: false,
  mode: 'operate',
  operator: null,
  connected: false,
  error: null,
  controller: null,
  jointNames: [],
  robots: [],
  robotName: null,
  timer: null,
  inFlight: false,
  reconnect: null,
  framesSent: 0,
  results: 0,
  // capture→command per result (ms), for measurements (tools read window.posebridgeConsole).
  latencies: [],
  // The server's own time per result (frame received → command), beside it.
  serverMs: [],
};
window.posebridgeConsole = state;

const bars = new panels.JointBars($('joints'));
const grabber = new camera.Grabber();
let view = null;

function setBody(name, value) { document.body.dataset[name] = String(value); }

function render() {
  const [cls, text] = panels.bannerState({
    connected: state.connected, error: state.error,
    preview: state.running && state.mode === 'preview' && !state.error, controller: state.controller,
  });
  const banner = $('banner');
  banner.className = `banner ${cls}`;
  banner.textContent = text;
  setBody('state', cls);
  panels.showController($('controller'), state.controller);
  // The e-stop is never disabled (an operator must not have to read it first); without a
  // session it says so in the events. Resume needs the session.
  $('resume').disabled = state.mode !== 'operate' || !state.connected;
}

function event(text) { panels.logEvent($('events'), text); }

async function loadRobot(name) {
  const robot = state.robots.find((r) => r.name === name);
  if (!robot || state.robotName === name) return;
  state.robotName = name;
  $('robot').value = name;
  bars.setRobot(robot.joints);
  state.jointNames = robot.joints.map((j) => j.name);
  setBody('robotJoints', robot.joints.length);
  if (!view) return;
  try {
    view.setUrdf(await api.robotUrdf(name));
    setBody('robot3d', name);
    $('robot3d-note').textContent = '';
  } catch (e) {
    $('robot3d-note').textContent = `robot model: ${e.message}`;
  }
}

/** A result from either path, in one shape: {width, height, people, hands, command, latency}. */
function showResult(r, captureUs) {
  const drawn = draw($('overlay'), r);
  state.results += 1;
  setBody('results', state.results);
  setBody('keypointsDrawn', drawn.body);
  setBody('handPointsDrawn', drawn.hands);
  const c = r.command;
  if (c) {
    const names = c.joint_names || state.jointNames;
    bars.show(names, c.positions, c.limited_by);
    panels.showFlags($('flags'), c.status);
    if (view) view.show(names, c.positions);
    setBody('command', c.positions.map((p) => p.toFixed(4)).join(','));
  }
  let ms = null;
  if (captureUs) {
    ms = (api.nowUs() - captureUs) / 1000;
    state.latencies.push(ms);
    if (state.latencies.length > 10000) state.latencies.shift();
    if (r.latency && Number.isFinite(r.latency.total)) {
      state.serverMs.push(r.latency.total);
      if (state.serverMs.length > 10000) state.serverMs.shift();
    }
    setBody('captureToCommandMs', ms.toFixed(1));
  }
  panels.showLatency($('latency'), r.latency, ms);
}

function onMessage(msg) {
  switch (msg.type) {
    case 'attached':
      state.connected = true;
      state.error = null;
      state.jointNames = msg.joint_names || state.jointNames;
      event(`attached to ${msg.robot_id} (${msg.robot}) as ${msg.operator_id}`);
      if (msg.robot) loadRobot(msg.robot);
      break;
    case 'controller':
      state.controller = msg;
      // The robot is the controller's: it may come (or change) after the attach.
      if (msg.joint_names && msg.joint_names.length) state.jointNames = msg.joint_names;
      if (msg.robot) loadRobot(msg.robot);
      break;
    case 'result':
      showResult(msg, msg.capture_us);
      break;
    case 'event':
      event(`${msg.kind}${msg.detail ? `: ${msg.detail}` : ''}`);
      break;
    case 'error':
      // Fatal ones close the socket next; the banner keeps the reason and no retry follows.
      state.error = `${msg.code}${msg.field ? ` (${msg.field})` : ''}: ${msg.message}`;
      event(`error ${state.error}`);
      break;
    case 'closed':
      state.connected = false;
      state.controller = null;
      state.operator = null;
      event(`disconnected (${msg.code}${msg.reason ? ` ${msg.reason}` : ''})`);
      if (state.running && state.mode === 'operate' && !state.error) {
        state.reconnect = setTimeout(connect, 2000);
      }
      break;
    default:
      break;
  }
  render();
}

function connect() {
  state.reconnect = null;
  if (!state.running) return;
  // Messages from a socket this page has since replaced (Stop, Start) are dropped: its
  // late `closed` must not tear down the new one.
  const op = new api.Operator($('robot-id').value.trim(), {
    hands: $('hands').checked, takeOver: $('take-over').checked,
  }, (msg) => { if (state.operator === op) onMessage(msg); });
  state.operator = op;
}

async function tick() {
  const video = $('video');
  if (state.mode === 'operate') {
    const op = state.operator;
    if (!op || !op.ready() || state.inFlight) return;
    state.inFlight = true;
    try {
      const captureUs = api.nowUs();
      const frame = await grabber.grab(video);
      if (frame) { await op.sendFrame(captureUs, frame.jpeg); state.framesSent += 1; }
    } finally { state.inFlight = false; }
  } else {
    if (state.inFlight) return;
    state.inFlight = true;
    try {
      const captureUs = api.nowUs();
      const frame = await grabber.grab(video);
      if (!frame) return;
      state.framesSent += 1;
      const r = await api.postFrame(frame.jpeg, { robot: $('robot').value, hands: $('hands').checked });
      state.error = null;
      state.connected = true;
      showResult({ ...r, latency: r.timings_ms }, captureUs);
    } catch (e) {
      state.connected = false;
      state.error = e instanceof api.ApiError ? e.message : null;
      if (!state.error) event(`preview: ${e.message}`);
    } finally { state.inFlight = false; render(); }
  }
  setBody('framesSent', state.framesSent);
}

async function start() {
  stop();
  api.setApiKey($('api-key').value.trim());
  state.error = null;
  state.mode = $('mode').value;
  state.running = true;
  try {
    await camera.start($('video'), $('camera').value || undefined);
    await listCameras();
  } catch (e) {
    state.error = `camera: ${e.message}`;
    state.running = false;
    render();
    return;
  }
  if (state.mode === 'operate') connect();
  state.timer = setInterval(tick, 1000 / Number($('fps').value));
  render();
}

function stop() {
  state.running = false;
  clearInterval(state.timer);
  clearTimeout(state.reconnect);
  if (state.operator) state.operator.close();
  state.operator = null;
  state.connected = false;
  state.controller = null;
  render();
}

function estop() {
  if (state.operator && state.connected) { state.operator.estop('operator button'); event('e-stop sent'); }
  else event('e-stop: not attached to a robot, nothing sent');
}

async function listCameras() {
  const select = $('camera');
  const current = select.value;
  const list = await camera.cameras();
  select.replaceChildren(...list.map((d, i) => {
    const o = document.createElement('option');
    o.value = d.deviceId;
    o.textContent = d.label || `camera ${i + 1}`;
    return o;
  }));
  if (current) select.value = current;
}

async function loadRobots() {
  try {
    const r = await api.robots();
    state.robots = r.robots;
    $('robot').replaceChildren(...r.robots.map((x) => {
      const o = document.createElement('option');
      o.value = x.name; o.textContent = x.name;
      return o;
    }));
    await loadRobot(params.get('robot') || (r.robots[0] && r.robots[0].name));
  } catch (e) {
    // 401/403: the key is missing or wrong; the banner says so until Start with a key.
    state.error = `robots: ${e.message}`;
    render();
  }
}

function init() {
  $('api-key').value = api.apiKey() || '';
  for (const [id, key] of [['robot-id', 'robot_id'], ['mode', 'mode'], ['fps', 'fps']]) {
    if (params.get(key)) $(id).value = params.get(key);
  }
  if (params.get('hands') === 'false') $('hands').checked = false;
  try {
    view = new (window.RobotViewClass)($('robot3d'));
  } catch (e) {
    $('robot3d-note').textContent = `3D view unavailable: ${e.message}`;
  }
  $('start').onclick = start;
  $('stop').onclick = stop;
  $('estop').onclick = estop;
  $('resume').onclick = () => { if (state.operator) { state.operator.resume(); event('resume sent'); } };
  $('robot').onchange = () => loadRobot($('robot').value);
  $('api-key').onchange = () => { api.setApiKey($('api-key').value.trim()); state.error = null; loadRobots(); };
  const typing = () => ['INPUT', 'SELECT', 'TEXTAREA'].includes(document.activeElement && document.activeElement.tagName);
  // Capture phase, and keyup swallowed too: a focused button (Resume!) must never take
  // the space bar as a click.
  window.addEventListener('keydown', (e) => {
    if (e.code === 'Space' && !typing()) { e.preventDefault(); e.stopPropagation(); estop(); }
  }, true);
  window.addEventListener('keyup', (e) => {
    if (e.code === 'Space' && !typing()) { e.preventDefault(); e.stopPropagation(); }
  }, true);
  render();
  listCameras().catch(() => {});
  loadRobots().then(() => { if (params.get('autostart') === '1') start(); });
}

// The 3D view loads three.js (≈0.7 MB); the rest of the page works without it.
import('./robot3d.js')
  .then((m) => { window.RobotViewClass = m.RobotView; })
  .catch((e) => { console.warn('robot3d', e); window.RobotViewClass = function () { throw e; }; })
  .finally(init);
