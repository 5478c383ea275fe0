// Reads an MCAP file the way Foxglove does and prints what it saw as one JSON document.
//
// usage: node read_mcap.mjs FILE.mcap
//
// * indexed: McapIndexedReader (summary, chunk indexes, message indexes; chunk and summary CRCs
//   checked), every message in log-time order;
// * stream: McapStreamReader over every record (CRCs checked), messages in file order;
// * each channel parsed as Foxglove's parseChannel does (json + jsonschema, cdr + ros2msg through
//   @foxglove/rosmsg and @foxglove/rosmsg2-serialization), every message decoded;
// * problems: what Foxglove would refuse: a channel it cannot parse, a JSON schema its
//   parseJsonSchema rejects, a foxglove.* schema that differs from the published one
//   (@foxglove/schemas), a message that does not decode.
//
// Numbers that JSON cannot carry are written as strings: NaN, Infinity, -Infinity, and
// 64-bit integers (BigInt) as their decimal digits.
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import { parse as parseMessageDefinition } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import decompressLZ4 from "@foxglove/wasm-lz4";
import * as zstd from "@foxglove/wasm-zstd";
import { open, readFile } from "node:fs/promises";
import { createRequire } from "node:module";

const require = createRequire(import.meta.url);
const published = require("@foxglove/schemas/jsonschema");

await decompressLZ4.isLoaded;
await zstd.isLoaded;
const decompressHandlers = {
  lz4: (buffer, size) => decompressLZ4(buffer, Number(size)),
  zstd: (buffer, size) => zstd.decompress(buffer, Number(size)),
};

const problems = [];
const textDecoder = new TextDecoder();

// The JSON Schema shapes Foxglove's parseJsonSchema (packages/mcap-support) turns into datatypes;
// anything else makes it throw and the whole channel is dropped.
function jsonSchemaProblems(schema, where) {
  const out = [];
  if (schema === null || typeof schema !== "object" || schema.type !== "object") {
    return [`${where}: expected "type": "object", got ${JSON.stringify(schema?.type)}`];
  }
  for (const [name, field] of Object.entries(schema.properties ?? {})) {
    const path = `${where}.${name}`;
    if (Array.isArray(field.oneOf)) {
      if (!field.oneOf.every((alt) => typeof alt.const === "number")) {
        out.push(`${path}: oneOf alternatives must have number values`);
      }
      continue;
    }
    switch (field.type) {
      case "boolean":
      case "number":
      case "integer":
        break;
      case "string":
        if (field.contentEncoding !== undefined && field.contentEncoding !== "base64") {
          out.push(`${path}: unsupported contentEncoding ${JSON.stringify(field.contentEncoding)}`);
        }
        break;
      case "object":
        out.push(...jsonSchemaProblems(field, path));
        break;
      case "array": {
        const item = field.items ?? {};
        if (["boolean", "number", "integer"].includes(item.type)) break;
        if (item.type === "string") {
          if (item.contentEncoding !== undefined) out.push(`${path}: contentEncoding on array items`);
          break;
        }
        if (item.type === "object") {
          out.push(...jsonSchemaProblems(item, path));
          break;
        }
        out.push(`${path}: unsupported type ${JSON.stringify(item.type)} for array items`);
        break;
      }
      default:
        out.push(`${path}: unsupported type ${JSON.stringify(field.type)}`);
    }
  }
  return out;
}

function canonical(value) {
  // key order does not matter in JSON: compare with sorted keys
  if (Array.isArray(value)) return value.map(canonical);
  if (value !== null && typeof value === "object") {
    return Object.fromEntries(
      Object.keys(value)
        .sort()
        .map((k) => [k, canonical(value[k])]),
    );
  }
  return value;
}

// channel -> deserializer, as Foxglove's parseChannel: json needs jsonschema, cdr needs ros2msg
function parseChannel(channel, schema) {
  const topic = channel.topic;
  if (channel.messageEncoding === "json") {
    if (schema?.encoding !== "jsonschema") {
      throw new Error(`${topic}: json with schema encoding ${JSON.stringify(schema?.encoding)} (expected jsonschema)`);
    }
    if (schema.data.length > 0) {
      const parsed = JSON.parse(textDecoder.decode(schema.data));
      for (const p of jsonSchemaProblems(parsed, schema.name)) problems.push(`${topic}: ${p}`);
      if (schema.name.startsWith("foxglove.")) {
        const reference = published[schema.name.slice("foxglove.".length)];
        if (reference === undefined) {
          problems.push(`${topic}: ${schema.name} is not a published Foxglove schema`);
        } else if (JSON.stringify(canonical(parsed)) !== JSON.stringify(canonical(reference))) {
          problems.push(`${topic}: ${schema.name} differs from @foxglove/schemas`);
        }
      }
    }
    return (data) => JSON.parse(textDecoder.decode(data));
  }
  if (channel.messageEncoding === "cdr") {
    if (schema?.encoding !== "ros2msg") {
      throw new Error(`${topic}: cdr with schema encoding ${JSON.stringify(schema?.encoding)} (expected ros2msg)`);
    }
    const reader = new MessageReader(parseMessageDefinition(textDecoder.decode(schema.data), { ros2: true }));
    return (data) => reader.readMessage(data);
  }
  throw new Error(`${topic}: unsupported message encoding ${JSON.stringify(channel.messageEncoding)}`);
}

