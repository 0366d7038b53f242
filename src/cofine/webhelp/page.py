"""The web helper's single page: HTML, CSS and script inline (fully offline: nothing is fetched elsewhere).

The script reads the token from its own URL and sends it with every request; it polls ``/api/state``
about once a second (the server's heartbeat), shows the frame, the scene and the step's options as
buttons under their labels (C(t) highlighted, each with a confidence bar on a fixed scale of 0 to 1),
and posts the chosen option's index with the question's id (buttons are disabled on the first click).
An option's key answers too: its digit (0-9), or its letter in either case for steps labelled A-Z.
Closing the page leaves the question open: a page opened on the same URL shows it again. At the end
the scene is taken away and the run's summary is shown with the answers' summary the terminal prints.
"""

PAGE = """<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>cofine - help the robot</title>
<style>
body { font-family: system-ui, sans-serif; margin: 0; background: #f4f4f6; color: #222; }
header { background: #263238; color: #fff; padding: 10px 18px; display: flex; gap: 18px; align-items: center; }
header h1 { font-size: 18px; margin: 0; }
header progress { width: 180px; }
main { display: flex; flex-wrap: wrap; gap: 18px; padding: 18px; }
section { background: #fff; border-radius: 8px; padding: 14px 18px; box-shadow: 0 1px 3px #0002; }
#scene { flex: 0 0 auto; }
#scene img { width: 320px; height: 320px; image-rendering: pixelated; display: block; background: #000; }
#ask { flex: 1 1 380px; min-width: 340px; }
pre { font-size: 13px; line-height: 1.15; margin: 8px 0; }
.mission { font-size: 18px; font-weight: 600; margin: 4px 0 10px; }
.meta { color: #555; margin: 2px 0; }
button.opt { display: flex; justify-content: space-between; align-items: center; gap: 12px; width: 100%;
  margin: 6px 0; padding: 10px 12px; font-size: 16px; border-radius: 6px; border: 1px solid #999;
  background: #fafafa; cursor: pointer; text-align: left; }
button.opt .key { display: inline-block; min-width: 1.4em; padding: 0 4px; margin-right: 6px; text-align: center;
  font-family: ui-monospace, monospace; border: 1px solid #777; border-radius: 4px; background: #fff; }
button.opt .conf { display: flex; align-items: center; gap: 8px; font-variant-numeric: tabular-nums; }
button.opt.in-set { border: 2px solid #1565c0; background: #e3f2fd; font-weight: 600; }
button.opt:disabled { opacity: .5; cursor: default; }
button.opt.pressed { outline: 3px solid #ef6c00; opacity: 1; }
button.halt { margin-top: 12px; padding: 8px 12px; background: #ffebee; border: 1px solid #c62828; border-radius: 6px; }
/* the confidence bar: a fixed track for g = 0..1, filled to g, so that bars compare across options */
.track { display: inline-block; width: 160px; height: 12px; background: #dde3e8; border-radius: 6px; overflow: hidden; }
.bar { display: block; height: 100%; background: #1565c0; }
button.opt:not(.in-set) .bar { background: #78909c; }
.keys { color: #555; font-size: 14px; }
#answers { font-size: 15px; line-height: 1.4; }
#status { font-style: italic; color: #555; }
table { border-collapse: collapse; }
td, th { padding: 3px 10px; border-bottom: 1px solid #ddd; text-align: left; }
.success { color: #2e7d32; font-weight: 600; } .fail { color: #c62828; font-weight: 600; }
</style>
</head>
<body>
<header><h1>cofine - help the robot</h1>
  <span id="progress-text">connecting...</span><progress id="progress" value="0" max="1"></progress>
  <span id="status"></span></header>
<main>
  <section id="scene"><img id="frame" alt="the robot's view of the grid">
    <div class="meta" id="frame-caption">the scene appears with the first question</div>
    <pre id="grid"></pre><div id="legend" class="meta"></div></section>
  <section id="ask">
    <div id="question" hidden>
      <div class="meta" id="where"></div>
      <div class="mission" id="mission"></div>
      <div class="meta" id="robot"></div>
      <div class="meta" id="history"></div>
      <pre id="prompt" hidden></pre>
      <p><b>The planner is not sure.</b> Its prediction set C(t) is highlighted; pick the right action.</p>
      <p class="keys" id="keys"></p>
      <div id="members"></div>
      <details id="others-box"><summary>other actions (outside the set)</summary><div id="others"></div></details>
      <button class="halt" id="halt" data-action="none">none of these: stop the robot (this episode only)</button>
    </div>
    <div id="waiting"></div>
    <div id="summary" hidden></div>
    <h3>Episodes</h3>
    <table id="episodes"><thead><tr><th>#</th><th>seed</th><th>outcome</th><th>steps</th><th>help</th></tr></thead>
      <tbody></tbody></table>
  </section>
</main>
<script>
"use strict";
const TOKEN = new URLSearchParams(location.search).get("token") || "";
const q = (id) => document.getElementById(id);
let current = null, lastShown = null, finished = false, shown = [];

function api(path, opts) {
  const sep = path.includes("?") ? "&" : "?";
  return fetch(path + sep + "token=" + encodeURIComponent(TOKEN), Object.assign({cache: "no-store"}, opts || {}));
}

function optionButton(o) {
  const b = document.createElement("button");
  b.className = "opt" + (o.in_set ? " in-set" : "");
  b.dataset.action = String(o.action);
  b.dataset.inSet = String(o.in_set);
  b.setAttribute("aria-keyshortcuts", o.label);
  const label = document.createElement("span");
  const key = document.createElement("span");
  key.className = "key"; key.textContent = o.label;
  label.append((o.in_set ? "\\u2605 " : ""), key, o.name);
  const conf = document.createElement("span");
  conf.className = "conf";
  const track = document.createElement("span");
  track.className = "track"; track.title = "confidence g = " + o.confidence.toFixed(3) + " of 1";
  const bar = document.createElement("span");
  bar.className = "bar"; bar.style.width = (100 * Math.min(1, Math.max(0, o.confidence))).toFixed(1) + "%";
  track.appendChild(bar);
  conf.append(track, o.confidence.toFixed(2));
  b.append(label, conf);
  b.addEventListener("click", () => send(o.action));
  return b;
}

function showQuestion(qs) {
  current = qs.id;
  q("scene").hidden = !qs.has_frame && !qs.grid;  // a task without a scene: its prompt is shown instead
  if (qs.has_frame) q("frame").src = "/api/frame/" + qs.id + "?token=" + encodeURIComponent(TOKEN);
  else q("frame").removeAttribute("src");
  q("frame").hidden = !qs.has_frame;
  const seed = qs.seed === null ? "" : " seed " + qs.seed;
  q("frame-caption").textContent = "the scene at step " + qs.step + (seed ? " (" + seed.trim() + ")" : "");
  q("grid").textContent = qs.grid || "";
  q("legend").innerHTML = "";
  for (const line of qs.legend) { const d = document.createElement("div"); d.textContent = line; q("legend").appendChild(d); }
  q("where").textContent = "step " + qs.step + (qs.env_id || seed ? "  -  " + (qs.env_id || "") + seed : "");
  q("mission").textContent = qs.mission;
  q("robot").textContent = qs.position ? ("robot at column " + qs.position[0] + ", row " + qs.position[1] +
    ", facing " + qs.heading + "; carrying " + (qs.carrying || "nothing")) : "";
  q("prompt").textContent = qs.prompt || ""; q("prompt").hidden = !qs.prompt;  // a task without a scene
  q("history").textContent = "actions so far (" + qs.history.length + "): " + (qs.history.join(", ") || "none yet");
  q("members").innerHTML = ""; q("others").innerHTML = "";
  for (const o of qs.options) (o.in_set ? q("members") : q("others")).appendChild(optionButton(o));
  shown = qs.options;
  const labels = qs.options.map((o) => o.label).sort();
  q("keys").textContent = "Keys: press an option's " + (/[0-9]/.test(labels[0]) ? "number" : "letter") +
    " (" + labels[0] + "-" + labels[labels.length - 1] + ") to choose it, outside the set too.";
  q("others-box").hidden = !qs.options.some((o) => !o.in_set);
  q("others-box").open = false;  // each question starts with only C(t) in view
  q("halt").disabled = false;
  q("question").hidden = false; q("waiting").textContent = "";
}

async function send(action) {
  if (current === null) return;
  const id = current;
  current = null;  // a second click before the next question is a no-op here, and refused by the server
  for (const b of document.querySelectorAll("#question button")) b.disabled = true;
  q("status").textContent = "answer sent";
  try {
    const r = await api("/api/answer", {method: "POST", headers: {"Content-Type": "application/json"},
      body: JSON.stringify({question: id, action: action})});
    if (!r.ok) q("status").textContent = "answer not applied: " + ((await r.json()).reason || r.status);
  } catch (e) {
    q("status").textContent = "the server is not answering (stopped?)";
  }
}

function render(s) {
  q("progress").max = s.n_episodes; q("progress").value = s.episodes_done;
  q("progress-text").textContent = s.status === "finished" ? ("all " + s.n_episodes + " episode(s) done")
    : ("episode " + s.episode + " of " + s.n_episodes);
  const body = q("episodes").querySelector("tbody");
  body.innerHTML = "";
  s.episodes.forEach((e, i) => {
    const tr = document.createElement("tr");
    for (const v of [i + 1, e.seed, e.outcome, e.steps, e.help]) { const td = document.createElement("td"); td.textContent = v; tr.appendChild(td); }
    tr.children[2].className = e.success ? "success" : "fail";
    body.appendChild(tr);
  });
  if (s.status === "asking" && s.question) {
    if (s.question.id !== lastShown) { lastShown = s.question.id; showQuestion(s.question); }
    if (current !== null) q("status").textContent = "waiting for your answer";
  } else {
    q("question").hidden = true; current = null;
    q("status").textContent = s.status === "finished" ? "finished" : "the robot is acting" + (s.step ? " (step " + s.step + ")" : "");
    if (s.status !== "finished") q("waiting").textContent = "The robot is acting on its own; the next question will appear here.";
  }
  if (s.status === "finished" && s.summary) {
    finished = true;
    const m = s.summary;
    const el = q("summary");
    el.hidden = false; q("waiting").textContent = "";
    q("scene").hidden = true; q("frame").removeAttribute("src");  // the last question's scene is stale now
    el.innerHTML = "<h2>Run summary</h2>";
    const lines = [
      "episodes: " + m.n_episodes + ", success " + (100 * m.success_rate).toFixed(1) + "%",
      "help rate: " + (100 * m.help_rate).toFixed(1) + "% of " + m.n_steps + " steps",
      "mean set size: " + m.set_size.toFixed(3),
      "outcomes: " + Object.entries(m.outcomes).map(([k, v]) => k + " " + v).join(", "),
    ];
    for (const l of lines) { const p = document.createElement("p"); p.textContent = l; el.appendChild(p); }
    if (m.answers && m.answers.length) {  // the interventions summary, as the terminal prints it
      const h = document.createElement("h3"); h.textContent = "Your answers"; el.appendChild(h);
      const pre = document.createElement("pre"); pre.id = "answers"; pre.textContent = m.answers.join("\\n");
      el.appendChild(pre);
    }
    const bye = document.createElement("p"); bye.textContent = "You may close this page."; el.appendChild(bye);
  }
}

async function poll() {
  if (finished) return;
  try {
    const r = await api("/api/state");
    if (r.ok) render(await r.json());
    else q("status").textContent = "the server refused the request (" + r.status + "): check the URL's token";
  } catch (e) {
    q("status").textContent = "the server is not answering (stopped?)";
  }
  if (!finished) setTimeout(poll, 700);
}

q("halt").addEventListener("click", () => send(null));
// an option's key answers, as in annotation tools: its digit, or its letter in either case
document.addEventListener("keydown", (ev) => {
  if (current === null || ev.ctrlKey || ev.metaKey || ev.altKey || ev.repeat || ev.key.length !== 1) return;
  const o = shown.find((x) => x.label === ev.key.toUpperCase());
  if (!o) return;
  ev.preventDefault();
  const b = document.querySelector('#question button.opt[data-action="' + o.action + '"]');
  if (b) b.classList.add("pressed");
  send(o.action);
});
poll();
</script>
</body>
</html>
"""
