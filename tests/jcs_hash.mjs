// A second, independent implementation of lfdlog's canonical rule 2 (RFC 8785 with
// integers beyond 2**53 stored as decimal strings), in Node.js with its standard
// library only. Reads stored events, one JSON object per line, on stdin; prints one
// JSON line per event: {"seq", "stored", "computed", "chain"} where "computed" is the
// sha256 (hex) of the event without "hash", and "chain" says whether its prev_hash is
// the stored hash of the line before (the genesis hash for the first line).
import { createHash } from "node:crypto";
import { createInterface } from "node:readline";

// RFC 8785: keys sorted by UTF-16 code units (JavaScript's default sort), no
// whitespace, strings and numbers exactly as JSON.stringify writes them.
function canonical(value) {
  if (value === null || typeof value !== "object") return JSON.stringify(value);
  if (Array.isArray(value)) return "[" + value.map(canonical).join(",") + "]";
  const keys = Object.keys(value).sort();
  return "{" + keys.map((k) => JSON.stringify(k) + ":" + canonical(value[k])).join(",") + "}";
}

let prev = "0".repeat(64);
const lines = createInterface({ input: process.stdin, crlfDelay: Infinity });
for await (const line of lines) {
  if (!line.trim()) continue;
  const event = JSON.parse(line);
  const stored = event.hash;
  delete event.hash;
  const computed = createHash("sha256").update(canonical(event), "utf8").digest("hex");
  process.stdout.write(JSON.stringify({ seq: event.seq, stored, computed, chain: event.prev_hash === prev }) + "\n");
  prev = stored;
}
