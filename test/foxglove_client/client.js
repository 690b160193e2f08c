#!/usr/bin/env node
// An independent client of the view (test/test_view.py): Foxglove's own WebSocket protocol client
// (@foxglove/ws-protocol) decoding the CDR with the advertised ros2msg schema (@foxglove/rosmsg,
// @foxglove/rosmsg2-serialization). Nothing here comes from OmniGuide.
//
//   node client.js --url ws://127.0.0.1:8765 --topics /odometry/filtered,/sim/ground_truth \
//                  --seconds 30 [--max 500] [--slow-ms 0]
// A protobuf channel named in --topics (the foxglove.* schemas: /tf, /view/readers) is decoded with the
// advertised FileDescriptorSet by protobufjs, as Foxglove's own viewer decodes it; --all counts those
// channels without decoding them.
// prints one JSON object a line: {"event": "advertise", ...}, {"event": "message", "topic", "log_time",
// "schema", "message"}, {"event": "status", ...}, {"event": "close", ...}, then {"event": "done", counts}.
//
//   node client.js --url ... --garbage
// connects twice: sends a non-JSON text frame and an unknown binary opcode, then subscribes to channel ids
// that were never advertised; reports the status messages and closes it saw.
"use strict";
const WebSocket = require("ws");
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const { parse } = require("@foxglove/rosmsg");
const { MessageReader } = require("@foxglove/rosmsg2-serialization");

function args(argv) {
  const out = { topics: [], seconds: 30, max: Infinity, slowMs: 0, garbage: false, retryS: 0, all: false,
                quiet: false };
  for (let i = 2; i < argv.length; i++) {
    const a = argv[i];
    if (a === "--url") out.url = argv[++i];
    else if (a === "--topics") out.topics = argv[++i].split(",").filter(Boolean);
    else if (a === "--seconds") out.seconds = Number(argv[++i]);
    else if (a === "--max") out.max = Number(argv[++i]);
    else if (a === "--slow-ms") out.slowMs = Number(argv[++i]);
    else if (a === "--garbage") out.garbage = true;
    else if (a === "--retry-s") out.retryS = Number(argv[++i]);
    else if (a === "--all") out.all = true;        // every channel (protobuf ones counted, not decoded)
    else if (a === "--quiet") out.quiet = true;    // count messages, print only the summary
    else throw new Error(`unknown argument ${a}`);
  }
  if (!out.url) throw new Error("--url is required");
  return out;
}

function emit(obj) {
  process.stdout.write(JSON.stringify(obj, (key, value) => {
    if (typeof value === "bigint") return Number(value);
    if (ArrayBuffer.isView(value) && !(value instanceof DataView)) return Array.from(value);
    return value;
  }) + "\n");
}

// foxglove-sdk servers (and foxglove_bridge >= 3) speak the protocol under the subprotocol name
// "foxglove.sdk.v1", identical to ws-protocol's "foxglove.websocket.v1" but for the name; since
// ws-protocol 0.7.5 FoxgloveClient leaves the subprotocol to the WebSocket it is given.
const SUBPROTOCOL = "foxglove.sdk.v1";
const MAX_RESUBSCRIBES = 5;
const RESUBSCRIBE_DELAY_MS = 100;

function sleepSync(ms) {
  Atomics.wait(new Int32Array(new SharedArrayBuffer(4)), 0, 0, ms);
}

function connect(url) {
  const ws = new WebSocket(url, [SUBPROTOCOL]);
  ws.binaryType = "arraybuffer";
  return { ws, client: new FoxgloveClient({ ws }) };
}

// --retry-s S: the server may not be up yet (a run starting): try again until it is, for S seconds.
function whenReachable(url, retryS, then) {
  const deadline = Date.now() + retryS * 1000;
  const attempt = () => {
    const probe = new WebSocket(url, [SUBPROTOCOL]);
    probe.on("open", () => { probe.close(); then(); });
    probe.on("error", () => {
      if (Date.now() > deadline) then();
      else setTimeout(attempt, 200);
    });
  };
  if (retryS > 0) attempt(); else then();
}

// protobuf channels (schemaEncoding "protobuf", the schema a base64 FileDescriptorSet): decoded as
// Foxglove's viewer does, protobufjs's Root.fromDescriptor; required only when such a channel is asked for.
function protobufReader(ch) {
  const protobuf = require("protobufjs");
  const { FileDescriptorSet } = require("protobufjs/ext/descriptor");
  const root = protobuf.Root.fromDescriptor(FileDescriptorSet.decode(Buffer.from(ch.schema, "base64")));
  const type = root.lookupType(ch.schemaName);
  return { readMessage: (bytes) => type.toObject(type.decode(bytes), { defaults: true, longs: Number, enums: String }) };
}

function decoderOf(ch) {
  if (ch.encoding === "cdr" && ch.schemaEncoding === "ros2msg") return new MessageReader(parse(ch.schema, { ros2: true }));
  if (ch.encoding === "protobuf" && ch.schemaEncoding === "protobuf") return protobufReader(ch);
  throw new Error(`unexpected encoding ${ch.encoding}/${ch.schemaEncoding}`);
}

