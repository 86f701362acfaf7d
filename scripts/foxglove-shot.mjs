// Drives the Lichtblick web app (a local build: scripts/foxglove-screenshot.sh) in headless
// Chromium for docs/foxglove/screenshot.png: opens a Foxglove WebSocket connection to a live
// `reblend view`, imports the layout through the app's own "Import from file…" (the file
// picker answered with the layout's text), writes READY once the layout's panels have
// subscribed, and takes the picture once the file DONE appears.
// Usage: node foxglove-shot.mjs APP_URL WS_URL LAYOUT OUT_PNG READY DONE
import fs from "node:fs";
import path from "node:path";
import { createRequire } from "node:module";

const [appUrl, wsUrl, layoutPath, out, ready, done] = process.argv.slice(2);
// Playwright from the Lichtblick build's node_modules (LICHTBLICK_DIR).
const require = createRequire(path.join(process.env.LICHTBLICK_DIR, "package.json"));
const { chromium } = require("playwright");
const layout = fs.readFileSync(layoutPath, "utf8");
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM ?? "/usr/bin/chromium",
  args: ["--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"],
});
try {
  const page = await browser.newPage({ viewport: { width: 1600, height: 900 } });
  page.on("console", (m) => {
    if (m.type() === "error") console.error("console:", m.text().slice(0, 300));
  });
  await page.addInitScript((text) => {
    window.showOpenFilePicker = async () => [
      { kind: "file", name: "reblend-layout.json", getFile: async () => new File([text], "reblend-layout.json") },
    ];
  }, layout);
  await page.goto(`${appUrl}/?ds=foxglove-websocket&ds.url=${encodeURIComponent(wsUrl)}`);
  await page.getByText("Layouts", { exact: true }).click({ timeout: 30000 });
  await page.getByText("Import from file").first().click({ timeout: 10000 });
  await page.getByText("the arm (grey: measured", { exact: false }).first().waitFor({ timeout: 10000 });
  await page.keyboard.press("["); // the left sidebar closed
  await sleep(3000);
  fs.writeFileSync(ready, "");
  for (let t = 0; !fs.existsSync(done); t++) {
    if (t > 240) throw new Error("the run did not end within 120 s");
    await sleep(500);
  }
  await sleep(5000);
  await page.screenshot({ path: out });
} finally {
  await browser.close();
}
