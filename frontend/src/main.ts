// The console's entry point: the header (health, the viser panels' link, the stage picker
// and its stop button) and a hash router that shows one page at a time. Each page is a
// module under pages/ whose render function returns its clean-up (sockets, plots, timers).

import { get } from "./api";
import { errorBox, h, showError } from "./dom";
import { onEventsConnection } from "./events";
import { renderIdentification, renderTracking } from "./pages/launch";
import { renderModels } from "./pages/models";
import { renderRun } from "./pages/run";
import { renderRuns } from "./pages/runs";
import { renderSignals } from "./pages/signals";
import { renderStages } from "./pages/stages";
import { mountStagebar } from "./stagebar";
import type { Health } from "./types";

type Render = (root: HTMLElement, query: URLSearchParams, match: RegExpMatchArray) => Promise<() => void>;

const ROUTES: [RegExp, string, Render][] = [
  [/^\/signals$/, "signals", (root) => renderSignals(root)],
  [/^\/runs$/, "runs", (root) => renderRuns(root)],
  [/^\/runs\/([^/]+)$/, "run", (root, _, match) => renderRun(root, decodeURIComponent(match[1]))],
  [/^\/models$/, "models", (root, query) => renderModels(root, query)],
  [/^\/stages$/, "stages", (root) => renderStages(root)],
  [/^\/launch\/identification$/, "identification", (root) => renderIdentification(root)],
  [/^\/launch\/tracking$/, "tracking", (root) => renderTracking(root)],
];

let cleanup: () => void = () => undefined;
let generation = 0;

async function route(): Promise<void> {
  const hash = location.hash.replace(/^#/, "") || "/runs";
  const [path, search = ""] = hash.split("?");
  const page = document.getElementById("page") as HTMLElement;
  cleanup();
  cleanup = () => undefined;
  const mine = ++generation;
  delete page.dataset.ready;
  page.replaceChildren();
  const found = ROUTES.map(([pattern, name, render]) => ({ match: path.match(pattern), name, render })).find((r) => r.match);
  document.querySelectorAll("#nav a").forEach((a) => a.classList.toggle("active", a.getAttribute("href") === `#${path}`));
  if (!found) {
    page.append(h("h1", {}, "Not found"), h("p", {}, `No page ${path}. `, h("a", { href: "#/runs" }, "Runs")));
    return;
  }
  page.dataset.page = found.name;
  try {
    const done = await found.render(page, new URLSearchParams(search), found.match as RegExpMatchArray);
    if (mine === generation) cleanup = done;
    else done(); // the person moved on while this page loaded
  } catch (error) {
    if (mine !== generation) return;
    const box = errorBox();
    page.append(box);
    showError(box, error);
  }
  if (mine === generation) page.dataset.ready = found.name;
}

async function mountHeader(): Promise<void> {
  const header = document.getElementById("header") as HTMLElement;
  const stagebar = document.getElementById("stagebar") as HTMLElement;
  const banner = document.getElementById("banner") as HTMLElement;
  const status = h("span", { id: "backend-status", class: "muted" });
  const events = h("span", { id: "events-status", class: "dot", title: "live updates (/api/events)" });
  header.insertBefore(h("span", { class: "meta" }, status, events), stagebar);
  mountStagebar(stagebar, banner);
  onEventsConnection((connected) => {
    events.classList.toggle("on", connected);
    events.title = connected ? "live updates: connected" : "live updates: reconnecting";
  });
  try {
    const health = await get<Health>("/api/health");
    status.textContent = `v${health.version}`;
    if (health.panels_url) {
      header.insertBefore(h("a", { id: "panels-link", href: health.panels_url, target: "_blank", rel: "noopener" }, "3D panels ↗"), stagebar);
    }
  } catch (error) {
    const box = errorBox();
    banner.append(box);
    showError(box, error);
  }
}

window.addEventListener("hashchange", () => void route());
void mountHeader();
void route();
