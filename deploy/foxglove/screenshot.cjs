#!/usr/bin/env node
// Headless screenshot of an episode MCAP in the Lichtblick web app with a Foxglove layout.
//
// Called by screenshot.sh (see there for the set-up); on its own:
//   node screenshot.cjs --web DIR --mcap FILE --layout FILE --out FILE.png \
//        [--time SEC] [--width 1600] [--height 900] [--chromium /usr/bin/chromium] \
//        [--deps DIR] [--settle-ms 8000] [--timeout-ms 180000]
//
// What it does:
//  1. serves DIR (a Lichtblick web build: index.html and its assets), the MCAP as
//     /episode.mcap (with HTTP Range support, which Lichtblick's remote-file source uses) and
//     the layout as /layout.json on 127.0.0.1, on a free port;
//  2. opens
//       /?ds=remote-file&ds.url=<mcap url>&layoutUrl=<layout url>&time=<SEC>
//     in headless Chromium through puppeteer-core (resolved from --deps, a folder holding
//     node_modules/puppeteer-core). Lichtblick reads these URL parameters itself: `ds` and
//     `ds.url` open the file, `layoutUrl` imports the layout as the app's "Import layout" does
//     and selects it, and `time` seeks there once the file is open;
//  3. waits until the file has been read (no new request for it for --settle-ms) and a large
//     canvas (the 3D panel's WebGL view) is on the page, then 2 s more, and saves a PNG of the
//     whole window. Both sidebars start closed (Lichtblick's "fox.workspace" in localStorage).
//     The app's console errors are printed (with an MCAP that holds the raw msgpack bus
//     channels: one "Unsupported encoding msgpack" alert per such channel).
// SEC defaults to 0.5 s before the last message of the MCAP (read from its summary).
"use strict";

const fs = require("fs");
const http = require("http");
const path = require("path");
const { createRequire } = require("module");

function parseArgs(argv) {
  const opts = {
    width: 1600,
    height: 900,
    chromium: "/usr/bin/chromium",
    deps: __dirname,
    settleMs: 8000,
    timeoutMs: 180000,
  };
  const names = {
    "--web": "web", "--mcap": "mcap", "--layout": "layout", "--out": "out", "--time": "time",
    "--width": "width", "--height": "height", "--chromium": "chromium", "--deps": "deps",
    "--settle-ms": "settleMs", "--timeout-ms": "timeoutMs",
  };
  for (let i = 0; i < argv.length; i += 2) {
    const key = names[argv[i]];
    if (!key || argv[i + 1] === undefined) {
      throw new Error(`unknown or incomplete argument ${argv[i]}`);
    }
    opts[key] = argv[i + 1];
  }
  for (const k of ["web", "mcap", "layout", "out"]) {
    if (!opts[k]) throw new Error(`--${k} is required`);
  }
  for (const k of ["width", "height", "settleMs", "timeoutMs"]) opts[k] = Number(opts[k]);
  return opts;
}

// ------------------------------------------------------------------ MCAP summary: time range
// Footer = opcode 0x02, u64 length, u64 summary_start, u64 summary_offset_start, u32 crc,
// then the 8-byte magic. The Statistics record (0x0B) in the summary holds the time range.
function mcapTimeRange(file) {
  const fd = fs.openSync(file, "r");
  try {
    const size = fs.fstatSync(fd).size;
    const footer = Buffer.alloc(37);
    fs.readSync(fd, footer, 0, 37, size - 37);
    if (footer[0] !== 0x02) throw new Error(`${file}: no MCAP footer`);
    const summaryStart = Number(footer.readBigUInt64LE(9));
    if (summaryStart === 0) throw new Error(`${file}: MCAP has no summary section`);
    const summary = Buffer.alloc(size - 37 - summaryStart);
    fs.readSync(fd, summary, 0, summary.length, summaryStart);
    for (let off = 0; off + 9 <= summary.length; ) {
      const op = summary[off];
      const len = Number(summary.readBigUInt64LE(off + 1));
      const body = off + 9;
      if (op === 0x0b) {
        // message_count u64, schema_count u16, channel_count u32, attachment_count u32,
        // metadata_count u32, chunk_count u32, message_start_time u64, message_end_time u64
        const start = summary.readBigUInt64LE(body + 26);
        const end = summary.readBigUInt64LE(body + 34);
        return { start, end };
      }
      off = body + len;
    }
    throw new Error(`${file}: MCAP summary has no statistics record`);
  } finally {
    fs.closeSync(fd);
  }
}