function subscribeAndDecode(opts) {
  const { ws, client } = connect(opts.url);
  const readers = new Map();   // subscription id -> {topic, schemaName, reader}
  const wanted = new Map();    // advertised channel id -> {ch, reader, subscriptionId, retries}
  const counts = {};
  let total = 0;
  let finished = false;
  const finish = (why) => {
    if (finished) return;
    finished = true;
    emit({ event: "done", why, counts });
    try { client.close(); } catch (e) { /* already closed */ }
    // writes to a pipe are asynchronous in node: exit once they are out, not before
    process.stdout.write("", () => process.exit(0));
  };
  client.on("serverInfo", (info) => emit({ event: "serverInfo", name: info.name, capabilities: info.capabilities,
                                            supportedEncodings: info.supportedEncodings }));
  client.on("status", (s) => {
    emit({ event: "status", level: s.level, message: s.message });
    resubscribeIfRaced(s.message);
  });
  client.on("error", (e) => emit({ event: "error", message: String(e && e.message || e) }));
  client.on("close", (e) => { emit({ event: "close", code: e && e.code }); finish("closed"); });
  client.on("advertise", (channels) => {
    for (const ch of channels) {
      if (!opts.quiet) emit({ event: "advertise", id: ch.id, topic: ch.topic, encoding: ch.encoding,
             schemaName: ch.schemaName, schemaEncoding: ch.schemaEncoding });
      if (!opts.all && !opts.topics.includes(ch.topic)) continue;
      if (opts.all && ch.encoding !== "cdr") {
        counts[ch.topic] = 0;
        subscribeTo(ch, null);
        continue;
      }
      let reader;
      try {
        reader = decoderOf(ch);
      } catch (e) {
        emit({ event: "error", message: `${ch.topic}: ${e.message}` });
        continue;
      }
      counts[ch.topic] = 0;
      subscribeTo(ch, reader);
    }
  });
  client.on("unadvertise", (ids) => { for (const id of ids) wanted.delete(id); });
  function subscribeTo(ch, reader) {
    const id = client.subscribe(ch.id);
    readers.set(id, { topic: ch.topic, schemaName: ch.schemaName, reader });
    wanted.set(ch.id, { ch, reader, subscriptionId: id, retries: 0 });
  }
  // foxglove-sdk's server (0.30.3, and its main branch at the time of writing) sends a channel's
  // advertisement before it records the channel as advertised to that client
  // (connected_client.rs, advertise_channels): a client fast enough to subscribe in between gets
  // "Unknown channel ID" for a channel it was just offered. Subscribing again once the advertisement
  // has settled is what a client can do; each retry is reported.
  function resubscribeIfRaced(message) {
    const match = /^Unknown channel ID: (\d+)$/.exec(message || "");
    const entry = match && wanted.get(Number(match[1]));
    if (!entry || entry.retries >= MAX_RESUBSCRIBES) return;
    entry.retries += 1;
    readers.delete(entry.subscriptionId);
    emit({ event: "resubscribe", topic: entry.ch.topic, channelId: entry.ch.id, attempt: entry.retries });
    setTimeout(() => { if (wanted.has(entry.ch.id)) subscribeTo(entry.ch, entry.reader); }, RESUBSCRIBE_DELAY_MS);
  }
  client.on("message", (event) => {
    const sub = readers.get(event.subscriptionId);
    if (!sub) return;
    const bytes = new Uint8Array(event.data.buffer, event.data.byteOffset, event.data.byteLength);
    const message = sub.reader === null ? null : sub.reader.readMessage(bytes);
    counts[sub.topic] += 1;
    total += 1;
    if (!opts.quiet) emit({ event: "message", topic: sub.topic, schema: sub.schemaName, log_time: event.timestamp, message });
    if (opts.slowMs > 0) sleepSync(opts.slowMs);   // a slow client: blocks its own event loop
    if (total >= opts.max) finish("max");
  });
  client.on("open", () => emit({ event: "open" }));
  setTimeout(() => finish("seconds"), opts.seconds * 1000);
}

function garbage(opts) {
  // 1. a text frame that is not JSON; 2. a binary frame with an opcode the protocol does not have;
  // 3. subscriptions to channel ids never advertised, and an unsubscribe of a subscription never made.
  const results = [];
  let pending = 2;
  const done = () => {
    if (--pending === 0) {
      emit({ event: "done", results });
      process.stdout.write("", () => process.exit(0));
    }
  };
  const first = new WebSocket(opts.url, [SUBPROTOCOL]);
  const seen = { case: "garbage frames", statuses: [], closed: null };
  first.on("message", (data, isBinary) => {
    if (!isBinary) {
      const msg = JSON.parse(data.toString());
      if (msg.op === "status") seen.statuses.push({ level: msg.level, message: msg.message });
    }
  });
  first.on("open", () => {
    first.send("this is not json {");
    first.send(Buffer.from([0x7f, 1, 2, 3, 4]));
    first.send(JSON.stringify({ op: "subscribe", subscriptions: "nonsense" }));
    setTimeout(() => { try { first.close(); } catch (e) { /* closed */ } }, 1500);
  });
  first.on("close", (code) => { seen.closed = code; results.push(seen); done(); });
  first.on("error", (e) => { seen.error = String(e.message || e); });

  const { ws, client } = connect(opts.url);
  const unknown = { case: "unknown channels", statuses: [], closed: null };
  client.on("status", (s) => unknown.statuses.push({ level: s.level, message: s.message }));
  client.on("open", () => {
    ws.send(JSON.stringify({ op: "subscribe", subscriptions: [{ id: 1, channelId: 999999 }, { id: 2, channelId: 424242 }] }));
    ws.send(JSON.stringify({ op: "unsubscribe", subscriptionIds: [77] }));
    setTimeout(() => { try { client.close(); } catch (e) { /* closed */ } }, 1500);
  });
  client.on("close", (e) => { unknown.closed = e && e.code; results.push(unknown); done(); });
  client.on("error", (e) => { unknown.error = String(e && e.message || e); });
}

const opts = args(process.argv);
whenReachable(opts.url, opts.retryS, () => (opts.garbage ? garbage(opts) : subscribeAndDecode(opts)));
