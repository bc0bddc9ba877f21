// backhoe_dob live page: a Foxglove WebSocket client (JSON channels), no build step.
//
// Protocol (README "Frontend protocol"): subprotocol foxglove.sdk.v1; the server advertises
// each ROS topic twice, as CDR (/joint_states) and as its JSON twin (/json/joint_states), and
// its own status channels as JSON (/teleop/status); we subscribe to the JSON ones by channel
// id and get binary frames
//   [u8 0x01][u32 subscription id][u64 log time ns][JSON payload]   (little endian)
// and publish teleop commands on a client channel we advertise:
//   [u8 0x01][u32 client channel id][JSON payload]
// Everything shown is kept in window.backhoe, so tests can read it.
'use strict';

const TOPICS = ['joint_states', 'disturbance_estimate', 'disturbance_true',
                'bucket_wrench_estimate', 'bucket_wrench_true', 'haptic/force_feedback',
                'teleop/status', 'haptic/status', 'payload_estimate', 'payload_estimate_std',
                'payload_true'];
const COMMAND_PERIOD_MS = 33;     // teleop commands while any input is held (deadman 150 ms)
const PLOT_SECONDS = 10;
const FORCE_FULL_SCALE = 150;     // N: full rumble, arrow of ARROW_M metres
const ARROW_M = 0.6;
const GAMEPAD_DEADZONE = 0.15;

const state = window.backhoe = {
  config: null, connected: false, t: null, q: null, names: null,
  tauHat: null, tauTrue: null, fHat: null, fTrue: null, fHaptic: null,
  tip: null, msgCount: 0, counts: {}, cmd: [0, 0, 0, 0], commandsSent: 0, input: 'keyboard',
  rumble: 0, rumbleCalls: 0, history: [], peak: 50,
  teleop: null, limits: [],    // the trajectory node's teleop state: what holds it back
  haptic: null,                // the haptic bridge's passivity state (haptic/status)
  // dig-swing-dump: the weighed payload (kg) and its 1-sigma, the true one, the swing angle
  payload: {est: null, std: null, true: null}, swing: null,
};

const DEFAULT_CONFIG = {
  ws_port: 8765, joint_names: ['boom', 'stick', 'bucket'],
  planar_joints: ['boom', 'stick', 'bucket'], pivot: [0.15, 0.80],
  lengths: [1.42, 0.699, 0.55], lower: [-1.2, -2.8, -2.6], upper: [1.0, -0.2, 0.6],
  effort_limit: [3000, 1500, 800], ground_x: [-1, 6], ground_z: [0, 0],
  max_tip_speed: 0.3, max_curl_rate: 0.8, max_swing_rate: 0, teleop_topic: 'teleop/bucket_twist',
};

// -- kinematics -------------------------------------------------------------------------
// link absolute angle = cumulative sum of the joint angles, counted from +x towards +z
function chain(q) {
  const c = state.config;
  let x = c.pivot[0], z = c.pivot[1], phi = 0;
  const pts = [[x, z]];
  for (let k = 0; k < 3; k++) {
    phi += q[k];
    x += c.lengths[k] * Math.cos(phi);
    z += c.lengths[k] * Math.sin(phi);
    pts.push([x, z]);
  }
  return {pts, phi};
}

function planarQ(msg) {
  const idx = state.config.planar_joints.map((n) => msg.name.indexOf(n));
  if (idx.some((i) => i < 0) || !msg.position || msg.position.length !== msg.name.length) {
    return null;
  }
  return idx.map((i) => msg.position[i]);
}

function efforts(msg) {
  const names = state.config.joint_names;
  const idx = names.map((n) => msg.name.indexOf(n));
  if (idx.some((i) => i < 0) || msg.effort.length !== msg.name.length) return null;
  return idx.map((i) => msg.effort[i]);
}

const stampSec = (h) => h.stamp.sec + h.stamp.nsec * 1e-9;

// -- protocol ---------------------------------------------------------------------------
let ws = null;
const subs = new Map();          // subscription id -> topic
let cmdChannel = null;
const encoder = new TextEncoder();
const decoder = new TextDecoder();

function wsUrl() {
  const p = new URLSearchParams(location.search);
  if (p.get('ws')) return p.get('ws');
  return `ws://${location.hostname || '127.0.0.1'}:${state.config.ws_port}`;
}