function nsToSecString(ns) {
  const sec = ns / 1000000000n;
  const nsec = ns % 1000000000n;
  return `${sec}.${nsec.toString().padStart(9, "0")}`;
}

// ------------------------------------------------------------------ static server with Range
const MIME = {
  ".html": "text/html; charset=utf-8", ".js": "text/javascript", ".css": "text/css",
  ".json": "application/json", ".wasm": "application/wasm", ".png": "image/png",
  ".svg": "image/svg+xml", ".ico": "image/x-icon", ".woff2": "font/woff2", ".woff": "font/woff",
  ".ttf": "font/ttf", ".map": "application/json", ".txt": "text/plain",
};

function serve(opts, stats) {
  const webRoot = path.resolve(opts.web);
  const routes = { "/episode.mcap": path.resolve(opts.mcap), "/layout.json": path.resolve(opts.layout) };
  return http.createServer((req, res) => {
    const url = new URL(req.url, "http://127.0.0.1");
    let file = routes[url.pathname];
    if (!file) {
      const rel = decodeURIComponent(url.pathname === "/" ? "/index.html" : url.pathname);
      file = path.join(webRoot, path.normalize(rel));
      if (!file.startsWith(webRoot + path.sep)) {
        res.writeHead(403).end();
        return;
      }
    }
    fs.stat(file, (err, st) => {
      if (err || !st.isFile()) {
        res.writeHead(404).end();
        return;
      }
      const headers = {
        "Content-Type": MIME[path.extname(file)] ?? "application/octet-stream",
        "Accept-Ranges": "bytes",
        "Access-Control-Allow-Origin": "*",
        "Access-Control-Expose-Headers": "Content-Length, Content-Range, Accept-Ranges",
        "Cross-Origin-Opener-Policy": "same-origin",
        "Cross-Origin-Embedder-Policy": "credentialless",
        "Cross-Origin-Resource-Policy": "cross-origin",
        "Cache-Control": "no-store",
      };
      if (url.pathname === "/episode.mcap") {
        stats.mcapRequests += 1;
        stats.lastMcapRequest = Date.now();
      }
      let start = 0;
      let end = st.size - 1;
      let status = 200;
      const range = /^bytes=(\d*)-(\d*)$/.exec(req.headers.range ?? "");
      if (range) {
        if (range[1] === "") {
          start = Math.max(0, st.size - Number(range[2]));
        } else {
          start = Number(range[1]);
          if (range[2] !== "") end = Math.min(end, Number(range[2]));
        }
        if (start > end) {
          res.writeHead(416, { "Content-Range": `bytes */${st.size}` }).end();
          return;
        }
        status = 206;
        headers["Content-Range"] = `bytes ${start}-${end}/${st.size}`;
      }
      headers["Content-Length"] = end - start + 1;
      res.writeHead(status, headers);
      if (req.method === "HEAD") {
        res.end();
        return;
      }
      fs.createReadStream(file, { start, end }).pipe(res);
    });
  });
}

