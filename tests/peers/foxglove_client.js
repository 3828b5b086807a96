// Foxglove's own client library (npm `@foxglove/ws-protocol`, its
// FoxgloveClient, over npm `ws`) on `tandem serve --foxglove`: subscribes to
// every channel the server advertises, listens for SECONDS, and prints one
// JSON line per thing it saw, for tests/peers/read_live.py to decode and check:
//   {"op": "serverInfo", ...}           the server's own message
//   {"op": "advertise", "channels": []} as advertised (schemas included)
//   {"op": "message", "topic", "log_time_ns", "received_ms", "data": base64}
//   {"op": "status", ...}               a status message
// The server (foxglove crate 0.30) speaks `foxglove.sdk.v1`, the same
// protocol as `foxglove.websocket.v1` under the SDK's name.
//
// Usage: NODE_PATH=target/npm/node_modules node foxglove_client.js URL SECONDS
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");

const [url, seconds] = process.argv.slice(2);
const print = (line) => process.stdout.write(JSON.stringify(line) + "\n");
const ws = new WebSocket(url, ["foxglove.sdk.v1"]);
const client = new FoxgloveClient({ ws });
const topics = new Map();

client.on("serverInfo", (info) => print(info));
client.on("status", (status) => print(status));
client.on("error", (error) => {
  console.error(`foxglove client: ${error}`);
  process.exit(1);
});
client.on("advertise", (channels) => {
  print({ op: "advertise", channels });
  for (const channel of channels) {
    topics.set(client.subscribe(channel.id), channel.topic);
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const bytes = Buffer.from(data.buffer, data.byteOffset, data.byteLength);
  print({
    op: "message",
    topic: topics.get(subscriptionId),
    log_time_ns: timestamp.toString(),
    received_ms: Date.now(),
    data: bytes.toString("base64"),
  });
});
setTimeout(() => {
  client.close();
  process.exit(0);
}, Number(seconds) * 1000);
