// Our bags as the Foxglove and Lichtblick apps open them: @mcap/core's McapIndexedReader (CRCs
// checked) with @mcap/support's decompression handlers (zstd, lz4), every message decoded with
// @foxglove/rosmsg2-serialization from the file's own ros2msg schema, as the apps do.
//
//   node bags.mjs BAG_DIR...
//
// Prints {bags: [{path, files: [...]}]} as JSON; per file: messages and decoded counts, per
// topic counts and the Statistics record's, the rosbag2 metadata records, the size, and
// problems (a log time or a header stamp that goes back on a topic; a message that does not
// decode).  The pytest module compares with metadata.yaml.
import { promises as fs } from "node:fs";
import path from "node:path";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { loadDecompressHandlers } from "@mcap/support";
import { parse } from "@foxglove/rosmsg";
import rosmsg2 from "@foxglove/rosmsg2-serialization";

const { MessageReader } = rosmsg2;
const decompressHandlers = await loadDecompressHandlers();
const textDecoder = new TextDecoder();

async function readable(file) {
  const handle = await fs.open(file, "r");
  const { size } = await handle.stat();
  return {
    handle,
    size: async () => BigInt(size),
    read: async (offset, length) => {
      const buf = Buffer.alloc(Number(length));
      await handle.read(buf, 0, Number(length), Number(offset));
      return new Uint8Array(buf.buffer, buf.byteOffset, buf.byteLength);
    },
  };
}

const stampNs = (h) => BigInt(h.stamp.sec) * 1000000000n + BigInt(h.stamp.nanosec);

// the stamp a message carries, and the key its order is kept by: a topic, or for diagnostics
// a topic and the reporting node (each DiagnosticArray is one node's report)
function stampOf(topic, msg) {
  if (msg.header?.stamp) {
    const who = msg.status?.[0]?.name;
    return [who ? `${topic} ${who}` : topic, stampNs(msg.header)];
  }
  if (msg.clock) return [topic, BigInt(msg.clock.sec) * 1000000000n + BigInt(msg.clock.nanosec)];
  return [null, null];
}

async function openFile(file) {
  const r = await readable(file);
  const out = { file: path.basename(file), size: Number(await r.size()), messages: 0,
                decoded: 0, counts: {}, statistics: {}, problems: [], metadata: [],
                stamps_back: {}, topics_back: {} };
  try {
    const reader = await McapIndexedReader.Initialize({ readable: r, decompressHandlers });
    const readers = new Map();
    for (const [id, ch] of reader.channelsById) {
      const schema = reader.schemasById.get(ch.schemaId);
      if (schema.encoding !== "ros2msg" || ch.messageEncoding !== "cdr") {
        out.problems.push(`${ch.topic}: ${ch.messageEncoding}/${schema.encoding}`);
        continue;
      }
      readers.set(id, new MessageReader(parse(textDecoder.decode(schema.data), { ros2: true })));
    }
    for (const [id, n] of reader.statistics?.channelMessageCounts ?? []) {
      out.statistics[reader.channelsById.get(id).topic] = Number(n);
    }
    for await (const m of reader.readMetadata({ name: "rosbag2" })) {
      out.metadata.push(Object.fromEntries([...m.metadata].map(([k, v]) => [k, k ===
        "serialized_metadata" ? (v.match(/^\s*message_count: *(\d+)/m)?.[1] ?? "?") : v])));
    }
    const lastLog = new Map();
    const lastStamp = new Map();
    for await (const m of reader.readMessages({ validateCrcs: true })) {
      const topic = reader.channelsById.get(m.channelId).topic;
      out.messages++;
      out.counts[topic] = (out.counts[topic] ?? 0) + 1;
      if (lastLog.has(topic) && m.logTime < lastLog.get(topic)) {
        out.topics_back[topic] = (out.topics_back[topic] ?? 0) + 1;
      }
      lastLog.set(topic, m.logTime);
      let msg;
      try {
        msg = readers.get(m.channelId).readMessage(m.data);
        out.decoded++;
      } catch (e) {
        if (out.problems.length < 20) out.problems.push(`${topic}: ${e.message}`);
        continue;
      }
      const [key, stamp] = stampOf(topic, msg);
      if (key === null) continue;
      if (lastStamp.has(key) && stamp < lastStamp.get(key)) {
        const back = Number(lastStamp.get(key) - stamp) / 1e6;
        const entry = (out.stamps_back[key] ??= { count: 0, max_ms: 0 });
        entry.count++;
        entry.max_ms = Math.max(entry.max_ms, back);
      } else {
        lastStamp.set(key, stamp);
      }
    }
  } catch (e) {
    out.problems.push(`indexed reader: ${e.message}`);
    // what a streaming reader still gets out of it
    const data = await fs.readFile(file);
    const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
    stream.append(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
    let n = 0;
    for (let rec; (rec = stream.nextRecord()); ) if (rec.type === "Message") n++;
    out.stream_messages = n;
  } finally {
    await r.handle.close();
  }
  return out;
}

const bags = [];
for (const dir of process.argv.slice(2)) {
  const names = (await fs.readdir(dir)).filter((n) => n.endsWith(".mcap"));
  const index = (n) => Number(n.match(/_(\d+)\.mcap$/)?.[1] ?? -1);
  names.sort((a, b) => index(a) - index(b) || a.localeCompare(b));
  const files = [];
  for (const n of names) files.push(await openFile(path.join(dir, n)));
  bags.push({ path: dir, files });
}
process.stdout.write(JSON.stringify({ bags }, null, 1) + "\n");
