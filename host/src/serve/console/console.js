// The console of `lightplanner serve`: the robot, a task box, the running task live (reasoning
// as it streams, actions and outcomes, the camera picture of each detection, approvals, stop),
// the packs and their reloads, past tasks. Every request goes through `api`, which adds the
// token when the server asked for one; the token lives in this page's memory only. Streams are
// read with fetch (EventSource cannot send the header). All server text is set as textContent.
"use strict";

let token = null;
let following = null; // the task id whose stream is shown
let followToken = 0; // bumped to abandon a stream that is no longer shown
let current = null; // the step card tokens go to
const stepCards = new Map();

const $ = (id) => document.getElementById(id);

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (key === "class") node.className = value;
    else if (key === "text") node.textContent = value;
    else node.setAttribute(key, value);
  }
  for (const child of children) node.append(child);
  return node;
}

async function api(method, path, body) {
  const headers = {};
  if (token) headers.Authorization = "Bearer " + token;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  return fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
}

async function json(method, path, body) {
  const response = await api(method, path, body);
  const data = await response.json().catch(() => ({}));
  if (!response.ok) {
    const error = new Error(data.error || response.statusText);
    error.status = response.status;
    throw error;
  }
  return data;
}

async function connect() {
  try {
    const info = await json("GET", "/console/info");
    $("login").hidden = true;
    $("console").hidden = false;
    $("connection").textContent = "connected";
    showInfo(info);
    await Promise.all([showPacks(), showHistory()]);
    // Packs on disk reload while no task runs too: look again now and then.
    if (!window.packPoll) window.packPoll = setInterval(() => showPacks().catch(() => {}), 1000);
    const running = (await json("GET", "/tasks")).find((t) => t.state === "running" || t.state === "queued");
    if (running) follow(running.id, running.task);
  } catch (error) {
    if (error.status === 401) {
      $("console").hidden = true;
      $("login").hidden = false;
      $("connection").textContent = "needs a token";
      $("login-error").textContent = token ? "wrong token" : "";
      token = null;
    } else {
      $("connection").textContent = "error: " + error.message;
    }
  }
}

function showInfo(info) {
  $("robot-name").textContent = info.robot;
  $("robot-description").textContent = info.description || "";
  $("grants").textContent = info.grants.join(", ");
  const fill = (select, values, chosen) => {
    select.replaceChildren(...select.querySelectorAll("option[value='']"));
    for (const value of values) {
      const option = el("option", { value, text: value });
      if (value === chosen) option.selected = true;
      select.append(option);
    }
  };
  fill($("task-name"), info.tasks);
  fill($("scene"), info.scenes, info.scene);
  fill($("model"), info.models, info.models[0]);
  const skills = $("skills");
  skills.replaceChildren();
  for (const tool of info.skills) {
    const f = tool.function;
    skills.append(el("details", {}, el("summary", { text: f.name }), el("p", { class: "muted", text: f.description }),
      el("pre", { text: JSON.stringify(f.parameters, null, 2) })));
  }
}

async function showPacks() {
  const list = await json("GET", "/packs");
  const packs = $("packs");
  packs.replaceChildren();
  for (const pack of list.packs) {
    const c = pack.current;
    const row = el("div", { class: "pack" },
      el("strong", { text: `${pack.name}@${c.version}` }), " ",
      el("code", { title: "component sha256", text: c.component_sha256.slice(0, 12) }),
      el("div", { class: "muted", text: pack.location }));
    for (const v of pack.versions) {
      if (v.component_sha256 === c.component_sha256 && v.version === c.version) continue;
      const use = el("button", { text: `use ${v.version} (${v.component_sha256.slice(0, 8)})` });
      use.onclick = () => packAction("/packs/use", { name: pack.name, version: v.component_sha256.slice(0, 12) });
      row.append(use);
    }
    const back = el("button", { text: "rollback" });
    back.onclick = () => packAction("/packs/rollback", { name: pack.name });
    row.append(back);
    packs.append(row);
  }
  const log = $("reload-log");
  log.replaceChildren();
  for (const entry of list.log) {
    const what = [entry.status, entry.pack || entry.profile, entry.version, (entry.packs || []).join(", "),
      (entry.problems || []).join("; ")].filter(Boolean).join(" ");
    log.append(el("li", { text: what || JSON.stringify(entry) }));
  }
}

