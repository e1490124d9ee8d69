#!/usr/bin/env node
// Read a piezolab run log (MCAP) with @mcap/core, the library Foxglove reads MCAP with, and
// print a JSON summary: the topics with their message counts, the metadata and attachment
// names, and for every `/…/block` topic the number of samples its messages carry.
//
// Usage: node frontend/tools/read-mcap.mjs FILE
//
// The file is read as a stream (McapStreamReader), so a log whose writer was killed mid-run
// is summarised up to its last complete chunk; "complete" says whether the footer was reached.
// tests/e2e/test_mcap_js_reader.py checks this summary against the Python mcap reader.

import { createReadStream } from "node:fs";
import { McapStreamReader } from "@mcap/core";
import { decompress as zstdDecompress } from "fzstd";

const decoder = new TextDecoder();

/** zstd chunks (the writer's compression, runlog/mcap_log.py); fzstd is pure JS. */
const decompressHandlers = {
  zstd: (buffer, decompressedSize) => zstdDecompress(buffer, new Uint8Array(Number(decompressedSize))),
};

/**
 * Samples in one block message. `values` is an array of numbers for a signal, or for
 * `/<axis>/internal/block` an object of equal-length arrays, one per internal signal
 * (the samples are the instants, so the length of one of them).
 */
function blockSamples(payload) {
  const values = payload.values;
  if (Array.isArray(values)) return values.length;
  const lengths = Object.values(values ?? {}).map((field) => field.length);
  return lengths.length ? Math.max(...lengths) : 0;
}

async function summarise(path) {
  const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  const channels = new Map(); // channel id -> topic
  const topics = {}; // topic -> {messages, samples?}
  const metadata = [];
  const attachments = [];

  const handle = (record) => {
    switch (record.type) {
      case "Channel":
        channels.set(record.id, record.topic);
        topics[record.topic] ??= { messages: 0 };
        break;
      case "Message": {
        const topic = channels.get(record.channelId);
        const entry = topics[topic];
        entry.messages += 1;
        if (topic.endsWith("/block")) {
          entry.samples = (entry.samples ?? 0) + blockSamples(JSON.parse(decoder.decode(record.data)));
        }
        break;
      }
      case "Metadata":
        metadata.push(record.name);
        break;
      case "Attachment":
        attachments.push(record.name);
        break;
      default:
        break;
    }
  };

  for await (const data of createReadStream(path)) {
    reader.append(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
    for (let record; (record = reader.nextRecord()); ) handle(record);
  }
  return { file: path, complete: reader.done(), topics, metadata, attachments };
}

const path = process.argv[2];
if (!path) {
  process.stderr.write("usage: node read-mcap.mjs FILE\n");
  process.exit(2);
}
try {
  process.stdout.write(JSON.stringify(await summarise(path), null, 1) + "\n");
} catch (error) {
  process.stderr.write(`read-mcap: ${path}: ${error?.message ?? error}\n`);
  process.exit(1);
}
