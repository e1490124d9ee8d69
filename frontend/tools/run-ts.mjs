// Call one exported function of a console module with JSON arguments and print its JSON
// result (tests of the console's pure functions: tests/unit/test_console_functions.py).
//   node tools/run-ts.mjs src/plots/ticks.ts tickLabels '[[0.001, 0.0015, 0.002]]'
// The arguments "-" are read from stdin (long arrays).
// The module is bundled by esbuild (as the console's build does) into memory and imported.

import { build } from "esbuild";
import { dirname, join, resolve } from "node:path";
import { fileURLToPath } from "node:url";
import { readFileSync } from "node:fs";

const root = join(dirname(fileURLToPath(import.meta.url)), "..");
const [file, name, args = "[]"] = process.argv.slice(2);
const out = await build({ entryPoints: [resolve(root, file)], bundle: true, write: false, format: "esm",
  platform: "neutral", target: ["es2022"], logLevel: "error" });
const module = await import(`data:text/javascript;base64,${Buffer.from(out.outputFiles[0].text).toString("base64")}`);
if (typeof module[name] !== "function") throw new Error(`${file} exports no function ${name}`);
const given = args === "-" ? readFileSync(0, "utf8") : args;
process.stdout.write(JSON.stringify(module[name](...JSON.parse(given))));
