// The side panels: each joint's command against its limits, the governor's flags, the
// controller's state, the latency strip and the state banner.

const el = (tag, cls, text) => {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (text !== undefined) e.textContent = text;
  return e;
};

/** Bars for `joints` (`GET /v1/robots` JointInfo: name, lower, upper, home). */
export class JointBars {
  constructor(root) { this.root = root; this.rows = new Map(); }

  setRobot(joints) {
    this.root.replaceChildren();
    this.rows.clear();
    this.joints = joints;
    for (const j of joints) {
      const bar = el('div', 'bar');
      const home = el('div', 'home');
      home.style.left = `${this.frac(j, j.home) * 100}%`;
      const pos = el('div', 'pos');
      bar.append(home, pos);
      const value = el('span', 'mono', '–');
      const row = el('div', 'joint');
      row.append(el('span', null, j.name), bar, value);
      row.title = `${j.name}: ${j.lower.toFixed(2)} … ${j.upper.toFixed(2)}`;
      this.root.append(row);
      this.rows.set(j.name, { bar, pos, value });
    }
  }

  frac(j, v) { return Math.max(0, Math.min(1, (v - j.lower) / (j.upper - j.lower))); }

  /** `command`: positions per `names`; `limited`: per joint, the interventions (may be absent). */
  show(names, positions, limited) {
    if (!this.joints) return;
    names.forEach((name, i) => {
      const row = this.rows.get(name);
      const j = this.joints.find((x) => x.name === name);
      if (!row || !j || positions[i] === undefined) return;
      row.pos.style.left = `calc(${this.frac(j, positions[i]) * 100}% - 2px)`;
      row.value.textContent = positions[i].toFixed(3);
      row.bar.classList.toggle('limited', !!(limited && limited[i] && limited[i].length));
    });
  }
}

/** The governor's status list: `ok` or every flag that applied. */
export function showFlags(root, status) {
  root.replaceChildren(...(status || []).map((s) => el('span', s === 'ok' ? 'ok' : 'warn', s)));
}

/** The controller's state as the server reports it. */
export function showController(root, c) {
  if (!c) { root.textContent = '–'; return; }
  root.textContent = [
    `connected  ${c.connected}`, `engaged    ${c.engaged}`, `estopped   ${c.estopped}${c.estop_reason ? ` (${c.estop_reason})` : ''}`,
    `holding    ${c.holding}`, `tracking   ${c.tracking}`,
    `state age  ${c.state_age_ms == null ? '–' : `${Math.round(c.state_age_ms)} ms`}`,
  ].join('\n');
}

/** The latency strip: per stage (server) and capture-to-command (this page's clock). */
export function showLatency(root, stages, captureToCommandMs) {
  const rows = Object.entries(stages || {}).filter(([, v]) => typeof v === 'number');
  if (captureToCommandMs != null) rows.push(['capture→command', captureToCommandMs]);
  const max = Math.max(1, ...rows.map(([, v]) => v));
  root.replaceChildren(...rows.map(([k, v]) => {
    const row = el('div', 'row');
    const fill = el('div', 'fill');
    fill.style.width = `${(v / max) * 100}%`;
    const track = el('div');
    track.append(fill);
    row.append(el('span', null, k), track, el('span', 'mono', v.toFixed(1)));
    return row;
  }));
}

/**
 * The banner's state from what is known: `disconnected` (no server), `error`, `preview`,
 * `estopped`, `waiting` (no controller), `tracking-lost`, `holding`, `engaged`,
 * `disengaged`. The first that applies wins: a latched stop outranks everything the
 * controller says, because it is what the robot does.
 */
export function bannerState({ connected, error, preview, controller }) {
  if (error) return ['error', error];
  if (!connected) return ['disconnected', 'disconnected'];
  if (preview) return ['preview', 'preview (no robot)'];
  const c = controller;
  if (!c) return ['waiting', 'waiting for controller'];
  if (c.estopped) return ['estopped', `e-stopped${c.estop_reason ? `: ${c.estop_reason}` : ''}`];
  if (!c.connected) return ['waiting', 'waiting for controller'];
  if (!c.tracking) return ['tracking-lost', 'tracking lost'];
  if (c.holding) return ['holding', 'holding'];
  if (c.engaged) return ['engaged', 'engaged'];
  return ['disengaged', 'disengaged'];
}

/** Appends an event line, newest first, keeping the last 50. */
export function logEvent(root, text) {
  const li = el('li', null, `${new Date().toISOString().slice(11, 23)} ${text}`);
  root.prepend(li);
  while (root.children.length > 50) root.lastChild.remove();
}
