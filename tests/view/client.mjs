// A Foxglove WebSocket viewer for tests/online/view.rs, built on Foxglove's own protocol
// client (@foxglove/ws-protocol): connects, prints the advertised channels, subscribes to
// every one, and prints each message decoded from its JSON as one line, until it has
// `perTopic` messages of every topic in `want` or `seconds` have passed.
// Usage: node client.mjs URL SECONDS PER_TOPIC TOPIC...
import wsProtocol from "@foxglove/ws-protocol";
const { FoxgloveClient } = wsProtocol;
import { writeSync } from "node:fs";
import WebSocket from "ws";

const [url, seconds, perTopic, ...want] = process.argv.slice(2);
// Synchronous writes: nothing is lost at the exit, whatever standard output is.
const out = (o) => writeSync(1, JSON.stringify(o) + "\n");
const counts = new Map(want.map((t) => [t, 0]));
const topics = new Map();
const decoder = new TextDecoder();
// The protocol under both its names, or (LEGACY=1) only under the old one, as viewers built
// before the SDK offer it (Lichtblick before 1.22.1, the open-source Foxglove Studio).
const offered = process.env.LEGACY === "1" ? ["foxglove.websocket.v1"] : ["foxglove.sdk.v1", "foxglove.websocket.v1"];
const ws = new WebSocket(url, offered);
ws.on("open", () => out({ event: "open", protocol: ws.protocol }));
const client = new FoxgloveClient({ ws });
const done = (code) => {
  client.close();
  process.exit(code);
};
setTimeout(() => {
  out({ event: "timeout", counts: Object.fromEntries(counts) });
  done(2);
}, Number(seconds) * 1000);
client.on("error", (e) => {
  out({ event: "error", message: String(e?.message ?? e) });
  done(1);
});
client.on("serverInfo", (info) => out({ event: "serverInfo", name: info.name, capabilities: info.capabilities }));
client.on("advertise", (channels) => {
  out({ event: "advertise", channels: channels.map((c) => ({ topic: c.topic, schemaName: c.schemaName, encoding: c.encoding, schemaEncoding: c.schemaEncoding })) });
  for (const c of channels) {
    topics.set(client.subscribe(c.id), c);
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const c = topics.get(subscriptionId);
  const msg = JSON.parse(decoder.decode(data));
  out({ event: "message", topic: c.topic, log_time: timestamp.toString(), msg });
  if (counts.has(c.topic)) {
    counts.set(c.topic, counts.get(c.topic) + 1);
  }
  if ([...counts.values()].every((n) => n >= Number(perTopic))) {
    done(0);
  }
});