function jsonable(_key, value) {
  if (typeof value === "bigint") return value.toString();
  if (typeof value === "number" && !Number.isFinite(value)) return String(value);
  if (ArrayBuffer.isView(value)) return Array.from(value); // typed arrays of CDR fields
  return value;
}

function decoders(channels, schemas) {
  const out = new Map();
  for (const channel of channels.values()) {
    try {
      out.set(channel.id, parseChannel(channel, schemas.get(channel.schemaId)));
    } catch (err) {
      problems.push(String(err.message ?? err));
      out.set(channel.id, undefined);
    }
  }
  return out;
}

function decodeMessage(decode, channel, message) {
  let decoded = null;
  if (decode !== undefined) {
    try {
      decoded = decode(message.data);
    } catch (err) {
      problems.push(`${channel.topic}: message ${message.sequence} does not decode: ${err.message ?? err}`);
    }
  }
  return {
    topic: channel.topic,
    channel: channel.id,
    sequence: message.sequence,
    log_time: message.logTime,
    publish_time: message.publishTime,
    decoded,
  };
}

function channelInfo(channel) {
  return {
    id: channel.id,
    topic: channel.topic,
    message_encoding: channel.messageEncoding,
    schema_id: channel.schemaId,
    metadata: Object.fromEntries(channel.metadata),
  };
}

function schemaInfo(schema) {
  return { id: schema.id, name: schema.name, encoding: schema.encoding, data: textDecoder.decode(schema.data) };
}

async function readIndexed(path) {
  const handle = await open(path, "r");
  try {
    const reader = await McapIndexedReader.Initialize({ readable: new FileHandleReadable(handle), decompressHandlers });
    const decode = decoders(reader.channelsById, reader.schemasById);
    const messages = [];
    for await (const message of reader.readMessages({ validateCrcs: true })) {
      const channel = reader.channelsById.get(message.channelId);
      messages.push(decodeMessage(decode.get(message.channelId), channel, message));
    }
    const metadata = [];
    for await (const record of reader.readMetadata()) {
      metadata.push({ name: record.name, metadata: Object.fromEntries(record.metadata) });
    }
    const stats = reader.statistics;
    return {
      header: reader.header,
      statistics: stats && { ...stats, channelMessageCounts: Object.fromEntries(stats.channelMessageCounts) },
      channels: [...reader.channelsById.values()].map(channelInfo),
      schemas: [...reader.schemasById.values()].map(schemaInfo),
      chunk_indexes: reader.chunkIndexes.map((c) => ({
        message_start_time: c.messageStartTime,
        message_end_time: c.messageEndTime,
        chunk_start_offset: c.chunkStartOffset,
        chunk_length: c.chunkLength,
        compression: c.compression,
        compressed_size: c.compressedSize,
        uncompressed_size: c.uncompressedSize,
        message_index_channels: [...c.messageIndexOffsets.keys()],
      })),
      summary_offsets: [...reader.summaryOffsetsByOpcode.keys()],
      metadata_indexes: reader.metadataIndexes.map((m) => m.name),
      metadata,
      messages,
    };
  } finally {
    await handle.close();
  }
}

async function readStream(path) {
  const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true, includeChunks: true });
  reader.append(await readFile(path));
  const records = {};
  const channels = new Map();
  const schemas = new Map();
  const messages = [];
  const decode = new Map();
  for (let record; (record = reader.nextRecord()); ) {
    records[record.type] = (records[record.type] ?? 0) + 1;
    if (record.type === "Schema") schemas.set(record.id, record);
    if (record.type === "Channel" && !channels.has(record.id)) channels.set(record.id, record);
    if (record.type === "Message") {
      const channel = channels.get(record.channelId);
      if (channel === undefined) {
        problems.push(`stream: message on channel ${record.channelId} before its Channel record`);
        continue;
      }
      if (!decode.has(channel.id)) {
        // the stream reader's own parse: problems already reported by the indexed pass are not repeated
        const before = problems.length;
        decode.set(channel.id, decoders(new Map([[channel.id, channel]]), schemas).get(channel.id));
        problems.length = before;
      }
      messages.push(decodeMessage(decode.get(channel.id), channel, record));
    }
  }
  if (!reader.done()) problems.push(`stream: the reader did not reach the footer (${reader.bytesRemaining()} bytes left)`);
  return { records, messages };
}

const path = process.argv[2];
const result = { file: path, problems };
try {
  result.indexed = await readIndexed(path);
} catch (err) {
  problems.push(`indexed: ${err.message ?? err}`);
}
try {
  result.stream = await readStream(path);
} catch (err) {
  problems.push(`stream: ${err.message ?? err}`);
}
process.stdout.write(JSON.stringify(result, jsonable));
process.stdout.write("\n");
