// Run a MicroPython script in the WebAssembly port (32-bit small ints, like the RP2040), with
// the repository's firmware/, protocol/ and the board fakes (host/boardsim/) copied into its
// in-memory filesystem.
// node tools/mp_wasm_run.mjs ROOT SCRIPT [ARGS...]   (make test installs the runtime with npm)
import { loadMicroPython } from "@micropython/micropython-webassembly-pyscript";
import fs from "node:fs";
import path from "node:path";
const [root, script, ...args] = process.argv.slice(2);
let out = "";
const mp = await loadMicroPython({ stdout: (s) => { out += s + "\n"; process.stdout.write(s + "\n"); }, stderr: (s) => process.stderr.write(s + "\n") , heapsize: 8 * 1024 * 1024});
function copy(dir) {
  for (const e of fs.readdirSync(path.join(root, dir), { withFileTypes: true })) {
    const rel = path.join(dir, e.name);
    if (e.isDirectory()) { if (e.name === "__pycache__") continue; try { mp.FS.mkdir("/repo/" + rel); } catch {} copy(rel); }
    else if (e.name.endsWith(".py") || e.name.endsWith(".json")) mp.FS.writeFile("/repo/" + rel, fs.readFileSync(path.join(root, rel)));
  }
}
mp.FS.mkdir("/repo");
mp.FS.mkdir("/repo/host");
for (const d of ["protocol", "firmware", "host/boardsim"]) { mp.FS.mkdir("/repo/" + d); copy(d); }
const src = fs.readFileSync(script, "utf8");
try {
  mp.FS.writeFile("/repo/_argv.py", "ARGV = " + JSON.stringify([path.basename(script), "/repo", ...args]) + "\n");
  mp.runPython("import sys\nsys.path.insert(0, '/repo')\n" + src);
} catch (e) { process.stderr.write(String(e) + "\n"); process.exit(1); }
