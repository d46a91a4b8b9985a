// End-to-end test of the goniod operator console in headless Chromium, against a real daemon
// with the simulated pgII. Run by tests/console_browser.rs (`cargo test`), which starts the
// daemon and passes:
//   GONIOD_URL       the daemon's base URL (http://127.0.0.1:PORT)
//   GONIOD_PID       the daemon's process id (its gonio-sim child is killed for the lost-device step)
//   SCREENSHOT_DIR   where the step screenshots go (default: <repo>/target/screenshots)
//   CHROMIUM         the browser (default /usr/bin/chromium)
//   GONIOD_TOKEN     the daemon's [api] token, if it has one: the test first shows that an
//                    action without it is refused with a clear message, then enters it
//   GONIOD_RELATIVE_SCAN  a scan imported with `--relative` (raw detector values), whose model
//                    the Results view must show in relative units (its step is skipped without)
// By hand: `node tests/browser/console.test.mjs` with the same variables.
//
// Every step checks the page at 1280x800, runs axe-core on the visible panel (no serious or
// critical violations) and fails on any console error or uncaught page error.

import { test } from "node:test";
import assert from "node:assert/strict";
import { chromium } from "playwright-core";
import { createRequire } from "node:module";
import { mkdtempSync, mkdirSync, readFileSync, readdirSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { join, dirname, resolve } from "node:path";
import { fileURLToPath } from "node:url";

const here = dirname(fileURLToPath(import.meta.url));
const require = createRequire(import.meta.url);
const AXE = require.resolve("axe-core/axe.min.js");

const BASE = process.env.GONIOD_URL;
const DAEMON_PID = Number(process.env.GONIOD_PID ?? 0);
const SHOTS = process.env.SCREENSHOT_DIR ?? resolve(here, "../../target/screenshots");
const CHROMIUM = process.env.CHROMIUM ?? "/usr/bin/chromium";
const VIEWPORT = { width: 1280, height: 800 };
const TOKEN = process.env.GONIOD_TOKEN ?? "";
const RELATIVE_SCAN = Number(process.env.GONIOD_RELATIVE_SCAN ?? 0);

// A scan the simulator measures in seconds at GONIOD_DEVICE__SPEED=1000, and a quick fit.
const WALTER_OPTIONS = '{"restarts": 2, "ttree-res": 4}';
const WARD_OPTIONS = '{"rank": 3, "resolution": 4}';

/** Process ids whose parent is `pid` (read from /proc; no pgrep needed). */
function childrenOf(pid) {
  const out = [];
  for (const name of readdirSync("/proc")) {
    if (!/^\d+$/.test(name)) continue;
    try {
      const stat = readFileSync(`/proc/${name}/stat`, "utf8");
      // Fields after the parenthesised command: state, ppid, ...
      const rest = stat.slice(stat.lastIndexOf(")") + 2).split(" ");
      if (Number(rest[1]) === pid) {
        const cmd = readFileSync(`/proc/${name}/cmdline`, "utf8");
        out.push({ pid: Number(name), cmd });
      }
    } catch {
      // The process ended while we looked.
    }
  }
  return out;
}

test("operator console end to end", { timeout: 240_000 }, async (t) => {
  assert.ok(BASE, "GONIOD_URL must name the daemon (tests/console_browser.rs sets it)");
  mkdirSync(SHOTS, { recursive: true });
  const profile = mkdtempSync(join(tmpdir(), "goniod-chromium-"));
  const downloads = mkdtempSync(join(tmpdir(), "goniod-downloads-"));
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: CHROMIUM,
    headless: true,
    args: [
      "--headless",
      "--no-sandbox",
      "--disable-gpu",
      "--disable-quic",
      "--no-first-run",
      "--disable-background-networking",
      "--disable-component-update",
      "--disable-sync",
    ],
    viewport: VIEWPORT,
    acceptDownloads: true,
    downloadsPath: downloads,
    // axe-core is injected as a script; the console's CSP (script-src 'self') would refuse it.
    bypassCSP: true,
  });
  const problems = [];
  const page = context.pages()[0] ?? (await context.newPage());
  // Chromium logs every 4xx/5xx answer as a console error ("Failed to load resource"). A step
  // that provokes one on purpose (a plan the daemon must refuse) declares it with
  // `expectHttpError`; any other console error fails the test.
  const expected = [];
  page.on("console", (m) => {
    if (m.type() !== "error") return;
    const url = m.location()?.url ?? "?";
    const i = expected.findIndex(
      (e) => url.endsWith(e.path) && m.text().includes(`status of ${e.status}`),
    );
    if (i >= 0) expected.splice(i, 1);
    else problems.push(`console.error: ${m.text()} at ${url}`);
  });
  page.on("pageerror", (e) => problems.push(`page error: ${e.message}`));
  page.on("requestfailed", (r) => {
    // A server-sent event stream closed by the test's end is not a failure of the page.
    if (!r.url().endsWith("/api/events")) problems.push(`request failed: ${r.url()} ${r.failure()?.errorText}`);
  });
  page.setDefaultTimeout(20_000);

  let shot = 0;
  async function screenshot(name) {
    shot += 1;
    const file = join(SHOTS, `${String(shot).padStart(2, "0")}-${name}.png`);
    await page.screenshot({ path: file, fullPage: false });
    return file;
  }

  /** axe-core on the page as shown: no serious or critical violations. */
  async function axe(label) {
    if (!(await page.evaluate(() => typeof window.axe !== "undefined"))) {
      await page.addScriptTag({ path: AXE });
    }
    const res = await page.evaluate(async () => {
      const r = await window.axe.run(document, { resultTypes: ["violations"] });
      return r.violations.map((v) => ({
        id: v.id,
        impact: v.impact,
        help: v.help,
        nodes: v.nodes.slice(0, 3).map((n) => n.target.join(" ")),
      }));
    });
    const bad = res.filter((v) => v.impact === "serious" || v.impact === "critical");
    assert.deepEqual(bad, [], `${label}: axe-core serious/critical violations:\n${JSON.stringify(bad, null, 2)}`);
  }

  /** The page fits the 1280x800 window: no horizontal scrolling. */
  async function fits(label) {
    const w = await page.evaluate(() => document.documentElement.scrollWidth);
    assert.ok(w <= VIEWPORT.width, `${label}: page is ${w}px wide at a ${VIEWPORT.width}px window`);
  }

  async function panel(name, tabText) {
    await page.getByRole("link", { name: tabText, exact: true }).click();
    await page.locator(`#panel-${name}`).waitFor({ state: "visible" });
  }

  // Steps build on each other: after a failure the rest are skipped, so the first error is the report.
  let failed = null;
  async function step(name, fn) {
    await t.test(name, { skip: failed ? `after the failure of: ${failed}` : false }, async () => {
      try {
        await fn();
      } catch (e) {
        failed = name;
        await screenshot("failure").catch(() => {});
        throw e;
      }
    });
  }

  function expectHttpError(status, path) {
    expected.push({ status, path });
  }

  /** Starts a `kind` job on `scan` from the Jobs form and waits (bounded) until it is done. */
  async function runJob(scan, kind, options) {
    await panel("jobs", "Jobs");
    await page.locator("#job-scan").selectOption(String(scan));
    await page.getByLabel("Model kind").selectOption(kind);
    await page.getByLabel("Options (JSON)").fill(options);
    await page.getByRole("button", { name: "Start job" }).click();
    const msg = page.locator("#job-msg", { hasText: `(${kind} on scan ${scan})` });
    await msg.waitFor();
    const jobId = Number(/Job (\d+)/.exec(await msg.innerText())?.[1]);
    await page.locator(`#job-${jobId}`).waitFor();
    await page.locator(`#job-${jobId}[data-state="done"]`).waitFor({ timeout: 180_000 });
    return page.locator(`#job-${jobId}`);
  }

  function noProblems(step) {
    assert.deepEqual(problems, [], `${step}: console errors or failed requests`);
  }

  try {
    await step("device panel shows the simulated pgII; Home works", async () => {
      await page.goto(BASE + "/");
      await assert.doesNotReject(page.locator("#device-info").getByText("pgII-sim").waitFor());
      await page.locator("#stream-badge", { hasText: "Live updates: on" }).waitFor();
      assert.match(await page.locator("#device-info").innerText(), /connected/);
      if (TOKEN) {
        // Without the token a mutating request is refused, and the page says what to do.
        expectHttpError(401, "/api/device/home");
        await page.getByRole("button", { name: "Home axes" }).click();
        await page.locator("#device-msg", { hasText: "requires an API token" }).waitFor();
        assert.deepEqual(expected, [], "the request without a token was answered with a 401");
        await page.getByLabel("API token").fill(TOKEN);
        await page.getByRole("button", { name: "Use token" }).click();
        await page.locator("#device-msg", { hasText: "API token set" }).waitFor();
      }
      await page.getByRole("button", { name: "Home axes" }).click();
      await page.locator("#device-msg", { hasText: "Homed." }).waitFor({ timeout: 60_000 });
      assert.match(await page.locator("#device-axes").innerText(), /sample theta\s+0\.00°/);
      await screenshot("device");
      await fits("device");
      await axe("device panel");
      noProblems("device");
    });

    await step("keyboard: Tab reaches the panel tabs and Enter opens one, with visible focus", async () => {
      await page.locator("body").focus();
      let found = false;
      for (let i = 0; i < 30 && !found; i++) {
        await page.keyboard.press("Tab");
        found = await page.evaluate(() => document.activeElement?.textContent?.trim() === "New scan");
      }
      assert.ok(found, "the New scan tab is not reachable with Tab");
      const outline = await page.evaluate(() => getComputedStyle(document.activeElement).outlineStyle);
      assert.notEqual(outline, "none", "the focused tab has no visible focus outline");
      await page.keyboard.press("Enter");
      await page.locator("#panel-new-scan").waitFor({ state: "visible" });
      assert.equal(await page.locator("#panel-device").isHidden(), true);
      noProblems("keyboard");
    });

    await step("a rejected plan says which field and why; Start stays disabled", async () => {
      await panel("new-scan", "New scan");
      await page.getByLabel("Material name").fill("console test sample");
      await page.getByLabel("Incident θ list (degrees)").fill("0, 90");
      await page.getByRole("button", { name: "Check plan" }).click();
      const v = page.locator(".violations");
      await v.waitFor();
      assert.match(await v.innerText(), /incident\.theta\[1\].*90 degrees is grazing/s);
      assert.match(await page.locator("#plan-msg").innerText(), /rejected/);
      assert.equal(await page.getByLabel("Incident θ list (degrees)").getAttribute("aria-invalid"), "true");
      assert.equal(await page.getByRole("button", { name: "Start scan" }).isDisabled(), true);
      await screenshot("plan-rejected");
      await fits("plan rejected");
      await axe("new scan panel, rejected plan");

      // A pasted TOML plan with a syntax error: the parser's line number comes back.
      await page.getByLabel("pasted TOML or JSON").check();
      await page.getByLabel(/Plan \(TOML or JSON/).fill("step_deg = \nhemispheres = [\"reflection\"]\n");
      expectHttpError(422, "/api/plans/parse");
      await page.getByRole("button", { name: "Check plan" }).click();
      await page.locator(".violations", { hasText: "line 1" }).waitFor();
      assert.equal(await page.getByRole("button", { name: "Start scan" }).isDisabled(), true);
      // A valid pasted TOML plan is parsed by the daemon and checked like the form's.
      await page.getByLabel(/Plan \(TOML or JSON/).fill(
        'hemispheres = ["reflection"]\npath_spacing_deg = 6.0\nstep_deg = 0.5\n[incident]\ntheta = [0.0, 30.0]\nphi = [0.0]\n',
      );
      await page.getByRole("button", { name: "Check plan" }).click();
      await page.locator("#plan-points").waitFor();
      assert.equal(await page.getByRole("button", { name: "Start scan" }).isEnabled(), true);
      await page.getByLabel("form fields").check();
      assert.equal(await page.getByRole("button", { name: "Start scan" }).isDisabled(), true, "switching input mode needs a new check");
      assert.deepEqual(expected, [], "the refused parse was answered with a 422");
      noProblems("rejected plan");
    });

    let scanId;
    await step("a valid plan shows points, ETA and bytes; Start begins the scan", async () => {
      await page.getByLabel("Incident θ list (degrees)").fill("0, 30");
      await page.getByRole("button", { name: "Check plan" }).click();
      await page.locator("#plan-points").waitFor();
      const points = Number((await page.locator("#plan-points").innerText()).replace(/,/g, ""));
      assert.ok(points > 100, `points ${points}`);
      assert.match(await page.locator("#plan-eta").innerText(), /\d+ (s|min|h)/);
      assert.match(await page.locator("#plan-bytes").innerText(), /\d (B|kB|MB)/);
      assert.equal(await page.locator(".violations").count(), 0);
      const start = page.getByRole("button", { name: "Start scan" });
      assert.equal(await start.isEnabled(), true);
      // Without a material name the form is not complete: Start waits for it.
      const material = page.getByLabel("Material name");
      const name = await material.inputValue();
      await material.fill("  ");
      assert.equal(await start.isDisabled(), true, "Start with an empty material name");
      await material.fill(name);
      assert.equal(await start.isEnabled(), true);
      await screenshot("plan-valid");
      await axe("new scan panel, valid plan");
      // Editing the plan disables Start until the next check.
      await page.getByLabel("Path spacing (degrees)").fill("6");
      assert.equal(await start.isDisabled(), true);
      await page.getByRole("button", { name: "Check plan" }).click();
      await page.locator("#plan-msg", { hasText: "valid" }).waitFor();
      await start.click();
      await page.locator("#panel-live").waitFor({ state: "visible" });
      const text = await page.locator("#plan-msg").innerText();
      scanId = Number(/Scan (\d+) queued/.exec(text)?.[1]);
      assert.ok(scanId > 0, text);
      noProblems("start scan");
    });

    await step("the live view follows the scan to done, with the hemisphere plot", async () => {
      const state = page.locator("#live-state");
      await page.waitForFunction(
        () => ["running", "done"].includes(document.querySelector("#live-state")?.textContent),
        null,
        { timeout: 60_000 },
      );
      // Mid-scan: progress moving and samples on the disk (skipped if the scan was quicker).
      try {
        await page.waitForFunction(
          () => Number(document.querySelector("#plot-disk")?.dataset.samples ?? 0) > 0,
          null,
          { timeout: 30_000 },
        );
      } catch {
        // Checked again below once done.
      }
      await screenshot("live-running");
      await page.locator("#live-state", { hasText: "done" }).waitFor({ timeout: 120_000 });
      assert.equal(await state.innerText(), "done");
      await page.waitForFunction(
        () => document.querySelector("#live-progress")?.value === 1,
        null,
        { timeout: 10_000 },
      );
      assert.match(await page.locator("#live-progress-text").innerText(), /\(100%\)/);
      // All samples of the scan reach the plot.
      const total = await (await fetch(`${BASE}/api/scans/${scanId}`)).json();
      await page.waitForFunction(
        (n) => Number(document.querySelector("#plot-disk")?.dataset.total ?? 0) > 0.9 * n,
        total.progress.done,
        { timeout: 20_000 },
      );
      assert.match(await page.locator("#plot-disk").getAttribute("aria-label"), /samples for θi/);
      // Two incident directions, one block each, listed for the plot.
      assert.equal(await page.locator("#plot-block option").count(), 3);
      await page.locator("#live-no-interruptions, #live-interruption-table").first().waitFor();
      assert.equal(await page.getByRole("button", { name: "Pause" }).isDisabled(), true);
      await screenshot("live-done");
      await fits("live");
      await axe("live scan panel");
      noProblems("live");
    });

    let modelId;
    await step("a Walter job started from the Jobs panel runs to done", async () => {
      // A misspelt option is refused with its field path before anything is queued.
      await panel("jobs", "Jobs");
      await page.locator("#job-scan").selectOption(String(scanId));
      await page.getByLabel("Model kind").selectOption("walter");
      await page.getByLabel("Options (JSON)").fill('{"restart": 3}');
      expectHttpError(422, "/api/jobs");
      await page.getByRole("button", { name: "Start job" }).click();
      await page.locator("#job-msg", { hasText: "not started" }).waitFor();
      assert.match(await page.locator("#job-msg").innerText(), /options/);
      assert.equal(await page.getByLabel("Options (JSON)").getAttribute("aria-invalid"), "true");
      assert.equal(await page.locator("#job-table tbody tr[data-state]").count(), 0, "nothing queued");
      assert.deepEqual(expected, [], "the refused job was answered with a 422");
      const row = await runJob(scanId, "walter", WALTER_OPTIONS);
      const open = row.getByRole("button", { name: /Open model/ });
      modelId = Number(await open.getAttribute("data-model"));
      assert.ok(modelId > 0);
      await screenshot("jobs-done");
      await fits("jobs");
      await axe("jobs panel");
      await open.click();
      noProblems("jobs");
    });

    await step("the result shows parameters, metrics, storage, time; the XML downloads", async () => {
      await page.locator("#panel-results").waitFor({ state: "visible" });
      await page.locator("#h-model", { hasText: `Model ${modelId}` }).waitFor();
      const params = await page.locator("#model-params").innerText();
      assert.match(params, /alpha_r/);
      assert.doesNotMatch(await page.locator("#model-detail").innerText(), /\[object |undefined|NaN/);
      assert.match(await page.locator("#model-metrics").innerText(), /per_incident/);
      // The metadata as labelled fields, like the report.
      const facts = page.locator("#model-params table.kv").first();
      for (const label of ["Kind", "Scans", "Values in", "Model file", "Compute time", "Created"]) {
        assert.equal(await facts.locator("th", { hasText: label }).count(), 1, `field ${label}`);
      }
      assert.match(await facts.innerText(), /Walter et al\. 2007 fit/);
      assert.match(await facts.innerText(), /\d (B|kB|MB) \(/);
      await page.locator("a.pabopto").first().waitFor();
      assert.ok((await page.locator("a.pabopto").count()) >= 2, "pab-opto files of both incidences");
      await screenshot("results");
      await fits("results");
      await axe("results panel");

      const [xmlDl] = await Promise.all([page.waitForEvent("download"), page.locator("#download-xml").click()]);
      const xmlPath = join(downloads, "model.xml");
      await xmlDl.saveAs(xmlPath);
      const xml = readFileSync(xmlPath, "utf8");
      // The document element, after the declaration, comments and processing instructions.
      const root = /^(?:\s*(?:<\?[^>]*\?>|<!--[\s\S]*?-->))*\s*<([A-Za-z_][\w.:-]*)/.exec(xml)?.[1];
      assert.equal(root, "WindowElement", `downloaded XML starts: ${xml.slice(0, 200)}`);
      assert.match(xml, /<IncidentDataStructure>TensorTree3<\/IncidentDataStructure>/);

      const [pDl] = await Promise.all([page.waitForEvent("download"), page.locator("#download-params").click()]);
      const pPath = join(downloads, "PARAMS.json");
      await pDl.saveAs(pPath);
      const p = JSON.parse(readFileSync(pPath, "utf8"));
      assert.ok(typeof p === "object" && p !== null, "PARAMS.json is an object");

      const [fDl] = await Promise.all([page.waitForEvent("download"), page.locator("a.pabopto").first().click()]);
      const fPath = join(downloads, "scan.txt");
      await fDl.saveAs(fPath);
      assert.match(readFileSync(fPath, "utf8"), /^#format:/m);
      noProblems("results");
    });

    await step("a Ward job on the same scan gives a tensor-tree model with its summary", async () => {
      const row = await runJob(scanId, "ward", WARD_OPTIONS);
      await row.getByRole("button", { name: /Open model/ }).click();
      await page.locator("#h-model", { hasText: "ward fit" }).waitFor();
      assert.match(await page.locator("#model-params").innerText(), /Summary/);
      assert.doesNotMatch(await page.locator("#model-detail").innerText(), /\[object |undefined|NaN/);
      await page.locator("#download-xml").waitFor();
      assert.equal(await page.locator("#download-params").count(), 0, "a Ward model has no PARAMS.json");
      await screenshot("results-ward");
      await axe("results panel, Ward model");
      noProblems("ward");
    });

    await step("a compare job shows its candidate table and charts", async () => {
      // The comparison reports are issue 8's; a daemon without them has no compare step.
      const doc = await (await fetch(`${BASE}/api/openapi.json`)).json();
      if (!doc.paths["/api/jobs/{id}/report"]) {
        console.log("# compare step not run: this daemon has no /api/jobs/{id}/report");
        return;
      }
      // The Walter parameters (a JSON candidate) against the one XML candidate, a coarse
      // Ward tree: the XML the job keeps is far less accurate on this Walter material.
      const row = await runJob(scanId, "compare", '{"quick": true, "candidates": "walter-params,ward-tt3-g4"}');
      const jobId = Number((await row.getAttribute("id")).replace("job-", ""));
      await row.getByRole("button", { name: /Open model/ }).click();
      await page.locator("#h-model", { hasText: "comparison" }).waitFor();
      const rows = page.locator("#candidates tbody tr");
      await rows.first().waitFor();
      assert.ok((await rows.count()) >= 2, "at least two candidates");
      // The chooser's verdicts: the most accurate candidate and the one kept as the XML.
      const table = await page.locator("#candidates").innerText();
      assert.match(table, /Verdict/);
      assert.match(table, /most accurate/);
      assert.match(table, /kept as this model's XML/);
      const imgs = page.locator("#model-charts img");
      await imgs.first().waitFor();
      // Every chart decodes (an SVG that fails to load has naturalWidth 0).
      await page.waitForFunction(
        () => [...document.querySelectorAll("#model-charts img")].every((i) => i.complete && i.naturalWidth > 0),
        null,
        { timeout: 10_000 },
      );
      assert.ok((await imgs.count()) >= 3, "the comparison's charts");
      await page.locator("a.report-file").first().waitFor();
      assert.ok((await page.locator("a.report-file").count()) >= 3, "report files to download");

      // The kept-XML notice: shown exactly when the kept XML is more than twice as far off as
      // the most accurate candidate, which the report itself says is the case here.
      const report = await (await fetch(`${BASE}/api/jobs/${jobId}/report`)).json();
      const cands = report.comparison.candidates;
      const model = await (await fetch(`${BASE}/api/models/${report.model}`)).json();
      const kept = cands.find((c) => c.label === model.metrics.xml_candidate);
      const best = cands.reduce((a, c) => (c.error.rel_rms < a.error.rel_rms ? c : a));
      assert.ok(kept && best.label === "walter-params", `kept ${kept?.label}, best ${best.label}`);
      assert.ok(kept.error.rel_rms > 2 * best.error.rel_rms, `kept ${kept.error.rel_rms} vs best ${best.error.rel_rms}`);
      const notice = page.locator("#kept-notice");
      await notice.waitFor();
      assert.match(await notice.innerText(), new RegExp(`keeps ${kept.label}.*${best.label} is far more accurate`, "s"));

      // Every candidate's model file downloads from its row: the XML tree and the JSON parameters.
      const links = page.locator("#candidates a.candidate-file");
      await links.first().waitFor();
      assert.equal(await links.count(), cands.length, "one model file per candidate");
      for (const c of cands) {
        const link = page.locator(`#candidates a.candidate-file[data-label="${c.label}"]`);
        const [dl] = await Promise.all([page.waitForEvent("download"), link.click()]);
        const name = c.file.replace(/^models\//, "");
        assert.equal(dl.suggestedFilename(), name);
        const path = join(downloads, name);
        await dl.saveAs(path);
        const text = readFileSync(path, "utf8");
        if (name.endsWith(".xml")) assert.match(text, /<WindowElement/, `${name} is an LBNL XML`);
        else assert.ok(typeof JSON.parse(text) === "object", `${name} is JSON`);
      }
      assert.doesNotMatch(await page.locator("#model-detail").innerText(), /\[object |undefined|NaN/);
      await screenshot("results-compare");
      await fits("results, compare");
      await axe("results panel, comparison");
      noProblems("compare");
    });

    await step("a model of a relatively calibrated scan says relative units", async () => {
      if (!RELATIVE_SCAN) {
        console.log("# relative-units step not run: GONIOD_RELATIVE_SCAN is not set");
        return;
      }
      const row = await runJob(RELATIVE_SCAN, "walter", WALTER_OPTIONS);
      await row.getByRole("button", { name: /Open model/ }).click();
      await page.locator("#h-model", { hasText: `scan ${RELATIVE_SCAN}` }).waitFor();
      const facts = page.locator("#model-params table.kv").first();
      const values = facts.locator("tr", { has: page.locator("th", { hasText: "Values in" }) });
      assert.match(await values.innerText(), /relative units \(raw detector signal, not calibrated to 1\/sr\)/);
      assert.match(await page.locator("#relative-notice").innerText(), /relative units/);
      await screenshot("results-relative");
      await axe("results panel, relative units");
      noProblems("relative units");
    });

    await step("pause, resume and abort a second scan; the interruptions log records them", async () => {
      await panel("new-scan", "New scan");
      await page.getByLabel("Material name").fill("console pause test");
      await page.getByLabel("Incident θ list (degrees)").fill("0, 15, 30, 45, 60");
      await page.getByLabel("Path spacing (degrees)").fill("2");
      await page.getByLabel("Step along a path (degrees)").fill("0.1");
      await page.getByRole("button", { name: "Check plan" }).click();
      await page.locator("#plan-msg", { hasText: "valid" }).waitFor();
      await page.getByRole("button", { name: "Start scan" }).click();
      await page.locator("#panel-live").waitFor({ state: "visible" });
      const id = Number(/Scan (\d+) queued/.exec(await page.locator("#plan-msg").innerText())?.[1]);
      await page.locator("#live-scan").locator(`option[value="${id}"]`).waitFor({ state: "attached" });
      assert.equal(await page.locator("#live-scan").inputValue(), String(id));
      const pause = page.getByRole("button", { name: "Pause" });
      await pause.waitFor();
      await page.waitForFunction(() => !document.querySelector("#live-pause").disabled, null, { timeout: 30_000 });
      await pause.click();
      await page.locator("#live-state", { hasText: /^paused$/ }).waitFor({ timeout: 30_000 });
      await page.locator("#live-interruption-table", { hasText: "paused by operator" }).waitFor();
      await screenshot("live-paused");
      await axe("live scan panel, paused");
      await page.getByRole("button", { name: "Resume" }).click();
      await page.locator("#live-state", { hasText: /^running$/ }).waitFor({ timeout: 30_000 });
      await page.getByLabel("Abort reason").fill("console test abort");
      await page.getByRole("button", { name: "Abort" }).click();
      await page.locator("#live-state", { hasText: /^aborted$/ }).waitFor({ timeout: 30_000 });
      await page.locator("#live-interruption-table", { hasText: "console test abort" }).waitFor();
      assert.equal(await page.getByRole("button", { name: "Continue" }).isEnabled(), true);
      await screenshot("live-aborted");
      noProblems("pause/resume/abort");
    });

    await step("a lost device is announced, and the daemon reconnects to it", async () => {
      assert.ok(DAEMON_PID > 0, "GONIOD_PID must name the daemon");
      const sims = childrenOf(DAEMON_PID).filter((c) => c.cmd.includes("gonio-sim"));
      assert.equal(sims.length, 1, `gonio-sim child of ${DAEMON_PID}: ${JSON.stringify(sims)}`);
      process.kill(sims[0].pid, "SIGKILL");
      const alert = page.getByRole("alert").filter({ hasText: "not answering" });
      await alert.waitFor({ timeout: 30_000 });
      assert.match(await page.locator("#device-badge").innerText(), /lost/);
      await screenshot("device-lost-results");
      // The daemon reconnects by itself (it starts a new simulator): the alert goes away.
      await alert.waitFor({ state: "detached", timeout: 60_000 });
      await page.locator("#device-badge", { hasText: /^Device: (?!lost)/ }).waitFor({ timeout: 30_000 });
      await panel("device", "Device");
      await screenshot("device-lost");
      await fits("device lost");
      await axe("device panel, device lost");
      noProblems("device lost");
    });
  } finally {
    if (problems.length) console.error(problems.join("\n"));
    await context.close();
    rmSync(profile, { recursive: true, force: true });
    rmSync(downloads, { recursive: true, force: true });
  }
  assert.deepEqual(problems, [], "console errors or failed requests during the test");
});
