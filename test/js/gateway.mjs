// The gateway as the Foxglove and Lichtblick apps meet it: @foxglove/ws-protocol's
// FoxgloveClient (offers foxglove.websocket.v1), raw `ws` clients offering foxglove.sdk.v1 and
// no subprotocol, CDR channels decoded with @foxglove/rosmsg2-serialization from the channel's
// own ros2msg schema (as the apps' parseChannel does), a parameter set, service calls, the
// URDF asset, the clock, the connection graph, client publishing in CDR and JSON, and refused
// client messages answered with a status.
//
//   node gateway.mjs ws://127.0.0.1:PORT BAG_DIR
//
// Prints one JSON report on stdout (the pytest module asserts on it); exits 1 on a failed
// check, naming it on stderr.
import wsProtocol from "@foxglove/ws-protocol";
import { parse } from "@foxglove/rosmsg";
import rosmsg2 from "@foxglove/rosmsg2-serialization";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;
const { MessageReader, MessageWriter } = rosmsg2;

const [url, bagDir] = process.argv.slice(2);
const report = { handshakes: {}, channels: {}, decoded: {}, checks: [] };
const failures = [];

function check(ok, what, detail) {
  report.checks.push({ ok: !!ok, what, detail: detail ?? null });
  if (!ok) failures.push(`${what}${detail === undefined ? "" : `: ${JSON.stringify(detail)}`}`);
  return ok;
}

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

function until(pred, ms, what) {
  return new Promise((resolve, reject) => {
    const end = Date.now() + ms;
    const tick = () => {
      const v = pred();
      if (v) return resolve(v);
      if (Date.now() > end) return reject(new Error(`timed out: ${what}`));
      setTimeout(tick, 20);
    };
    tick();
  });
}