async function packAction(path, body) {
  try {
    await json("POST", path, body);
  } catch (error) {
    alert(error.message);
  }
  showPacks();
}

async function showHistory() {
  const tasks = await json("GET", "/tasks");
  const body = $("history").querySelector("tbody");
  body.replaceChildren();
  for (const t of tasks.slice().reverse()) {
    const s = t.summary;
    const result = s ? el("span", { class: s.success ? "success" : "failure", text: s.success ? "goal reached" : `not reached (${s.end})` })
      : el("span", { class: "muted", text: t.error || "" });
    const view = el("button", { text: "show" });
    view.onclick = () => follow(t.id, t.task);
    const download = el("button", { text: "trace" });
    download.onclick = () => downloadTrace(t.id);
    body.append(el("tr", { "data-id": String(t.id) }, el("td", { text: String(t.id) }), el("td", { text: t.task }),
      el("td", { text: t.state }), el("td", {}, result), el("td", { text: s ? String(s.steps) : "" }),
      el("td", {}, view, download)));
  }
}

async function downloadTrace(id) {
  const response = await api("GET", `/tasks/${id}/trace`);
  const blob = await response.blob();
  const link = el("a", { href: URL.createObjectURL(blob), download: `task-${id}.jsonl` });
  document.body.append(link);
  link.click();
  link.remove();
}

function card(step) {
  let c = stepCards.get(step);
  if (!c) {
    c = {
      root: el("li", { class: "step", "data-step": String(step) }),
      head: el("div", { class: "head", text: `step ${step}` }),
      plan: el("div", { class: "plan" }),
      reasoning: el("div", { class: "reasoning" }),
      action: el("div", { class: "action" }),
      outcome: el("div", { class: "outcome" }),
      frame: el("div", { class: "frame" }),
      memory: el("details", {}, el("summary", { text: "memory given to the model" })),
    };
    c.root.append(c.head, c.plan, c.memory, c.reasoning, c.action, c.outcome, c.frame);
    c.plan.hidden = true;
    $("steps").append(c.root);
    stepCards.set(step, c);
  }
  return c;
}

function handle(item, id) {
  switch (item.type) {
    case "token":
      if (current) current.reasoning.textContent += item.text;
      break;
    case "event":
      handleEvent(item.event);
      break;
    case "frame": {
      showFrame(id, item.step, item.boxes);
      break;
    }
    case "approval":
      $("approval-text").textContent = `Run ${item.action.name} ${JSON.stringify(item.action.arguments)}? (declined after ${item.timeout_s} s)`;
      $("approval").hidden = false;
      $("approval").dataset.task = String(id);
      break;
    case "approved":
      $("approval").hidden = true;
      break;
    case "reload":
      showPacks();
      break;
    case "arm": {
      const where = item.home ? "the arm is home" : `the arm is at (${item.pose.x.toFixed(2)}, ${item.pose.y.toFixed(2)}, ${item.pose.z.toFixed(2)})`;
      $("holding").textContent = `${where}; the gripper holds ${item.held || "nothing"}`;
      $("holding").dataset.home = String(item.home);
      break;
    }
    case "end":
      $("approval").hidden = true;
      $("run-state").textContent = item.summary ? "done" : "error";
      showResult(item);
      showHistory();
      break;
  }
}

