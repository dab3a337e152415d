// Reads an MCAP file with the TypeScript stack Foxglove itself uses: @mcap/core's indexed reader
// (CRCs checked, zstd/lz4 chunks through @mcap/support) and protobufjs decoding each channel's
// embedded FileDescriptorSet. Prints, per foxglove.PointCloud topic, the point count of each
// message (data bytes / point_stride) as JSON.
//
//   node tests/node/read_clouds.mjs FILE.mcap
import { open } from "node:fs/promises";

import { McapIndexedReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import { loadDecompressHandlers } from "@mcap/support";
import protobufjs from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";

const [file] = process.argv.slice(2);
if (!file) {
  console.error("usage: node read_clouds.mjs FILE.mcap");
  process.exit(2);
}
const handle = await open(file, "r");
try {
  const reader = await McapIndexedReader.Initialize({
    readable: new FileHandleReadable(handle),
    decompressHandlers: await loadDecompressHandlers(),
  });
  const types = new Map();
  for (const [id, channel] of reader.channelsById) {
    const schema = reader.schemasById.get(channel.schemaId);
    if (schema?.name !== "foxglove.PointCloud" || schema.encoding !== "protobuf") continue;
    const root = protobufjs.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(schema.data));
    root.resolveAll();
    types.set(id, { topic: channel.topic, type: root.lookupType(schema.name) });
  }
  const counts = {};
  for await (const message of reader.readMessages({ validateCrcs: true })) {
    const entry = types.get(message.channelId);
    if (!entry) continue;
    const decoded = entry.type.toObject(entry.type.decode(message.data), { longs: Number });
    // Field names as the descriptor spells them (protobufjs keeps case for descriptors).
    const cloud = { data: decoded.data, pointStride: decoded.point_stride ?? decoded.pointStride };
    if (!(cloud.pointStride > 0) || cloud.data.length % cloud.pointStride !== 0) {
      throw new Error(`${entry.topic}: ${cloud.data.length} bytes is not a multiple of stride ${cloud.pointStride}`);
    }
    (counts[entry.topic] ??= []).push(cloud.data.length / cloud.pointStride);
  }
  console.log(JSON.stringify(counts));
} finally {
  await handle.close();
}