async function main() {
  // -- 1. handshakes: every client connects, closes cleanly ------------------------------------
  async function rawHandshake(protocols, label) {
    const ws = protocols ? new WebSocket(url, protocols) : new WebSocket(url);
    const info = await new Promise((resolve, reject) => {
      ws.on("message", (data, isBinary) => {
        if (!isBinary) resolve(JSON.parse(data.toString()));
      });
      ws.on("error", reject);
      ws.on("unexpected-response", (_req, res) => reject(new Error(`HTTP ${res.statusCode}`)));
    });
    const closed = new Promise((resolve) => ws.on("close", (code) => resolve(code)));
    ws.close(1000, "done");
    const code = await closed;
    report.handshakes[label] = { protocol: ws.protocol, op: info.op, close: code,
                                 capabilities: info.capabilities };
    check(info.op === "serverInfo", `${label}: serverInfo first`, info.op);
    check(code === 1000, `${label}: close handshake answered`, code);
    return info;
  }

  await rawHandshake(["foxglove.sdk.v1"], "sdk.v1");
  await rawHandshake(null, "none");
  await rawHandshake(["foxglove.websocket.v1", "foxglove.sdk.v1"], "both");
  check(report.handshakes.both.protocol === "foxglove.sdk.v1", "the newest offered is chosen",
        report.handshakes.both.protocol);
  check(report.handshakes.none.protocol === "", "none offered: none chosen",
        report.handshakes.none.protocol);

  // -- 2. FoxgloveClient (foxglove.websocket.v1) ----------------------------------------------
  const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
  const client = new FoxgloveClient({ ws });
  const state = globalThis.STATE = {
    serverInfo: null, channels: new Map(), services: new Map(), statuses: [], times: [],
    params: [], graph: null, assets: new Map(), calls: new Map(), failures: new Map(),
    subs: new Map(), messages: new Map(), closeEvent: null,
  };
  client.on("serverInfo", (i) => { state.serverInfo = i; });
  client.on("advertise", (chs) => chs.forEach((c) => state.channels.set(c.id, c)));
  client.on("advertiseServices", (ss) => ss.forEach((s) => state.services.set(s.name, s)));
  client.on("status", (s) => state.statuses.push(s));
  client.on("time", (t) => state.times.push({ t: t.timestamp, at: Date.now() }));
  client.on("parameterValues", (p) => state.params.push(p));
  client.on("connectionGraphUpdate", (g) => {  // updates are differences: keep the union
    state.graph ??= { publishedTopics: new Map(), advertisedServices: new Map() };
    for (const t of g.publishedTopics) state.graph.publishedTopics.set(t.name, t);
    for (const s of g.advertisedServices) state.graph.advertisedServices.set(s.name, s);
    for (const n of g.removedTopics) state.graph.publishedTopics.delete(n);
  });
  client.on("fetchAssetResponse", (a) => state.assets.set(a.requestId, a));
  client.on("serviceCallResponse", (r) => state.calls.set(r.callId, r));
  client.on("serviceCallFailure", (r) => state.failures.set(r.callId, r));
  client.on("close", (e) => { state.closeEvent = e; });
  client.on("message", ({ subscriptionId, timestamp, data }) => {
    const sub = state.subs.get(subscriptionId);
    if (!sub) return;
    const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
    let list = state.messages.get(sub.topic);
    if (!list) state.messages.set(sub.topic, (list = []));
    list.push({ timestamp, msg: sub.decode(bytes) });
  });

  await until(() => state.serverInfo && state.channels.size > 0, 15000, "serverInfo, channels");
  report.handshakes.websocket_v1 = { protocol: ws.protocol,
                                     capabilities: state.serverInfo.capabilities,
                                     supportedEncodings: state.serverInfo.supportedEncodings };
  check(ws.protocol === "foxglove.websocket.v1", "FoxgloveClient gets foxglove.websocket.v1",
        ws.protocol);
  for (const cap of ["clientPublish", "parameters", "parametersSubscribe", "services", "time",
                     "connectionGraph", "assets"]) {
    check(state.serverInfo.capabilities.includes(cap), `capability ${cap}`,
          state.serverInfo.capabilities);
  }

  // every channel: CDR ones parse with the app's own library
  const byTopic = new Map([...state.channels.values()].map((c) => [c.topic, c]));
  const STREAMS = ["/joint_states", "/disturbance_estimate", "/disturbance_true",
                   "/bucket_wrench_estimate", "/bucket_wrench_true", "/haptic/force_feedback"];
  for (const c of state.channels.values()) {
    report.channels[c.topic] = { encoding: c.encoding, schemaName: c.schemaName,
                                 schemaEncoding: c.schemaEncoding };
  }
  for (const topic of STREAMS) {
    const c = byTopic.get(topic);
    if (!check(c, `channel ${topic} advertised`)) continue;
    check(c.encoding === "cdr" && c.schemaEncoding === "ros2msg", `${topic} is cdr/ros2msg`,
          [c.encoding, c.schemaEncoding]);
    check(byTopic.get(`/json${topic}`)?.encoding === "json", `JSON twin /json${topic}`);
  }
  const topics = [...byTopic.keys()];
  check(new Set(topics).size === topics.length, "one channel per topic", topics);
  check(topics.every((t) => t.startsWith("/")), "fully qualified names", topics);

  function subscribeCdr(topic) {
    const c = byTopic.get(topic);
    const reader = new MessageReader(parse(c.schema, { ros2: true }));
    const id = client.subscribe(c.id);
    state.subs.set(id, { topic, decode: (b) => reader.readMessage(b) });
    return id;
  }
  function subscribeJson(topic) {
    const c = byTopic.get(topic);
    const id = client.subscribe(c.id);
    const dec = new TextDecoder();
    state.subs.set(id, { topic, decode: (b) => JSON.parse(dec.decode(b)) });
    return id;
  }
  for (const topic of STREAMS) if (byTopic.has(topic)) subscribeCdr(topic);
  subscribeJson("/json/joint_states");
  subscribeJson("/frontend/status");

  await until(() => STREAMS.every((t) => (state.messages.get(t) ?? []).length >= 20), 30000,
              "20 messages on each CDR channel");
  const stampNs = (h) => BigInt(h.stamp.sec) * 1000000000n + BigInt(h.stamp.nanosec);
  for (const topic of STREAMS) {
    const list = state.messages.get(topic);
    const first = list[0].msg;
    report.decoded[topic] = { count: list.length, first: JSON.parse(JSON.stringify(first,
      (k, v) => (typeof v === "bigint" ? v.toString() : ArrayBuffer.isView(v) ? [...v] : v))) };
    const stamps = list.map((m) => stampNs(m.msg.header));
    check(list.every((m, i) => m.timestamp === stamps[i]), `${topic}: log time = header.stamp`);
    check(stamps.every((s, i) => i === 0 || s >= stamps[i - 1]), `${topic}: stamps monotonic`);
    if (first.name !== undefined) {
      check(first.name.length >= 3 && first.effort.length === first.name.length,
            `${topic}: a name and an effort per joint`, first.name);
    } else {
      check(Number.isFinite(first.wrench.force.x), `${topic}: a finite wrench`);
    }
  }

  // the clock: time messages, sim time, monotonic, the stream's time base
  await until(() => state.times.length >= 10, 10000, "10 time messages");
  const ts = state.times.map((x) => x.t);
  check(ts.every((t, i) => i === 0 || t >= ts[i - 1]), "time monotonic");
  const lastStamp = stampNs(state.messages.get("/joint_states").at(-1).msg.header);
  const lastTime = ts.at(-1);
  const gapS = Number(lastTime > lastStamp ? lastTime - lastStamp : lastStamp - lastTime) / 1e9;
  report.clock = { times: ts.length, last_time: lastTime.toString(),
                   last_joint_state: lastStamp.toString(), gap_s: gapS };
  check(gapS < 2.0, "time is the streams' sim time", gapS);
  // a status sent after the gateway read the clock (one sent before it is stamped with the
  // wall clock, as the gateway has no sim time yet: seen when the first status came first)
  const seenStatuses = (state.messages.get("/frontend/status") ?? []).length;
  const status = await until(() => state.messages.get("/frontend/status")?.[seenStatuses],
                             5000, "a frontend/status after the clock");
  check(Math.abs(Number(status.timestamp - lastTime)) / 1e9 < 3.0,
        "status channels are stamped in sim time too",
        [status.timestamp.toString(), lastTime.toString()]);

  // the teleop state: current (sim time), each message once
  subscribeJson("/teleop/status");
  const teleop = await until(() => state.messages.get("/teleop/status")?.[0], 5000,
                             "a /teleop/status").catch(() => null);
  if (check(teleop, "/teleop/status arrives within a second or so of subscribing")) {
    const ageS = Number(lastTime - teleop.timestamp) / 1e9;
    report.teleop_status = { mode: teleop.msg.mode, age_s: ageS };
    check(Math.abs(ageS) < 3.0, "/teleop/status is a current state, in sim time", ageS);
    await sleep(1500);
    const seen = state.messages.get("/teleop/status")
      .map((m) => `${m.timestamp} ${JSON.stringify(m.msg)}`);
    check(new Set(seen).size === seen.length, "no /teleop/status twice", seen);
  }

  // a client that vanishes without a close frame (a closed tab) while data flows
  // must not disturb the gateway or its other clients
  const rude = new WebSocket(url, ["foxglove.sdk.v1"]);
  let rudeData = 0;
  const subscribed = await new Promise((resolve) => {
    const timer = setTimeout(() => resolve(false), 10000);
    rude.on("error", () => { clearTimeout(timer); resolve(false); });
    rude.on("message", (d, bin) => {
      if (bin) { rudeData++; return; }
      const msg = JSON.parse(d.toString());
      const c = msg.op === "advertise" && msg.channels.find((ch) => ch.topic === "/joint_states");
      if (c) {
        rude.send(JSON.stringify({ op: "subscribe",
                                   subscriptions: [{ id: 1, channelId: c.id }] }));
        setTimeout(() => { clearTimeout(timer); resolve(true); }, 500);
      }
    });
  });
  check(subscribed && rudeData > 0, "a second client streams /joint_states", rudeData);
  rude.terminate();  // the TCP connection drops: no close frame
  const n0 = state.messages.get("/joint_states").length;
  await until(() => state.messages.get("/joint_states").length >= n0 + 20, 10000,
              "joint states after").catch(() => null);
  const after = state.messages.get("/joint_states").length - n0;
  report.rude_client = { data_before: rudeData, joint_states_after: after };
  check(after >= 20, "after a client vanished the others still stream", after);

  // -- 3. parameters -----------------------------------------------------------------------
  client.getParameters([], "all");
  const all = await until(() => state.params.find((p) => p.id === "all"), 15000, "all parameters");
  const names = all.parameters.map((p) => p.name);
  report.parameters = { count: names.length, sample: names.slice(0, 12) };
  for (const n of ["/trajectory_node.trajectory_mode", "/observer_node.k0",
                   "/controller_node.use_dob"]) {
    check(names.includes(n), `parameter ${n}`);
  }
  client.subscribeParameterUpdates(["/observer_node.k0"]);
  await sleep(300);
  client.setParameters([{ name: "/observer_node.k0", value: [120.0], type: "float64_array" }],
                       "set-k0");
  const setK0 = await until(() => state.params.find((p) => p.id === "set-k0"), 10000, "set k0");
  const k0 = setK0.parameters.find((p) => p.name === "/observer_node.k0");
  report.parameters.set_k0 = k0;
  check(k0 && Array.isArray(k0.value) && k0.value.every((v) => v === 120.0),
        "k0 set through the node", k0);
  await until(() => state.params.some((p) => p.id === undefined &&
    p.parameters.some((q) => q.name === "/observer_node.k0")), 5000, "k0 pushed to subscribers")
    .then(() => check(true, "parametersSubscribe pushes the change"))
    .catch((e) => check(false, "parametersSubscribe pushes the change", String(e)));
  const before = state.statuses.length;
  client.setParameters([{ name: "/observer_node.k0", value: [-5.0], type: "float64_array" }],
                       "bad-k0");
  const badK0 = await until(() => state.params.find((p) => p.id === "bad-k0"), 10000, "bad k0");
  const kept = badK0.parameters.find((p) => p.name === "/observer_node.k0");
  check(kept && kept.value.every((v) => v === 120.0), "a bad k0 is refused by the node", kept);
  const why = await until(() => state.statuses.slice(before).find((s) => /k0/.test(s.message)),
                          5000, "a status naming k0").catch(() => null);
  report.parameters.refusal = why?.message ?? null;
  check(why, "the node's reason comes back as a status");

  // -- 4. services -------------------------------------------------------------------------
  await until(() => state.services.size >= 3, 10000, "services advertised");
  report.services = [...state.services.keys()];
  let callId = 1;
  async function callService(name, request) {
    const s = state.services.get(name);
    const id = callId++;
    client.sendServiceCallRequest({ serviceId: s.id, callId: id, encoding: "json",
                                    data: new TextEncoder().encode(JSON.stringify(request)) });
    const r = await until(() => state.calls.get(id) ?? state.failures.get(id), 20000, name);
    if (r.message !== undefined && r.data === undefined) return { failure: r.message };
    return JSON.parse(new TextDecoder().decode(r.data));
  }
  const mode = async () => {
    const id = `mode-${callId}`;
    client.getParameters(["/trajectory_node.trajectory_mode"], id);
    const r = await until(() => state.params.find((p) => p.id === id), 10000, "mode");
    return r.parameters[0]?.value;
  };
  const stop = await callService("/backhoe_dob/stop_cycle", {});
  check(stop.success === true, "stop_cycle", stop);
  check((await mode()) === "teleop", "stop_cycle switched to teleop");
  const start = await callService("/backhoe_dob/start_cycle", {});
  check(start.success === true, "start_cycle", start);
  check((await mode()) === "cycle", "start_cycle switched to cycle");
  const re = await callService("/backhoe_dob/reindex_bag", { path: bagDir });
  report.reindex = re;
  check(re.success === true && /metadata\.yaml/.test(re.message), "reindex_bag", re);
  const reBad = await callService("/backhoe_dob/reindex_bag", { path: "/nonexistent" });
  check(reBad.success === false || reBad.failure, "reindex_bag of no bag fails with a reason",
        reBad);

  // the reference, sent again every second: a late subscriber still has the plan
  if (check(byTopic.get("/reference_trajectory")?.encoding === "cdr", "/reference_trajectory")) {
    subscribeCdr("/reference_trajectory");
    const ref = await until(() => state.messages.get("/reference_trajectory")?.[0], 5000,
                            "a reference").catch(() => null);
    report.reference = { points: ref?.msg.points.length ?? 0,
                         joints: ref?.msg.joint_names ?? [] };
    check(ref && ref.msg.points.length > 10, "a late subscriber gets the cycle", report.reference);
  }

  // -- 5. the model: /tf from joint_states, the URDF asset, the connection graph -----------
  const tf = byTopic.get("/tf");
  check(tf?.schemaName === "foxglove.FrameTransforms", "/tf carries the model's frames",
        tf && [tf.encoding, tf.schemaName]);
  if (tf) {
    const id = client.subscribe(tf.id);
    state.subs.set(id, { topic: "/tf", decode: (b) => b.byteLength });
    await until(() => (state.messages.get("/tf") ?? []).length >= 5, 10000, "5 /tf messages")
      .catch(() => null);
    const got = state.messages.get("/tf") ?? [];
    report.tf = { count: got.length, bytes: got[0]?.msg ?? 0 };
    check(got.length >= 5 && got[0].msg > 100, "/tf streams", report.tf);
    client.unsubscribe(id);
  }

  client.fetchAsset("package://backhoe_dob/config/backhoe.urdf", 1);
  client.fetchAsset("package://backhoe_dob/../../etc/passwd", 2);
  await until(() => state.assets.has(1) && state.assets.has(2), 10000, "assets");
  const urdf = state.assets.get(1);
  const text = urdf.status === 0 ? new TextDecoder().decode(urdf.data) : "";
  report.asset = { status: urdf.status, bytes: text.length, outside: state.assets.get(2).status };
  check(urdf.status === 0 && text.includes('<robot name="backhoe"') && text.includes("<visual"),
        "the URDF asset, with visuals", report.asset);
  check(state.assets.get(2).status !== 0, "no asset outside the package");
  client.subscribeConnectionGraph();
  await until(() => state.graph?.publishedTopics.has("/joint_states"), 10000, "connection graph")
    .catch(() => null);
  const published = [...(state.graph?.publishedTopics.keys() ?? [])];
  report.graph = { published: published.length,
                   services: state.graph?.advertisedServices.size ?? 0,
                   joint_states: state.graph?.publishedTopics.get("/joint_states") ?? null };
  check(published.includes("/joint_states"), "graph: /joint_states is published", published);
  client.unsubscribeConnectionGraph();

  // -- 6. client publish, CDR and JSON; refused ones get a status ---------------------------
  const accepted = () => state.messages.get("/frontend/status").at(-1).msg.commands_accepted;
  const rejected = () => state.messages.get("/frontend/status").at(-1).msg.commands_rejected;
  await callService("/backhoe_dob/stop_cycle", {});
  const twistDef = parse("geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n" +
    "================================================================================\n" +
    "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n", { ros2: true });
  const writer = new MessageWriter(twistDef);
  const acc0 = accepted();
  const cdrChannel = client.advertise({ topic: "/teleop/bucket_twist", encoding: "cdr",
                                        schemaName: "geometry_msgs/msg/Twist" });
  const jsonChannel = client.advertise({ topic: "/teleop/bucket_twist", encoding: "json",
                                         schemaName: "geometry_msgs/msg/TwistStamped" });
  for (let i = 0; i < 5; i++) {
    client.sendMessage(cdrChannel, writer.writeMessage(
      { linear: { x: 0.05, y: 0, z: 0 }, angular: { x: 0, y: 0, z: 0 } }));
    await sleep(40);
    client.sendMessage(jsonChannel, new TextEncoder().encode(JSON.stringify(
      { header: { stamp: { sec: 0, nanosec: 0 }, frame_id: "base_link" },
        twist: { linear: { x: 0.05 }, angular: { y: 0 } } })));
    await sleep(40);
  }
  await until(() => accepted() >= acc0 + 8, 5000, "commands accepted").catch(() => null);
  report.publish = { accepted: accepted() - acc0 };
  check(accepted() - acc0 >= 8, "CDR Twist and JSON TwistStamped accepted", accepted() - acc0);

  const refusals = [
    ["a channel on an unknown topic", () => client.advertise({ topic: "/cmd_vel", encoding: "json",
                                                               schemaName: "x" })],
    ["a cdr channel of another type", () => client.advertise({
      topic: "/teleop/bucket_twist", encoding: "cdr", schemaName: "std_msgs/msg/String" })],
    ["a message on an unknown channel id", () => client.sendMessage(4242, new Uint8Array([1]))],
    ["a bad JSON command", () => client.sendMessage(jsonChannel,
      new TextEncoder().encode('{"turbo": true}'))],
    ["a bad CDR command", () => client.sendMessage(cdrChannel, new Uint8Array([0, 1, 0, 0, 1]))],
  ];
  report.refusals = {};
  for (const [what, act] of refusals) {
    const n = state.statuses.length;
    const r0 = rejected();
    act();
    const st = await until(() => state.statuses.slice(n).find((s) => s.level >= 1), 5000, what)
      .catch(() => null);
    await until(() => rejected() > r0, 3000, "counted").catch(() => null);
    report.refusals[what] = { status: st?.message ?? null, counted: rejected() - r0 };
    check(st, `${what}: a status`, report.refusals[what]);
    check(rejected() > r0, `${what}: counted in commands_rejected`, report.refusals[what]);
  }
  client.unadvertise(cdrChannel);
  client.unadvertise(jsonChannel);
  await callService("/backhoe_dob/start_cycle", {});

  // -- 7. close ----------------------------------------------------------------------------
  client.close();
  await until(() => state.closeEvent, 5000, "close event");
  report.handshakes.websocket_v1.close = state.closeEvent.code;
  check(state.closeEvent.wasClean && [1000, 1005].includes(state.closeEvent.code),
        "FoxgloveClient: close handshake answered", state.closeEvent.code);

}

try {
  await main();
} catch (e) {
  failures.push(`stopped: ${e.message}`);
  report.counts = Object.fromEntries([...(globalThis.STATE?.messages ?? new Map())]
    .map(([t, l]) => [t, l.length]));
}
report.failures = failures;
process.stdout.write(JSON.stringify(report, (k, v) => (typeof v === "bigint" ? v.toString() : v),
                                    2) + "\n");
if (failures.length) {
  process.stderr.write(failures.map((f) => `FAILED ${f}`).join("\n") + "\n");
  process.exit(1);
}
process.exit(0);
