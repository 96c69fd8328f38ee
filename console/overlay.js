// The skeleton and hand landmarks over the video, coloured by each joint's `source`
// (detected / filled by the IK / held) with opacity from its visibility.

// MediaPipe's 33-landmark body topology (src/pose/topology.rs).
const BODY_EDGES = [
  [0, 1], [1, 2], [2, 3], [3, 7], [0, 4], [4, 5], [5, 6], [6, 8], [9, 10],
  [11, 12], [11, 13], [13, 15], [15, 17], [15, 19], [15, 21], [17, 19],
  [12, 14], [14, 16], [16, 18], [16, 20], [16, 22], [18, 20],
  [11, 23], [12, 24], [23, 24], [23, 25], [24, 26], [25, 27], [26, 28],
  [27, 29], [28, 30], [29, 31], [30, 32], [27, 31], [28, 32],
];
// The 21-landmark hand (src/hands/topology.rs).
const HAND_EDGES = [
  [0, 1], [1, 2], [2, 3], [3, 4], [0, 5], [5, 6], [6, 7], [7, 8], [5, 9], [9, 10],
  [10, 11], [11, 12], [9, 13], [13, 14], [14, 15], [15, 16], [13, 17], [0, 17],
  [17, 18], [18, 19], [19, 20],
];

const COLOURS = { detected: '#00e676', filled: '#ff9100', held: '#b0bec5' };

/** `detected`, `filled` (`ik_geometric`, `ik_mlp`) or `held`. */
export function sourceClass(source) {
  if (source === 'held') return 'held';
  if (source && source.startsWith('ik')) return 'filled';
  return 'detected';
}

/** Below this the keypoint is drawn faint (and its edges not at all). */
const MIN_VISIBILITY = 0.1;

/**
 * Draws `result` (people, hands, width, height) on `canvas`; returns how many body
 * keypoints and hand points were drawn (the page exposes them for tests).
 */
export function draw(canvas, result) {
  const ctx = canvas.getContext('2d');
  if (!result) {
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    return { body: 0, hands: 0 };
  }
  if (canvas.width !== result.width || canvas.height !== result.height) {
    canvas.width = result.width;
    canvas.height = result.height;
  }
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const r = Math.max(2, canvas.width / 160);
  let body = 0, hands = 0;
  for (const person of result.people || []) {
    const source = new Map((person.joints || []).map((j) => [j.name, sourceClass(j.source)]));
    const kp = person.keypoints || [];
    const vis = (k) => Math.max(0, Math.min(1, k.visibility ?? 1));
    ctx.lineWidth = r * 0.8;
    for (const [a, b] of BODY_EDGES) {
      const p = kp[a], q = kp[b];
      if (!p || !q || vis(p) < MIN_VISIBILITY || vis(q) < MIN_VISIBILITY) continue;
      ctx.globalAlpha = Math.min(vis(p), vis(q));
      ctx.strokeStyle = '#e0e0e0';
      ctx.beginPath(); ctx.moveTo(p.x, p.y); ctx.lineTo(q.x, q.y); ctx.stroke();
    }
    for (const k of kp) {
      ctx.globalAlpha = Math.max(0.25, vis(k));
      ctx.fillStyle = COLOURS[source.get(k.name) || 'detected'];
      ctx.beginPath(); ctx.arc(k.x, k.y, r, 0, 2 * Math.PI); ctx.fill();
      body += 1;
    }
  }
  ctx.globalAlpha = 1;
  for (const hand of result.hands || []) {
    const kp = hand.keypoints || [];
    ctx.strokeStyle = '#40c4ff';
    ctx.lineWidth = r * 0.5;
    for (const [a, b] of HAND_EDGES) {
      const p = kp[a], q = kp[b];
      if (!p || !q) continue;
      ctx.beginPath(); ctx.moveTo(p.x, p.y); ctx.lineTo(q.x, q.y); ctx.stroke();
    }
    ctx.fillStyle = '#40c4ff';
    for (const k of kp) {
      ctx.beginPath(); ctx.arc(k.x, k.y, r * 0.6, 0, 2 * Math.PI); ctx.fill();
      hands += 1;
    }
  }
  return { body, hands };
}
