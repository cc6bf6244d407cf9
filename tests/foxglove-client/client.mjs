// A Foxglove WebSocket client (the @foxglove/ws-protocol package the Foxglove app builds on)
// for the test of `phototaxis view`: node client.mjs URL COUNT TOPIC [TOPIC...]
// Subscribes to each TOPIC once the server advertises it and prints one JSON line per event
// (serverInfo, advertise, message). Exits 0 after COUNT messages on the first topic and at
// least one on every other; 2 when that has not happened within 60 s.
import protocol from "@foxglove/ws-protocol";
import { WebSocket } from "ws";

const { FoxgloveClient } = protocol;
const [url, countArg, ...topics] = process.argv.slice(2);
const wanted = Number(countArg);
if (!url || !(wanted > 0) || topics.length === 0) {
  console.error("usage: node client.mjs URL COUNT TOPIC [TOPIC...]");
  process.exit(64);
}

const print = (event) => process.stdout.write(JSON.stringify(event) + "\n");
// The foxglove SDK's server names the protocol `foxglove.sdk.v1` (the ws-protocol spec with
// inline schemas, as this client speaks it); older servers, `foxglove.websocket.v1`.
const client = new FoxgloveClient({
  ws: new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]),
});
const bySubscription = new Map();
const received = new Map(topics.map((t) => [t, 0]));
const decoder = new TextDecoder();

const done = () =>
  received.get(topics[0]) >= wanted && topics.every((t) => received.get(t) > 0);

client.on("error", (e) => {
  console.error(`websocket error: ${e?.message ?? e}`);
  process.exit(1);
});
client.on("serverInfo", (info) => print({ event: "serverInfo", name: info.name }));
client.on("advertise", (channels) => {
  print({
    event: "advertise",
    channels: channels.map(({ topic, encoding, schemaName, schemaEncoding }) => ({
      topic,
      encoding,
      schemaName,
      schemaEncoding,
    })),
  });
  for (const channel of channels) {
    if (received.has(channel.topic)) {
      bySubscription.set(client.subscribe(channel.id), channel);
    }
  }
});
client.on("message", ({ subscriptionId, data }) => {
  const channel = bySubscription.get(subscriptionId);
  if (!channel) return;
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  const text = channel.encoding === "json" ? decoder.decode(bytes) : undefined;
  print({ event: "message", topic: channel.topic, bytes: bytes.length, text });
  received.set(channel.topic, received.get(channel.topic) + 1);
  if (done()) {
    client.close();
    process.exit(0);
  }
});
setTimeout(() => {
  console.error(`timed out; messages received per topic: ${JSON.stringify([...received])}`);
  process.exit(2);
}, 60_000);
