// Open a served Rerun web viewer in headless chromium with the WebGL renderer and save a
// screenshot of it every few seconds, until killed or the time given is over.
//
// usage: node screenshot.mjs URL OUT.png [SECONDS] [CHROMIUM]
// After each screenshot, one line on stdout: {"shot": n, "webgl": bool, "errors": [...]}
// (the caller reads the picture and ends it when the view is complete). Exit 1 with one line
// on stderr when the page cannot be opened.
import puppeteer from "puppeteer-core";

const [url, out, seconds = "240", executable = "/usr/bin/chromium"] = process.argv.slice(2);
if (!url || !out) {
  console.error("usage: node screenshot.mjs URL OUT.png [SECONDS] [CHROMIUM]");
  process.exit(2);
}
const EVERY = 2000; // [ms] between screenshots
const errors = [];
let browser;
try {
  browser = await puppeteer.launch({
    executablePath: executable,
    headless: true,
    args: [
      "--no-sandbox",
      "--use-angle=swiftshader",
      "--enable-unsafe-swiftshader",
      "--ignore-gpu-blocklist",
      "--window-size=1600,900",
    ],
    defaultViewport: { width: 1600, height: 900 },
  });
  const page = await browser.newPage();
  page.on("pageerror", (e) => errors.push(String(e.message).slice(0, 300)));
  page.on("console", (m) => {
    if (m.type() === "error") errors.push(m.text().slice(0, 300));
  });
  await page.goto(url, { waitUntil: "load", timeout: 60000 });
  await page.waitForSelector("canvas", { timeout: 60000 });
  const webgl = await page.evaluate(() => {
    const c = document.createElement("canvas");
    return !!c.getContext("webgl2");
  });
  const end = Date.now() + Number(seconds) * 1000;
  for (let shot = 1; Date.now() < end; shot++) {
    await new Promise((r) => setTimeout(r, EVERY));
    await page.screenshot({ path: `${out}.part.png` });
    const { renameSync } = await import("node:fs");
    renameSync(`${out}.part.png`, out); // the reader never sees half a file
    console.log(JSON.stringify({ shot, webgl, errors }));
  }
} catch (e) {
  console.error(`screenshot: ${String(e.message).split("\n")[0]}`);
  process.exitCode = 1;
} finally {
  if (browser) await browser.close();
}
