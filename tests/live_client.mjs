// A Foxglove WebSocket client for tests/live.rs: Foxglove's own protocol client
// (@foxglove/ws-protocol's FoxgloveClient over the `ws` package) and Foxglove's own ROS 2 message
// decoding (@foxglove/rosmsg parses the advertised .msg text, @foxglove/rosmsg2-serialization
// reads the CDR), so nothing here knows flexjoint's message layouts.
//
// Usage: node live_client.mjs tune  ws://HOST:PORT   connect, watch, get/set/refuse parameters
//        node live_client.mjs stall ws://HOST:PORT S  connect, subscribe to everything, stop
//                                                     reading for S seconds, vanish (no close)
//        node live_client.mjs watch ws://HOST:PORT T1,T2  subscribe to the topics T1, T2 and
//                                                     keep every message's log time and bytes
//                                                     (hex) until the server closes
// Prints one JSON object on stdout (what it saw); the Rust test judges it.
//
// The SDK server speaks the protocol under the subprotocol names `foxglove.sdk.v1[.1]`; the
// client offers those next to its own `foxglove.websocket.v1` (same protocol, older name).
import wsProtocol from "@foxglove/ws-protocol";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;
const [mode, url, stallArg] = process.argv.slice(2);
const out = { mode, errors: [], channels: {}, capabilities: [], status: [], parameterValues: [] };
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
const deadline = Date.now() + 60_000;

const channels = new Map();
const readers = new Map();
let onAdvertised = () => {};

function connect() {
  return new Promise((resolve, reject) => {
    const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL, "foxglove.sdk.v1"]);
    const client = new FoxgloveClient({ ws });
    let done = false;
    // Registered before anything arrives: the advertisement may come in the same packet as
    // serverInfo.
    client.on("advertise", (list) => {
      for (const c of list) {
        channels.set(c.topic, c);
        out.channels[c.topic] = {
          schemaName: c.schemaName,
          schemaEncoding: c.schemaEncoding,
          encoding: c.encoding,
        };
        if (c.encoding === "cdr" && c.schemaEncoding === "ros2msg") {
          readers.set(c.id, new MessageReader(parse(c.schema, { ros2: true })));
        }
      }
      if (channels.has("/controller/state")) onAdvertised();
    });
    client.on("serverInfo", (info) => {
      out.serverName = info.name;
      out.capabilities = info.capabilities;
      out.subprotocol = ws.protocol;
      done = true;
      resolve({ ws, client });
    });
    client.on("error", (e) => {
      if (!done) {
        done = true;
        reject(e);
      }
    });
    client.on("close", () => {
      if (!done) {
        done = true;
        reject(new Error("closed before serverInfo"));
      }
    });
  });
}

// The server starts with the logger: retry until it accepts.
async function connectRetrying() {
  for (;;) {
    try {
      return await connect();
    } catch (e) {
      if (Date.now() > deadline) throw e;
      await sleep(100);
    }
  }
}

const advertised = new Promise((resolve) => {
  onAdvertised = resolve;
});
const { ws, client } = await connectRetrying();
// A timer keeps the process alive while it waits (a closed socket would otherwise end it silently).
const guard = setTimeout(() => {
  out.errors.push("no advertisement of /controller/state within 20 s");
  process.stdout.write(JSON.stringify(out) + "\n", () => process.exit(1));
}, 20_000);
await advertised;
clearTimeout(guard);

if (mode === "stall") {
  // Subscribe to every channel, then stop reading: the server's buffers and ours fill up.
  for (const c of channels.values()) client.subscribe(c.id);
  await sleep(300);
  ws.pause();
  await sleep(Number(stallArg) * 1000);
  // Vanish without a close handshake.
  ws.terminate();
  out.stalled_s = Number(stallArg);
  process.stdout.write(JSON.stringify(out) + "\n", () => process.exit(0));
}

if (mode === "watch") {
  // Any encoding (the 3D view's channels are protobuf): the bytes as served, judged against the
  // file by the Rust test; the advertisement with its schema as the client got it.
  const topics = stallArg.split(",");
  const byId = new Map();
  out.watched = {};
  for (const topic of topics) {
    const c = channels.get(topic);
    if (!c) {
      out.errors.push(`${topic} is not advertised`);
      continue;
    }
    out.watched[topic] = { schemaName: c.schemaName, schemaEncoding: c.schemaEncoding, encoding: c.encoding,
                           schema: c.schema, messages: [] };
    byId.set(client.subscribe(c.id), out.watched[topic]);
  }
  client.on("message", ({ subscriptionId, timestamp, data }) => {
    const w = byId.get(subscriptionId);
    if (w) w.messages.push([timestamp.toString(), Buffer.from(data.buffer, data.byteOffset, data.byteLength).toString("hex")]);
  });
  // Until the run ends and the server goes away (or the deadline).
  await new Promise((resolve) => {
    ws.on("close", resolve);
    setTimeout(resolve, Math.max(0, deadline - Date.now()));
  });
  process.stdout.write(JSON.stringify(out) + "\n", () => process.exit(0));
}