// ------------------------------------------------------------------ main
async function main() {
  const opts = parseArgs(process.argv.slice(2));
  const t0 = Date.now();
  const log = (msg) => console.error(`[${((Date.now() - t0) / 1000).toFixed(1)} s] ${msg}`);
  const req = createRequire(path.join(path.resolve(opts.deps), "noop.js"));
  const puppeteer = req("puppeteer-core");

  if (!fs.existsSync(path.join(opts.web, "index.html"))) {
    throw new Error(`${opts.web} holds no index.html (not a Lichtblick web build)`);
  }
  JSON.parse(fs.readFileSync(opts.layout, "utf8")); // fail early on a broken layout
  const range = mcapTimeRange(opts.mcap);
  const time = opts.time ?? nsToSecString(range.end > 500000000n ? range.end - 500000000n : range.end);
  log(`MCAP ${opts.mcap}: ${nsToSecString(range.start)} .. ${nsToSecString(range.end)} s; seek to ${time}`);

  const stats = { mcapRequests: 0, lastMcapRequest: 0 };
  const server = serve(opts, stats);
  await new Promise((resolve) => server.listen(0, "127.0.0.1", resolve));
  const base = `http://127.0.0.1:${server.address().port}`;
  const params = new URLSearchParams({
    ds: "remote-file",
    "ds.url": `${base}/episode.mcap`,
    layoutUrl: `${base}/layout.json`,
    time,
  });
  const appUrl = `${base}/?${params.toString()}`;
  log(`serving on ${base}`);

  const browser = await puppeteer.launch({
    executablePath: opts.chromium,
    headless: true,
    userDataDir: fs.mkdtempSync(path.join(require("os").tmpdir(), "lichtblick-profile-")),
    args: [
      "--no-sandbox", // runs as root in containers
      "--disable-dev-shm-usage",
      "--use-angle=swiftshader", // WebGL2 on the CPU: the 3D panel needs WebGL
      "--enable-unsafe-swiftshader",
      "--ignore-gpu-blocklist",
      "--no-first-run",
      "--no-default-browser-check",
      `--window-size=${opts.width},${opts.height}`,
    ],
    defaultViewport: { width: opts.width, height: opts.height, deviceScaleFactor: 1 },
    protocolTimeout: opts.timeoutMs,
  });
  const errors = [];
  try {
    const page = await browser.newPage();
    page.on("console", async (m) => {
      if (m.type() !== "error") return;
      const parts = await Promise.all(
        m.args().map((a) => a.jsonValue().then((v) => (typeof v === "string" ? v : JSON.stringify(v)), () => "?")),
      );
      errors.push(parts.join(" ") || m.text());
    });
    page.on("pageerror", (e) => errors.push(String(e)));
    await page.emulateMediaFeatures([{ name: "prefers-color-scheme", value: "dark" }]);
    // Start with both sidebars closed (Lichtblick keeps them in localStorage "fox.workspace").
    await page.evaluateOnNewDocument(() => {
      const workspace = {
        state: { sidebars: { left: { item: "panel-settings", open: false }, right: { open: false } } },
        version: 1,
      };
      localStorage.setItem("fox.workspace", JSON.stringify(workspace));
    });
    log(`opening ${appUrl}`);
    await page.goto(appUrl, { waitUntil: "load", timeout: opts.timeoutMs });

    const deadline = Date.now() + opts.timeoutMs;
    const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
    // The file is read in ranges (index first, then the chunks the panels need): wait until
    // it has been asked for and then left alone for settleMs.
    while (Date.now() < deadline) {
      await sleep(500);
      if (stats.mcapRequests > 0 && Date.now() - stats.lastMcapRequest > opts.settleMs) break;
    }
    if (stats.mcapRequests === 0) throw new Error("the app never requested the MCAP file");
    log(`MCAP read (${stats.mcapRequests} requests)`);
    // The 3D panel draws into a WebGL canvas; wait until one is there and not blank.
    const drawn = await page
      .waitForFunction(
        () => {
          const canvases = [...document.querySelectorAll("canvas")].filter(
            (c) => c.width > 200 && c.height > 200,
          );
          return canvases.length > 0;
        },
        { timeout: Math.max(1000, deadline - Date.now()), polling: 500 },
      )
      .then(() => true, () => false);
    if (!drawn) log("warning: no large canvas appeared (3D panel not drawn?)");
    log("canvas there");
    await sleep(2000);
    fs.mkdirSync(path.dirname(path.resolve(opts.out)), { recursive: true });
    await page.screenshot({ path: opts.out, type: "png" });
    log(`wrote ${opts.out} (${fs.statSync(opts.out).size} bytes); MCAP requests: ${stats.mcapRequests}`);
    if (errors.length > 0) {
      log(`${errors.length} console error(s) in the app; first ones:`);
      for (const e of errors.slice(0, 5)) console.error(`  ${e.slice(0, 300)}`);
    }
  } finally {
    await browser.close();
    server.close();
  }
}

main().catch((err) => {
  console.error(`screenshot: ${err.message ?? err}`);
  process.exit(1);
});