function connect() {
  ws = new WebSocket(wsUrl(), ['foxglove.sdk.v1', 'foxglove.websocket.v1']);
  ws.binaryType = 'arraybuffer';
  ws.onopen = () => {
    state.connected = true;
    subs.clear();
    cmdChannel = 1;
    ws.send(JSON.stringify({op: 'advertise', channels: [{
      id: cmdChannel, topic: state.config.teleop_topic, encoding: 'json',
      schemaName: 'geometry_msgs/msg/TwistStamped'}]}));
    setConn(true);
  };
  ws.onclose = () => {
    state.connected = false;
    cmdChannel = null;
    setConn(false);
    setTimeout(connect, 1000);
  };
  ws.onerror = () => {};
  ws.onmessage = (ev) => {
    if (typeof ev.data === 'string') return onControl(JSON.parse(ev.data));
    const view = new DataView(ev.data);
    if (view.getUint8(0) !== 1) return;
    const topic = subs.get(view.getUint32(1, true));
    if (!topic) return;
    onMessage(topic, JSON.parse(decoder.decode(new Uint8Array(ev.data, 13))));
  };
}

// The page's name of an advertised JSON channel (/json/joint_states or /teleop/status ->
// joint_states, teleop/status), or null for a channel the page does not read.
function pageTopic(ch) {
  if (ch.encoding !== 'json') return null;
  const prefix = (state.config.json_prefix || '/json') + '/';
  const name = ch.topic.startsWith(prefix) ? ch.topic.slice(prefix.length - 1) : ch.topic;
  const bare = name.replace(/^\//, '');
  return TOPICS.includes(bare) ? bare : null;
}

function onControl(msg) {
  if (msg.op === 'advertise') {
    const wanted = [];
    for (const ch of msg.channels) {
      const topic = pageTopic(ch);
      if (topic) {
        const id = subs.size + 1 + wanted.length;
        wanted.push({id, channelId: ch.id, topic});
      }
    }
    for (const w of wanted) subs.set(w.id, w.topic);
    if (wanted.length) {
      ws.send(JSON.stringify({op: 'subscribe',
        subscriptions: wanted.map(({id, channelId}) => ({id, channelId}))}));
    }
  } else if (msg.op === 'status' && msg.level >= 2) {
    console.warn('gateway:', msg.message);
  }
}

function onMessage(topic, msg) {
  state.msgCount++;
  state.counts[topic] = (state.counts[topic] || 0) + 1;
  if (topic === 'haptic/status') {
    state.haptic = msg;
  } else if (topic === 'teleop/status') {
    state.teleop = msg;
    state.limits = Array.isArray(msg.limits) ? msg.limits.map(String) : [];
  } else if (topic === 'joint_states') {
    const q = planarQ(msg);
    if (!q) return;
    state.q = q;
    state.names = msg.name;
    state.t = stampSec(msg.header);
    const {pts, phi} = chain(q);
    state.tip = [pts[3][0], pts[3][1], phi];
    const s = msg.name.indexOf('swing');
    state.swing = s >= 0 ? msg.position[s] : null;
  } else if (topic === 'disturbance_estimate' || topic === 'disturbance_true') {
    const tau = efforts(msg);
    if (!tau) return;
    if (topic === 'disturbance_estimate') state.tauHat = tau; else state.tauTrue = tau;
    if (topic === 'disturbance_estimate') {
      state.history.push([stampSec(msg.header), tau, state.tauTrue]);
      const t0 = stampSec(msg.header) - PLOT_SECONDS;
      while (state.history.length && (state.history[0][0] < t0
             || state.history.length > 4000)) state.history.shift();
    }
  } else if (topic.startsWith('payload_')) {
    const key = {payload_estimate: 'est', payload_estimate_std: 'std', payload_true: 'true'};
    state.payload[key[topic]] = msg.inertia.m;
  } else {
    const f = msg.wrench.force;
    const v = [f.x, f.y, f.z];
    if (topic === 'bucket_wrench_estimate') state.fHat = v;
    else if (topic === 'bucket_wrench_true') state.fTrue = v;
    else state.fHaptic = v;
  }
}

function publishTwist(vx, vz, wy, wz) {
  if (!ws || ws.readyState !== WebSocket.OPEN || cmdChannel === null) return;
  const now = Date.now();
  const msg = {header: {stamp: {sec: Math.floor(now / 1000), nanosec: (now % 1000) * 1e6},
                        frame_id: 'base_link'},
               twist: {linear: {x: vx, y: 0, z: vz}, angular: {x: 0, y: wy, z: wz}}};
  const payload = encoder.encode(JSON.stringify(msg));
  const buf = new Uint8Array(5 + payload.length);
  buf[0] = 1;
  new DataView(buf.buffer).setUint32(1, cmdChannel, true);
  buf.set(payload, 5);
  ws.send(buf);
  state.commandsSent++;
}

// -- input ------------------------------------------------------------------------------
const keys = new Set();
const KEYMAP = {ArrowRight: 'fwd', KeyD: 'fwd', ArrowLeft: 'back', KeyA: 'back',
                ArrowUp: 'up', KeyW: 'up', ArrowDown: 'down', KeyS: 'down',
                KeyQ: 'curlIn', KeyE: 'curlOut', KeyZ: 'swingLeft', KeyC: 'swingRight'};
let shift = false;
window.addEventListener('keydown', (e) => {
  shift = e.shiftKey;
  const k = KEYMAP[e.code];
  if (k) { keys.add(k); e.preventDefault(); }
});
window.addEventListener('keyup', (e) => {
  shift = e.shiftKey;
  const k = KEYMAP[e.code];
  if (k) { keys.delete(k); e.preventDefault(); }
});
window.addEventListener('blur', () => keys.clear());

const dz = (a) => (Math.abs(a) < GAMEPAD_DEADZONE ? 0
  : Math.sign(a) * (Math.abs(a) - GAMEPAD_DEADZONE) / (1 - GAMEPAD_DEADZONE));

function gamepad() {
  const pads = navigator.getGamepads ? navigator.getGamepads() : [];
  for (const p of pads) if (p && p.connected && p.axes.length >= 2) return p;
  return null;
}

function readInput() {
  const c = state.config;
  const slow = shift ? 0.3 : 1.0;
  let vx = ((keys.has('fwd') ? 1 : 0) - (keys.has('back') ? 1 : 0)) * c.max_tip_speed * slow;
  let vz = ((keys.has('up') ? 1 : 0) - (keys.has('down') ? 1 : 0)) * c.max_tip_speed * slow;
  let wy = ((keys.has('curlOut') ? 1 : 0) - (keys.has('curlIn') ? 1 : 0)) * c.max_curl_rate
           * slow;
  // the swing (0 on a chain without one): counterclockwise seen from above is left
  let wz = ((keys.has('swingLeft') ? 1 : 0) - (keys.has('swingRight') ? 1 : 0))
           * c.max_swing_rate * slow;
  state.input = 'keyboard';
  const pad = gamepad();
  if (pad && !(vx || vz || wy || wz)) {
    const ax = pad.axes;
    vx = dz(ax[0]) * c.max_tip_speed;
    vz = -dz(ax[1]) * c.max_tip_speed;
    wy = (ax.length > 2 ? dz(ax[2]) : 0) * c.max_curl_rate;
    wz = (ax.length > 3 ? -dz(ax[3]) : 0) * c.max_swing_rate;
    state.input = `gamepad: ${pad.id.slice(0, 32)}`;
  }
  const speed = Math.hypot(vx, vz);
  if (speed > c.max_tip_speed) { vx *= c.max_tip_speed / speed; vz *= c.max_tip_speed / speed; }
  return [vx, vz, wy, wz];
}

let lastSend = 0;
let wasMoving = false;
function teleopTick() {
  const cmd = readInput();
  const moving = cmd.some((v) => v !== 0);
  const now = performance.now();
  if (moving && now - lastSend >= COMMAND_PERIOD_MS) {
    publishTwist(...cmd);
    lastSend = now;
  } else if (!moving && wasMoving) {
    publishTwist(0, 0, 0, 0);  // released: stop now rather than at the deadman
    lastSend = now;
  }
  wasMoving = moving;
  state.cmd = cmd;
}

let lastRumble = 0;
function rumbleTick() {
  const now = performance.now();
  if (now - lastRumble < 100) return;
  lastRumble = now;
  const f = state.fHat ? Math.hypot(state.fHat[0], state.fHat[2]) : 0;
  const mag = Math.min(1, f / FORCE_FULL_SCALE);
  state.rumble = mag;
  const pad = gamepad();
  const act = pad && pad.vibrationActuator;
  if (act && typeof act.playEffect === 'function' && mag > 0.02) {
    state.rumbleCalls++;
    act.playEffect(act.type || 'dual-rumble', {startDelay: 0, duration: 120,
      strongMagnitude: mag, weakMagnitude: Math.min(1, mag * 0.6)}).catch(() => {});
  }
}

// -- drawing ----------------------------------------------------------------------------
const side = document.getElementById('side');
const sctx = side.getContext('2d');
const plot = document.getElementById('plot');
const pctx = plot.getContext('2d');
const VIEW = {x0: -0.6, x1: 3.0, z0: -0.9, z1: 2.1};

function toPx(x, z) {
  const s = Math.min(side.width / (VIEW.x1 - VIEW.x0), side.height / (VIEW.z1 - VIEW.z0));
  return [(x - VIEW.x0) * s, side.height - (z - VIEW.z0) * s, s];
}

function arrow(ctx, x, z, fx, fz, color, dashed) {
  const k = ARROW_M / FORCE_FULL_SCALE;
  const [ax, ay] = toPx(x, z);
  const [bx, by] = toPx(x + fx * k, z + fz * k);
  const len = Math.hypot(bx - ax, by - ay);
  if (len < 2) return;
  ctx.save();
  ctx.strokeStyle = ctx.fillStyle = color;
  ctx.lineWidth = dashed ? 2 : 4;
  ctx.setLineDash(dashed ? [6, 5] : []);
  ctx.beginPath(); ctx.moveTo(ax, ay); ctx.lineTo(bx, by); ctx.stroke();
  ctx.setLineDash([]);
  const a = Math.atan2(by - ay, bx - ax);
  ctx.beginPath();
  ctx.moveTo(bx, by);
  ctx.lineTo(bx - 14 * Math.cos(a - 0.4), by - 14 * Math.sin(a - 0.4));
  ctx.lineTo(bx - 14 * Math.cos(a + 0.4), by - 14 * Math.sin(a + 0.4));
  ctx.closePath(); ctx.fill();
  ctx.restore();
}

function drawSide() {
  const c = state.config;
  const ctx = sctx;
  ctx.clearRect(0, 0, side.width, side.height);
  // ground
  ctx.fillStyle = '#e9dcc3';
  ctx.strokeStyle = '#b08d57';
  ctx.lineWidth = 2;
  ctx.beginPath();
  c.ground_x.forEach((x, i) => {
    const [px, py] = toPx(x, c.ground_z[i]);
    if (i === 0) ctx.moveTo(px, py); else ctx.lineTo(px, py);
  });
  const [rx] = toPx(c.ground_x[c.ground_x.length - 1], 0);
  const [lx] = toPx(c.ground_x[0], 0);
  ctx.lineTo(rx, side.height); ctx.lineTo(lx, side.height); ctx.closePath();
  ctx.fill();
  ctx.beginPath();
  c.ground_x.forEach((x, i) => {
    const [px, py] = toPx(x, c.ground_z[i]);
    if (i === 0) ctx.moveTo(px, py); else ctx.lineTo(px, py);
  });
  ctx.stroke();
  // machine body
  const [bx, by, s] = toPx(-0.55, 0.05);
  ctx.fillStyle = '#f2c14e';
  ctx.strokeStyle = '#7a5c12';
  ctx.fillRect(bx, by - 0.75 * s, 0.75 * s, 0.75 * s);
  ctx.strokeRect(bx, by - 0.75 * s, 0.75 * s, 0.75 * s);
  if (!state.q) {
    ctx.fillStyle = '#777';
    ctx.font = '16px system-ui';
    ctx.fillText('waiting for joint_states…', 20, 30);
    return;
  }
  const {pts, phi} = chain(state.q);
  const P = pts.map(([x, z]) => toPx(x, z));
  // boom and stick
  ctx.lineCap = 'round';
  ctx.strokeStyle = '#e8a317';
  ctx.lineWidth = 16;
  ctx.beginPath(); ctx.moveTo(...P[0].slice(0, 2)); ctx.lineTo(...P[1].slice(0, 2)); ctx.stroke();
  ctx.lineWidth = 11;
  ctx.beginPath(); ctx.moveTo(...P[1].slice(0, 2)); ctx.lineTo(...P[2].slice(0, 2)); ctx.stroke();
  // bucket: pivot, tip and the back of the shell
  const a4 = c.lengths[2];
  const mid = [pts[2][0] + 0.5 * a4 * Math.cos(phi) + 0.28 * Math.cos(phi + Math.PI / 2),
               pts[2][1] + 0.5 * a4 * Math.sin(phi) + 0.28 * Math.sin(phi + Math.PI / 2)];
  const M = toPx(...mid);
  ctx.fillStyle = '#495057';
  ctx.beginPath();
  ctx.moveTo(...P[2].slice(0, 2)); ctx.quadraticCurveTo(M[0], M[1], P[3][0], P[3][1]);
  ctx.closePath(); ctx.fill();
  ctx.fillStyle = '#222';
  for (const p of P.slice(0, 3)) { ctx.beginPath(); ctx.arc(p[0], p[1], 5, 0, 7); ctx.fill(); }
  // forces at the tip (force of the bucket on the soil)
  const [tx, tz] = pts[3];
  if (state.fTrue) arrow(ctx, tx, tz, state.fTrue[0], state.fTrue[2], '#1c7ed6', true);
  if (state.fHat) arrow(ctx, tx, tz, state.fHat[0], state.fHat[2], '#d9480f', false);
  // command arrow
  const [vx, vz] = state.cmd;
  if (vx || vz) {
    const [ax, ay] = toPx(tx, tz);
    ctx.strokeStyle = '#2b8a3e';
    ctx.lineWidth = 2;
    ctx.beginPath(); ctx.moveTo(ax, ay); ctx.lineTo(ax + vx * 200, ay - vz * 200); ctx.stroke();
  }
}

function drawBars() {
  const box = document.getElementById('bars');
  const names = state.config.joint_names;
  if (!box.children.length) {
    names.forEach((n, j) => {
      box.insertAdjacentHTML('beforeend',
        `<div class="bar"><span>${n}</span><div class="track"><div class="zero"></div>` +
        `<div class="est" id="bar-est-${j}"></div><div class="true" id="bar-true-${j}"></div>` +
        `</div><span class="val"><span id="tau-hat-${n}">–</span> / ` +
        `<span id="tau-true-${n}">–</span></span></div>`);
    });
  }
  const peak = state.peak || 50;  // the plot's range, so bars and plot agree
  const scale = names.map(() => peak);
  const place = (el, v, s) => {
    const w = Math.min(0.5, Math.abs(v) / s / 2) * 100;
    el.style.width = `${w}%`;
    el.style.left = v >= 0 ? '50%' : `${50 - w}%`;
  };
  names.forEach((n, j) => {
    if (state.tauHat) {
      place(document.getElementById(`bar-est-${j}`), state.tauHat[j], scale[j]);
      document.getElementById(`tau-hat-${n}`).textContent = state.tauHat[j].toFixed(1);
    }
    if (state.tauTrue) {
      place(document.getElementById(`bar-true-${j}`), state.tauTrue[j], scale[j]);
      document.getElementById(`tau-true-${n}`).textContent = state.tauTrue[j].toFixed(1);
    }
  });
}

function drawPlot() {
  const ctx = pctx;
  const W = plot.width, H = plot.height;
  ctx.clearRect(0, 0, W, H);
  ctx.strokeStyle = '#dee2e6';
  ctx.beginPath(); ctx.moveTo(40, H / 2); ctx.lineTo(W, H / 2); ctx.stroke();
  const h = state.history;
  if (h.length < 2) return;
  const tEnd = h[h.length - 1][0];
  let peak = 50;
  for (const [, hat, tru] of h) {
    for (const v of hat) peak = Math.max(peak, Math.abs(v));
    if (tru) for (const v of tru) peak = Math.max(peak, Math.abs(v));
  }
  state.peak = peak;
  const X = (t) => 40 + (W - 40) * (1 - (tEnd - t) / PLOT_SECONDS);
  const Y = (v) => H / 2 - v / peak * (H / 2 - 10);
  ctx.fillStyle = '#777';
  ctx.font = '11px system-ui';
  ctx.fillText(`${peak.toFixed(0)}`, 2, 14);
  ctx.fillText(`-${peak.toFixed(0)}`, 2, H - 4);
  for (let k = 0; k <= PLOT_SECONDS; k += 2) {
    const x = X(tEnd - k);
    ctx.fillRect(x, H / 2 - 3, 1, 6);
    ctx.fillText(k ? `-${k} s` : 'now', x - (k ? 12 : 22), H / 2 + 16);
  }
  const colors = ['#d9480f', '#2b8a3e', '#5f3dc4'];
  for (let j = 0; j < 3; j++) {
    for (const which of [1, 2]) {
      ctx.strokeStyle = colors[j];
      ctx.lineWidth = which === 1 ? 2 : 1.2;
      ctx.setLineDash(which === 1 ? [] : [5, 4]);
      ctx.beginPath();
      let started = false;
      const step = Math.max(1, Math.floor(h.length / 1500));
      for (let i = 0; i < h.length; i += step) {
        const v = h[i][which];
        if (!v) { started = false; continue; }
        const x = X(h[i][0]), y = Y(v[j]);
        if (!started) { ctx.moveTo(x, y); started = true; } else ctx.lineTo(x, y);
      }
      ctx.stroke();
    }
  }
  ctx.setLineDash([]);
}

function setText(id, text) {
  const el = document.getElementById(id);
  if (el.textContent !== text) el.textContent = text;
}

function setConn(on) {
  const el = document.getElementById('conn');
  el.className = `conn ${on ? 'on' : 'off'}`;
  el.textContent = on ? 'connected' : 'disconnected';
}

function drawNumbers() {
  if (state.t !== null) setText('t', state.t.toFixed(2));
  if (state.tip) {
    setText('tip-x', state.tip[0].toFixed(3));
    setText('tip-z', state.tip[1].toFixed(3));
    setText('phi', state.tip[2].toFixed(3));
  }
  const mag = (f) => Math.hypot(f[0], f[1], f[2]);
  if (state.fHat) setText('force-hat', mag(state.fHat).toFixed(1));
  if (state.fTrue) setText('force-true', mag(state.fTrue).toFixed(1));
  if (state.fHaptic) setText('force-haptic', mag(state.fHaptic).toFixed(2));
  if (state.haptic) {
    // the passivity port: its mode, the energy it has taken (< 0: it gave out more than it
    // took), the damping it adds now and what it has dissipated
    const h = state.haptic;
    const num = (x, d) => (typeof x === 'number' ? x.toFixed(d) : '–');
    setText('passivity', h.device && h.device !== 'generic'
      ? `${h.passivity} (${h.device}, ${num(h.device_met_pct, 2)} % met)` : h.passivity);
    setText('port-energy', num(h.energy_mj, 3));
    setText('port-damping', num(h.damping, 2));
    setText('port-dissipated', num(h.dissipated_mj, 3));
  }
  setText('cmd-lin', `${state.cmd[0].toFixed(2)}, ${state.cmd[1].toFixed(2)}`);
  setText('cmd-curl', state.cmd[2].toFixed(2));
  setText('cmd-swing', state.cmd[3].toFixed(2));
  setText('input', state.input);
  setText('rumble', `${(100 * state.rumble).toFixed(0)} %`);
  // a limit that holds the command back: say which, or the operator cannot tell why the
  // bucket stopped
  const banner = document.getElementById('limit');
  const held = state.limits.length > 0;
  if (banner.hidden === held) banner.hidden = !held;
  if (held) setText('limit-text', state.limits.join(', '));
  const p = state.payload;
  if (p.est !== null) setText('payload-est', p.est.toFixed(2));
  if (p.std !== null) setText('payload-std', p.std.toFixed(2));
  if (p.true !== null) setText('payload-true', p.true.toFixed(2));
  if (p.est !== null && p.true > 0) {
    setText('payload-err', (100 * (p.est - p.true) / p.true).toFixed(3));
  }
  if (state.swing !== null) setText('swing', state.swing.toFixed(3));
}

function frame() {
  teleopTick();
  rumbleTick();
  drawSide();
  drawBars();
  drawPlot();
  drawNumbers();
  requestAnimationFrame(frame);
}

// teleop and rumble must keep going when the tab is hidden (no animation frames there)
setInterval(() => { if (document.hidden) { teleopTick(); rumbleTick(); } }, COMMAND_PERIOD_MS);

fetch('config.json').then((r) => (r.ok ? r.json() : {})).catch(() => ({})).then((cfg) => {
  state.config = Object.assign({}, DEFAULT_CONFIG, cfg);
  document.getElementById('payload-box').hidden = state.config.cycle !== 'dig-swing-dump';
  connect();
  requestAnimationFrame(frame);
});