// ---- tune ----
const subs = new Map();
const state = { n: 0, gaps: 0, lastSeq: null, rows: [], firstRecvMs: null, lastRecvMs: null, raw: [] };
const params = [];
const logCount = { n: 0 };
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const topic = subs.get(subscriptionId);
  const c = channels.get(topic);
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  if (topic === "/log") {
    logCount.n += 1;
    return;
  }
  const m = readers.get(c.id).readMessage(bytes);
  const stamp = BigInt(m.header.stamp.sec) * 1_000_000_000n + BigInt(m.header.stamp.nanosec);
  if (topic === "/controller/state") {
    const now = Date.now();
    state.firstRecvMs ??= now;
    state.lastRecvMs = now;
    if (state.lastSeq !== null && BigInt(m.seq) > state.lastSeq + 1n) state.gaps += Number(BigInt(m.seq) - state.lastSeq - 1n);
    state.lastSeq = BigInt(m.seq);
    state.n += 1;
    state.rows.push([Number(m.seq), m.u_nm[0], m.e_nm[0], m.tau_d_rate_nm_s[0], m.tau_rate_nm_s[0], m.flags === undefined ? 0 : Number(m.flags), stamp.toString()]);
    if (state.n % 500 === 1 && state.raw.length < 8) {
      state.raw.push({ seq: Number(m.seq), log_time: timestamp.toString(), hex: Buffer.from(bytes).toString("hex") });
    }
  } else if (topic === "/controller/parameters") {
    params.push({ kp: m.kp, applied_cycle: Number(m.applied_cycle), request_id: m.request_id.toString() });
  }
});
client.on("status", (s) => out.status.push({ level: s.level, message: s.message }));
const waiting = new Map();
client.on("parameterValues", (ev) => {
  out.parameterValues.push(ev);
  const w = waiting.get(ev.id);
  if (w) {
    waiting.delete(ev.id);
    w(ev.parameters);
  }
});
let nextId = 0;
function request(fn) {
  const id = `req-${nextId++}`;
  return Promise.race([
    new Promise((resolve) => {
      waiting.set(id, resolve);
      fn(id);
    }),
    sleep(3_000).then(() => {
      out.errors.push(`no parameterValues answer to ${id}`);
      return null;
    }),
  ]);
}
const get = (names) => request((id) => client.getParameters(names, id));
const set = (parameters) => request((id) => client.setParameters(parameters, id));

for (const topic of ["/controller/state", "/controller/parameters", "/log"]) {
  if (channels.has(topic)) subs.set(client.subscribe(channels.get(topic).id), topic);
}
while (state.n < 1000 && Date.now() < deadline) await sleep(20);

out.all = await get([]);
out.kp_before = await get(["controller.kp"]);
client.subscribeParameterUpdates(["controller.kp", "controller.mode"]);
await sleep(50);
// Down from 1 to 0.5: a change that raises the loop's delay margin, which the stability rule lets
// through whatever loop delay the run has measured (a raise could be refused on a loaded host).
out.set_kp = await set([{ name: "controller.kp", value: 0.5, type: "float64" }]);
out.kp_after = await get(["controller.kp"]);
// A bare null (what JSON.stringify makes of NaN) is refused by the server before any handler:
// an error status, no answer, nothing changed.
{
  const before = out.status.length;
  client.setParameters([{ name: "controller.kp", value: NaN }], "null-value");
  for (let t = 0; t < 100 && out.status.length === before; t++) await sleep(20);
  out.null_refusal = out.status.slice(before);
}
// Refused with a message naming the key: NaN as a client types it (JSON has no NaN), out of
// range, wrong type, unknown mode, unknown key, a gain that destabilises the loop.
out.refusals = [];
for (const p of [
  { name: "controller.kp", value: "NaN" },
  { name: "controller.kp", value: -1, type: "float64" },
  { name: "controller.kp", value: "fast" },
  { name: "controller.kd_s", value: true },
  { name: "controller.mode", value: 5, type: "float64" },
  { name: "controller.mode", value: "pid" },
  { name: "controller.q_filter_time_constant_s", value: 0, type: "float64" },
  { name: "controller.gain", value: 1, type: "float64" },
  // A valid float whose loop is unstable: refused by the stability rule (issue #25).
  { name: "controller.kp", value: 1e308, type: "float64" },
]) {
  const before = out.status.length;
  const answer = await set([p]);
  await sleep(20);
  out.refusals.push({ sent: { name: p.name, value: String(p.value) }, answer, status: out.status.slice(before) });
}
out.kp_end = await get(["controller.kp"]);
// Watch the controller with the new gain for a while.
const nAtEnd = state.n;
while (state.n < nAtEnd + 1000 && Date.now() < deadline) await sleep(20);
client.close();
const result = () => JSON.stringify(out);
out.state = {
  received: state.n,
  gaps: state.gaps,
  wall_span_ms: state.lastRecvMs - state.firstRecvMs,
  rows: state.rows,
  raw: state.raw,
};
out.parameters = params;
out.log_messages = logCount.n;
// Exit once stdout has taken everything (a pipe takes large writes asynchronously).
process.stdout.write(result() + "\n", () => process.exit(0));
