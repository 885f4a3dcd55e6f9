// Check an MCAP file with Foxglove's TypeScript MCAP libraries (@mcap/core, @mcap/nodejs,
// @mcap/support): the indexed reader Foxglove opens files with (summary, chunk indexes,
// CRCs), then the streaming reader over every record (CRCs), then the JSON messages against
// their channel's JSON schema (types of the declared properties). Prints one JSON object;
// exit status 1 if anything is wrong.
//
//   cd tools/mcap_js && npm install && node check_mcap.mjs RUN.mcap
import { open, readFile } from "node:fs/promises";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import { loadDecompressHandlers } from "@mcap/support";

const path = process.argv[2];
if (!path) {
  console.error("usage: node check_mcap.mjs FILE.mcap");
  process.exit(2);
}
const problems = [];
const decompressHandlers = await loadDecompressHandlers();

function typeOk(value, type) {
  const types = Array.isArray(type) ? type : [type];
  return types.some((t) =>
    t === "null" ? value === null
      : t === "number" ? typeof value === "number"
      : t === "integer" ? Number.isInteger(value)
      : t === "string" ? typeof value === "string"
      : t === "boolean" ? typeof value === "boolean"
      : t === "object" ? value !== null && typeof value === "object" && !Array.isArray(value)
      : t === "array" ? Array.isArray(value)
      : true);
}

function checkAgainst(schema, msg, where) {
  if (!schema || typeof schema !== "object") return;
  if (schema.enum && !schema.enum.includes(msg)) problems.push(`${where}: ${JSON.stringify(msg)} not in enum`);
  if (schema.type && !typeOk(msg, schema.type)) problems.push(`${where}: ${JSON.stringify(msg)} is not ${JSON.stringify(schema.type)}`);
  if (msg && typeof msg === "object" && !Array.isArray(msg)) {
    for (const req of schema.required ?? []) if (!(req in msg)) problems.push(`${where}: required ${req} missing`);
    for (const [k, v] of Object.entries(msg)) {
      const sub = schema.properties?.[k] ?? (typeof schema.additionalProperties === "object" ? schema.additionalProperties : undefined);
      if (sub) checkAgainst(sub, v, `${where}.${k}`);
    }
  }
}

// 1. indexed reader (as Foxglove opens a local file)
const fh = await open(path, "r");
let indexed = null;
try {
  const reader = await McapIndexedReader.Initialize({ readable: new FileHandleReadable(fh), decompressHandlers });
  const counts = {};
  const schemas = new Map();
  for (const [id, s] of reader.schemasById) {
    if (s.encoding !== "jsonschema") problems.push(`schema ${s.name}: encoding ${s.encoding}`);
    schemas.set(id, JSON.parse(new TextDecoder().decode(s.data)));
  }
  let checked = 0;
  for await (const m of reader.readMessages({ validateCrcs: true })) {
    const ch = reader.channelsById.get(m.channelId);
    counts[ch.topic] = (counts[ch.topic] ?? 0) + 1;
    if (ch.messageEncoding !== "json") problems.push(`${ch.topic}: message encoding ${ch.messageEncoding}`);
    const msg = JSON.parse(new TextDecoder().decode(m.data));
    checkAgainst(schemas.get(ch.schemaId), msg, ch.topic);
    checked++;
  }
  const stats = {};
  for (const [id, n] of reader.statistics?.channelMessageCounts ?? []) stats[reader.channelsById.get(id).topic] = Number(n);
  for (const t of new Set([...Object.keys(stats), ...Object.keys(counts)]))
    if (stats[t] !== counts[t]) problems.push(`${t}: statistics say ${stats[t]} messages, read ${counts[t]}`);
  const metadata = [];
  for await (const md of reader.readMetadata()) metadata.push(md.name);
  indexed = { chunks: reader.chunkIndexes.length, messages: checked, topics: counts, metadata, profile: reader.header.profile, library: reader.header.library };
} catch (err) {
  indexed = { error: String(err) };
  problems.push(`indexed reader: ${err}`);
} finally {
  await fh.close();
}

// 2. streaming reader over every record (what a reader of a file still being written does)
const bytes = await readFile(path);
const stream = new McapStreamReader({ validateCrcs: true, includeChunks: false, decompressHandlers });
stream.append(new Uint8Array(bytes.buffer, bytes.byteOffset, bytes.byteLength));
const records = {};
try {
  for (let r; (r = stream.nextRecord()); ) records[r.type] = (records[r.type] ?? 0) + 1;
  if (!stream.done()) problems.push("stream reader: the file ends before the footer (cut short)");
} catch (err) {
  problems.push(`stream reader: ${err}`);
}

console.log(JSON.stringify({ file: path, ok: problems.length === 0, indexed, stream_records: records, problems: problems.slice(0, 20) }, null, 1));
process.exit(problems.length === 0 ? 0 : 1);
