// Validates a GLB with the Khronos glTF validator (npm package `gltf-validator`) and prints
// the issue counts and the first messages as JSON. Usage: node gltf_validate.js FILE.glb
const validator = require('gltf-validator');
const fs = require('fs');

const data = new Uint8Array(fs.readFileSync(process.argv[2]));
validator
  .validateBytes(data)
  .then((r) => {
    const i = r.issues;
    console.log(JSON.stringify({
      errors: i.numErrors,
      warnings: i.numWarnings,
      infos: i.numInfos,
      hints: i.numHints,
      messages: i.messages.slice(0, 20),
    }));
  })
  .catch((e) => {
    console.error(String(e));
    process.exit(2);
  });
