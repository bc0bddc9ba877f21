// The shipped layout (config/foxglove/backhoe_dob.json) against a bag: the topics and services
// its panels name, and its user script (the tracking error) compiled with TypeScript and run
// over the bag's /reference_trajectory and /joint_states, decoded as the apps decode them.
//
//   node layout.mjs LAYOUT.json BAG_DIR
//
// Prints {topics, services, script: {outputs, max_abs_error, first}} as JSON.
import { promises as fs } from "node:fs";
import path from "node:path";
import { McapIndexedReader } from "@mcap/core";
import { loadDecompressHandlers } from "@mcap/support";
import { parse } from "@foxglove/rosmsg";
import rosmsg2 from "@foxglove/rosmsg2-serialization";
import ts from "typescript";

const { MessageReader } = rosmsg2;
const [layoutPath, bagDir] = process.argv.slice(2);
const layout = JSON.parse(await fs.readFile(layoutPath, "utf8"));

// -- what the panels name -----------------------------------------------------------------
const topics = new Set();
const services = new Set();
const topicOf = (p) => p.match(/^(\/[^.{[]*)/)?.[1];
for (const [id, cfg] of Object.entries(layout.configById)) {
  for (const p of cfg.paths ?? []) topics.add(topicOf(p.value));
  if (cfg.topicPath) topics.add(topicOf(cfg.topicPath));
  if (id.startsWith("Teleop!")) topics.add(cfg.topic);
  for (const t of Object.keys(cfg.topics ?? {})) topics.add(t);
  if (cfg.serviceName) services.add(cfg.serviceName);
}

// -- the user script over the bag ---------------------------------------------------------
const [node] = Object.values(layout.userNodes);
const js = ts.transpileModule(node.sourceCode, {
  compilerOptions: { module: ts.ModuleKind.ESNext, target: ts.ScriptTarget.ES2020 },
  reportDiagnostics: true,
});
const diagnostics = (js.diagnostics ?? []).map((d) => ts.flattenDiagnosticMessageText(
  d.messageText, "\n"));
const script = await import(`data:text/javascript,${encodeURIComponent(js.outputText)}`);

const file = (await fs.readdir(bagDir)).filter((n) => n.endsWith(".mcap")).sort()[0];
const handle = await fs.open(path.join(bagDir, file), "r");
const { size } = await handle.stat();
const reader = await McapIndexedReader.Initialize({
  readable: {
    size: async () => BigInt(size),
    read: async (offset, length) => {
      const buf = Buffer.alloc(Number(length));
      await handle.read(buf, 0, Number(length), Number(offset));
      return new Uint8Array(buf.buffer, buf.byteOffset, buf.byteLength);
    },
  },
  decompressHandlers: await loadDecompressHandlers(),
});
const decoders = new Map();
for (const [id, ch] of reader.channelsById) {
  const schema = reader.schemasById.get(ch.schemaId);
  decoders.set(id, new MessageReader(parse(new TextDecoder().decode(schema.data),
                                           { ros2: true })));
}
let outputs = 0;
let maxAbs = 0;
let first = null;
let nonFinite = 0;
for await (const m of reader.readMessages({ topics: script.inputs })) {
  const topic = reader.channelsById.get(m.channelId).topic;
  const out = script.default({ topic, message: decoders.get(m.channelId).readMessage(m.data),
                               receiveTime: m.logTime });
  if (out === undefined) continue;
  outputs++;
  first ??= out;
  for (const e of out.error) {
    if (!Number.isFinite(e)) nonFinite++;
    else maxAbs = Math.max(maxAbs, Math.abs(e));
  }
}
await handle.close();
process.stdout.write(JSON.stringify({
  topics: [...topics].sort(), services: [...services].sort(), bag_topics:
    [...reader.channelsById.values()].map((c) => c.topic).sort(),
  script: { inputs: script.inputs, output: script.output, diagnostics, outputs,
            max_abs_error: maxAbs, non_finite: nonFinite, first },
}, null, 1) + "\n");