function handleEvent(e) {
  switch (e.event) {
    case "start":
      $("run-task").textContent = `${e.task}: ${e.instruction}`;
      $("run-state").textContent = "running";
      break;
    case "prompt": {
      current = card(e.step);
      current.memory.append(el("pre", { text: e.memory }));
      break;
    }
    case "plan": {
      const c = card(e.step);
      c.plan.hidden = false;
      c.plan.textContent = `Plan (${e.subgoals} subgoals):\n${e.text}`;
      break;
    }
    case "model_output": {
      const c = card(e.step);
      c.reasoning.textContent = e.text;
      c.time = (e.prefill_ms + e.decode_ms) / 1000;
      break;
    }
    case "action": {
      const c = card(e.step);
      if (e.action) {
        c.action.textContent = `→ ${e.action.name} ${JSON.stringify(e.action.arguments)}`;
      } else if (e.parse_error) {
        c.action.textContent = "→ no action: " + (e.parse_error.message || JSON.stringify(e.parse_error));
      }
      if (!e.valid) {
        const reasons = (e.violations || []).map((v) => `${v.pointer}: ${v.reason}`).join("; ");
        c.action.append(el("div", { class: "rejected", text: "rejected: " + (reasons || "not a valid call") }));
      }
      break;
    }
    case "outcome": {
      const c = card(e.step);
      const o = e.outcome;
      const ok = o.status === "success";
      const cause = o.cause ? ` [${o.cause}]` : "";
      const result = o.result === undefined ? "" : " " + JSON.stringify(o.result);
      c.outcome.className = "outcome " + (ok ? "ok" : "failed");
      c.outcome.textContent = `← ${o.status}${cause} ${o.feedback || ""}${result}`;
      const total = (c.time || 0) + e.times.skill_ms / 1000;
      c.head.textContent = `step ${e.step} (${total.toFixed(1)} s)`;
      break;
    }
  }
}

async function showFrame(id, step, boxes) {
  const response = await api("GET", `/tasks/${id}/frames/${step}`);
  if (!response.ok) return;
  const image = el("img", { alt: `camera at step ${step}: ${boxes} boxes`, "data-boxes": String(boxes) });
  image.src = URL.createObjectURL(await response.blob());
  card(step).frame.replaceChildren(image);
}

function showResult(item) {
  const result = $("result");
  if (item.summary) {
    const s = item.summary;
    result.replaceChildren(el("p", { class: s.success ? "success" : "failure",
      text: `${s.success ? "Goal reached" : "Goal not reached"}: ${s.end}, ${s.steps} steps, ${s.actions} actions${s.detail ? " — " + s.detail : ""}` }));
  } else {
    result.replaceChildren(el("p", { class: "failure", text: "Error: " + item.error }));
  }
}

async function follow(id, name) {
  const mine = ++followToken;
  following = id;
  current = null;
  stepCards.clear();
  $("steps").replaceChildren();
  $("result").replaceChildren();
  $("approval").hidden = true;
  $("holding").textContent = "";
  delete $("holding").dataset.home;
  $("run").hidden = false;
  $("run-id").textContent = String(id);
  $("run-task").textContent = name;
  $("run-state").textContent = "queued";
  const response = await api("GET", `/tasks/${id}/events`);
  if (!response.ok) return;
  const reader = response.body.getReader();
  const decoder = new TextDecoder();
  let buffer = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done || mine !== followToken) break;
    buffer += decoder.decode(value, { stream: true });
    let cut;
    while ((cut = buffer.indexOf("\n\n")) >= 0) {
      const chunk = buffer.slice(0, cut);
      buffer = buffer.slice(cut + 2);
      const data = chunk.split("\n").filter((l) => l.startsWith("data:")).map((l) => l.slice(5).replace(/^ /, "")).join("\n");
      if (data) handle(JSON.parse(data), id);
    }
  }
  if (mine !== followToken) reader.cancel();
}

async function submit(event) {
  event.preventDefault();
  $("submit-error").textContent = "";
  const body = { seed: Number($("seed").value) || 0, model: $("model").value, approve: $("approve").checked };
  const name = $("task-name").value;
  if (name) body.task = name;
  else {
    body.instruction = $("instruction").value.trim();
    body.scene = $("scene").value;
  }
  try {
    const { id } = await json("POST", "/tasks", body);
    follow(id, name || body.instruction);
    showHistory();
  } catch (error) {
    $("submit-error").textContent = error.message;
  }
}

async function answer(accept) {
  const id = $("approval").dataset.task;
  $("approval").hidden = true;
  try {
    await json("POST", `/tasks/${id}/approve`, { accept });
  } catch (error) {
    $("submit-error").textContent = error.message;
  }
}

window.addEventListener("DOMContentLoaded", () => {
  $("login-form").onsubmit = (event) => {
    event.preventDefault();
    token = $("token").value;
    connect();
  };
  $("submit").onsubmit = submit;
  $("approve-yes").onclick = () => answer(true);
  $("approve-no").onclick = () => answer(false);
  $("stop").onclick = () => json("POST", "/stop", {}).catch((error) => alert(error.message));
  connect();
});
