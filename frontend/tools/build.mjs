// Bundle the console into dist/ (served by the backend at /, backend/routes/console.py).
//   dist/index.html   the page (copied)
//   dist/app.js       src/main.ts and its imports, uPlot included, minified
//   dist/app.css      src/style.css with uPlot's stylesheet
// Type checking is `tsc --noEmit` (npm run typecheck); esbuild only strips the types.

import { build } from "esbuild";
import { copyFile, mkdir, rm } from "node:fs/promises";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";

const root = join(dirname(fileURLToPath(import.meta.url)), "..");
const dist = join(root, "dist");

await rm(dist, { recursive: true, force: true });
await mkdir(dist, { recursive: true });
await build({
  entryPoints: { app: join(root, "src/main.ts"), "app-style": join(root, "src/style.css") },
  outdir: dist,
  bundle: true,
  minify: true,
  sourcemap: true,
  format: "esm",
  target: ["es2022"],
  logLevel: "warning",
});
await copyFile(join(root, "src/index.html"), join(dist, "index.html"));
console.log(`console built in ${dist}`);
