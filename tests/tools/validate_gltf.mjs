// Validate glTF/GLB files with the Khronos glTF-Validator and print one JSON report per file.
// Usage: node tests/tools/validate_gltf.mjs FILE [FILE ...]
// Output: a JSON array of {file, report} (report = the validator's own object, no timestamp).
// Exit code: 0 if every file was validated (whatever it found), 2 if the validator could not run.
import fs from "node:fs";
import path from "node:path";
import validator from "gltf-validator";

async function validate(file) {
  const data = new Uint8Array(fs.readFileSync(file));
  const report = await validator.validateBytes(data, {
    uri: path.basename(file),
    maxIssues: 0,
    writeTimestamp: false,
    // external buffers (.gltf + .bin) are resolved beside the file, so they are checked too
    externalResourceFunction: (uri) =>
      new Promise((resolve, reject) => {
        fs.readFile(path.resolve(path.dirname(file), decodeURIComponent(uri)), (err, buf) =>
          err ? reject(err.toString()) : resolve(new Uint8Array(buf)));
      }),
  });
  return { file, report };
}

const files = process.argv.slice(2);
if (files.length === 0) {
  console.error("usage: node validate_gltf.mjs FILE [FILE ...]");
  process.exit(2);
}
try {
  const reports = [];
  for (const f of files) reports.push(await validate(f));
  process.stdout.write(JSON.stringify(reports, null, 1) + "\n");
} catch (e) {
  console.error(`validator failed: ${e}`);
  process.exit(2);
}
