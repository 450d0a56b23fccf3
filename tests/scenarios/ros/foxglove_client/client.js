// The live view's conformance client: the official Foxglove WebSocket client library
// (@foxglove/ws-protocol, over the `ws` package as its README says for node) subscribes to the
// given topics and decodes each message the way a viewer does: CDR channels with the ros2msg
// schema text the server advertised (@foxglove/rosmsg + @foxglove/rosmsg2-serialization), JSON
// channels with JSON.parse. It prints one JSON object per line on stdout (events "hello",
// "open", "serverInfo", "advertise", "message", "time", "status", "error", "close") and exits
// when the server closes the connection: 0 if it was open, 1 if it never opened, 2 on timeout.
//
//   node client.js --url ws://127.0.0.1:8765 --offer foxglove.sdk.v1 --topic /map --topic /live/map
//
// --offer (repeatable) is a subprotocol to offer; "default" is the library's own
// (FoxgloveClient.SUPPORTED_SUBPROTOCOL). --exit-on-server-info closes after serverInfo.
// Driven by tests/scenarios/ros/test_live_foxglove_client.py.
"use strict";

const { parseArgs } = require("node:util");
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const { version: libraryVersion } = require("@foxglove/ws-protocol/package.json");
const { parse } = require("@foxglove/rosmsg");
const { MessageReader } = require("@foxglove/rosmsg2-serialization");
const WebSocket = require("ws");

const { values: args } = parseArgs({
  options: {
    url: { type: "string" },
    offer: { type: "string", multiple: true, default: ["default"] },
    topic: { type: "string", multiple: true, default: [] },
    "timeout-s": { type: "string", default: "60" },
    "exit-on-server-info": { type: "boolean", default: false },
  },
});

function emit(event) {
  process.stdout.write(
    JSON.stringify(event, (_key, value) => (typeof value === "bigint" ? value.toString() : value)) +
      "\n",
  );
}

const offered = args.offer.map((p) => (p === "default" ? FoxgloveClient.SUPPORTED_SUBPROTOCOL : p));
emit({
  event: "hello",
  library: "@foxglove/ws-protocol",
  libraryVersion,
  defaultSubprotocol: FoxgloveClient.SUPPORTED_SUBPROTOCOL,
  offered,
});

const ws = new WebSocket(args.url, offered);
const client = new FoxgloveClient({ ws });
const wanted = new Set(args.topic);
const subscriptions = new Map(); // subscription id -> { topic, decode }
const textDecoder = new TextDecoder();
let opened = false;

function decoder(channel) {
  if (channel.encoding === "json") {
    return (data) => JSON.parse(textDecoder.decode(data));
  }
  if (channel.encoding === "cdr" && channel.schemaEncoding === "ros2msg") {
    const reader = new MessageReader(parse(channel.schema, { ros2: true }));
    return (data) => reader.readMessage(data);
  }
  throw new Error(`no decoder for ${channel.topic}: ${channel.encoding}/${channel.schemaEncoding}`);
}

const timer = setTimeout(() => {
  emit({ event: "timeout", seconds: Number(args["timeout-s"]) });
  process.exit(2);
}, Number(args["timeout-s"]) * 1000);

client.on("open", () => {
  opened = true;
  emit({ event: "open", protocol: ws.protocol });
});
client.on("error", (error) => emit({ event: "error", message: String(error?.message ?? error) }));
client.on("close", (event) => {
  clearTimeout(timer);
  emit({ event: "close", code: event.code, opened });
  process.exit(opened ? 0 : 1);
});
client.on("serverInfo", (info) => {
  emit({ event: "serverInfo", name: info.name, capabilities: info.capabilities });
  if (args["exit-on-server-info"]) {
    client.close();
  }
});
client.on("status", (status) => emit({ event: "status", level: status.level, message: status.message }));
client.on("time", (time) => emit({ event: "time", timestampNs: time.timestamp }));
client.on("advertise", (channels) => {
  emit({
    event: "advertise",
    channels: channels.map(({ id, topic, encoding, schemaName, schemaEncoding }) => ({
      id, topic, encoding, schemaName, schemaEncoding,
    })),
  });
  for (const channel of channels) {
    if (wanted.has(channel.topic)) {
      const id = client.subscribe(channel.id);
      subscriptions.set(id, { topic: channel.topic, decode: decoder(channel) });
    }
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const sub = subscriptions.get(subscriptionId);
  if (sub !== undefined) {
    emit({ event: "message", topic: sub.topic, logTimeNs: timestamp, data: sub.decode(data) });
  }
});
