// Validates one glTF/GLB file with the Khronos glTF validator and prints a JSON summary.
//
// Usage: node tests/tools/validate_gltf.mjs FILE [--all]
//
// The validator package is resolved from the normal module path first, then from
// $GLTF_VALIDATOR_DIR (a folder holding node_modules/gltf-validator), then from /tmp/val
// (where `npm install gltf-validator` was run). External resources are never loaded:
// the files this project writes are self-contained GLBs.
//
// Exit status: 0 when the report has no errors, 1 when it has errors, 2 when the file or
// the validator cannot be loaded.
import { readFileSync } from "node:fs";
import { createRequire } from "node:module";
import { join } from "node:path";

function loadValidator() {
  const require = createRequire(import.meta.url);
  const candidates = ["gltf-validator"];
  if (process.env.GLTF_VALIDATOR_DIR) {
    candidates.push(join(process.env.GLTF_VALIDATOR_DIR, "node_modules", "gltf-validator"));
  }
  candidates.push("/tmp/val/node_modules/gltf-validator");
  for (const name of candidates) {
    try {
      return require(name);
    } catch {
      // Try the next location.
    }
  }
  console.error("gltf-validator not found (npm install gltf-validator, or set GLTF_VALIDATOR_DIR)");
  process.exit(2);
}

const args = process.argv.slice(2);
const file = args.find((a) => !a.startsWith("--"));
if (!file) {
  console.error("usage: node validate_gltf.mjs FILE [--all]");
  process.exit(2);
}
const showAll = args.includes("--all");

let bytes;
try {
  bytes = new Uint8Array(readFileSync(file));
} catch (err) {
  console.error(`cannot read ${file}: ${err.message}`);
  process.exit(2);
}

const validator = loadValidator();
try {
  const report = await validator.validateBytes(bytes, {
    uri: file,
    maxIssues: 1000,
    externalResourceFunction: (uri) => Promise.reject(`external resource ${uri} refused`),
  });
  const issues = report.issues;
  const summary = {
    file,
    validatorVersion: report.validatorVersion,
    numErrors: issues.numErrors,
    numWarnings: issues.numWarnings,
    numInfos: issues.numInfos,
    numHints: issues.numHints,
    // Errors are always listed; warnings and below only with --all.
    messages: issues.messages.filter((m) => showAll || m.severity === 0),
    info: report.info,
  };
  console.log(JSON.stringify(summary, null, 2));
  process.exit(issues.numErrors > 0 ? 1 : 0);
} catch (err) {
  console.error(`validator could not parse ${file}: ${err}`);
  process.exit(2);
}
