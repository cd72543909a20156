// Parse ros2msg schemas and decode CDR messages with the parsers Foxglove Studio 1.48 and
// Lichtblick use, as their parseChannel does for a "ros2msg" schema:
//   parse(schemaText, { ros2: true }) -> new MessageReader(definitions).readMessage(bytes)
//
//   node decode.js < cases.json > results.json
//
// cases.json: [{ "label", "name", "encoding", "schema", "data"? (base64 CDR) }, ...]
// results.json: one entry per case and parser ("foxglove", "lichtblick"):
//   { "label", "parser", "types": [section names], "root": [root field names],
//     "decoded"?: message as JSON, "byteLength"?: bytes the reader consumed (Foxglove's
//     reader tells, Lichtblick's does not), "error"?: message }
// A throw (schema or CDR) is reported per entry, never ends the run, so one bad schema
// shows every parser's message at once. int64/uint64 (BigInt) come out as decimal strings,
// typed arrays as arrays, non-finite floats as "NaN" / "Infinity" / "-Infinity".
"use strict";

const fs = require("fs");

const PARSERS = {
  foxglove: {
    parse: require("@foxglove/rosmsg").parse,
    MessageReader: require("@foxglove/rosmsg2-serialization").MessageReader,
  },
  lichtblick: {
    parse: require("@lichtblick/rosmsg").parse,
    MessageReader: require("@lichtblick/rosmsg2-serialization").MessageReader,
  },
};

function plain(value) {
  if (typeof value === "bigint") {
    return value.toString();
  }
  if (typeof value === "number" && !Number.isFinite(value)) {
    return String(value);
  }
  if (ArrayBuffer.isView(value)) {
    return Array.from(value, plain);
  }
  if (Array.isArray(value)) {
    return value.map(plain);
  }
  if (value !== null && typeof value === "object") {
    const out = {};
    for (const [k, v] of Object.entries(value)) {
      out[k] = plain(v);
    }
    return out;
  }
  return value;
}

function run(item, parserName) {
  const { parse, MessageReader } = PARSERS[parserName];
  const result = { label: item.label, parser: parserName };
  try {
    if (item.encoding !== "ros2msg") {
      throw new Error(`schema encoding ${item.encoding}, not ros2msg`);
    }
    const definitions = parse(item.schema, { ros2: true });
    result.types = definitions.map((d) => d.name ?? "");
    result.root = definitions[0].definitions.filter((f) => !f.isConstant).map((f) => f.name);
    const reader = new MessageReader(definitions);
    if (item.data !== undefined) {
      const bytes = Buffer.from(item.data, "base64");
      const view = new Uint8Array(bytes.buffer, bytes.byteOffset, bytes.byteLength);
      result.decoded = plain(reader.readMessage(view));
      if (typeof reader.lastReadByteLength === "function") {
        result.byteLength = reader.lastReadByteLength(); // the CDR read, header included
      }
    }
  } catch (err) {
    result.error = String(err && err.message ? err.message : err);
  }
  return result;
}

const cases = JSON.parse(fs.readFileSync(0, "utf8"));
const results = [];
for (const item of cases) {
  for (const parserName of Object.keys(PARSERS)) {
    results.push(run(item, parserName));
  }
}
process.stdout.write(JSON.stringify(results));
