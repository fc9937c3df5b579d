// The official JavaScript client of the classic Foxglove WebSocket protocol,
// @foxglove/ws-protocol's FoxgloveClient (on the `ws` package under node), against the rig's
// live view. It only reports, one JSON object per line on stdout, what the client received:
// the Rust test (tests/tests/live_view.rs) decides. It subscribes to the topics named on its
// command line as soon as they are advertised, and runs until its stdin closes (or 120 s).
//
//   node ws_protocol_client.cjs ws://127.0.0.1:PORT /rig/sensor /rig/log
"use strict";
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");

const [url, ...topics] = process.argv.slice(2);
const out = (event) => process.stdout.write(JSON.stringify(event) + "\n");
const decoder = new TextDecoder();

const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
ws.on("upgrade", (res) => out({ event: "upgrade", status: res.statusCode }));
ws.on("unexpected-response", (_req, res) => {
  out({ event: "refused", status: res.statusCode });
  process.exit(2);
});
const client = new FoxgloveClient({ ws });
const wanted = new Map(topics.map((t) => [t, null]));
const bySubscription = new Map();

client.on("open", () => out({ event: "open", protocol: ws.protocol }));
client.on("error", (e) => out({ event: "error", message: String(e && e.message ? e.message : e) }));
client.on("close", (e) => out({ event: "close", code: e.code }));
client.on("serverInfo", (info) => out({ event: "serverInfo", info }));
client.on("status", (s) => out({ event: "status", level: s.level, message: s.message }));
client.on("advertise", (channels) => {
  out({ event: "advertise", channels });
  for (const c of channels) {
    if (wanted.has(c.topic) && wanted.get(c.topic) === null) {
      const id = client.subscribe(c.id);
      wanted.set(c.topic, id);
      bySubscription.set(id, c.topic);
    }
  }
  if ([...wanted.values()].every((v) => v !== null)) {
    out({ event: "subscribed", topics });
  }
});
client.on("message", (m) => {
  out({
    event: "message",
    topic: bySubscription.get(m.subscriptionId) ?? null,
    log_time_ns: m.timestamp.toString(),
    payload: decoder.decode(m.data),
  });
});

const stop = () => {
  client.close();
  setTimeout(() => process.exit(0), 200);
};
process.stdin.on("end", stop);
process.stdin.on("close", stop);
process.stdin.resume();
setTimeout(stop, 120000);
