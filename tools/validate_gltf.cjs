// Validates a .glb or .gltf with the Khronos glTF validator and prints its
// issue counts and messages. Exit status 1 when it reports any error.
//
//   npm install --prefix tools gltf-validator   (once)
//   node tools/validate_gltf.cjs OUT/texture/mesh.glb
const fs = require("fs");
const path = require("path");
let validator;
try {
  validator = require("gltf-validator");
} catch (e) {
  validator = require(path.join(__dirname, "node_modules", "gltf-validator"));
}
const file = process.argv[2];
if (!file) {
  console.error("usage: node tools/validate_gltf.cjs FILE.glb");
  process.exit(2);
}
validator
  .validateBytes(new Uint8Array(fs.readFileSync(file)))
  .then((report) => {
    const i = report.issues;
    console.log(JSON.stringify({ errors: i.numErrors, warnings: i.numWarnings, infos: i.numInfos, hints: i.numHints, messages: i.messages.slice(0, 20) }, null, 1));
    process.exit(i.numErrors > 0 ? 1 : 0);
  })
  .catch((e) => {
    console.error(`${file}: ${e}`);
    process.exit(1);
  });
