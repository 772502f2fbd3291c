// varstudy serve: re-fetch the page's live parts every data-poll-ms, without a reload.
// Fragments are HTML the server escaped; curves and traces are JSON drawn with Plotly.
"use strict";
(function () {
  const body = document.body;
  const poll = Math.min(Number(body.dataset.pollMs) || 3000, 5000);
  const live = document.getElementById("live");
  let lastMark = null;

  async function text(url) {
    const response = await fetch(url, {cache: "no-store", credentials: "same-origin"});
    const content = await response.text();
    if (!response.ok && response.status !== 404) throw new Error(content);
    return content;
  }

  async function refresh(element) {
    element.innerHTML = await text(element.dataset.fragment);
  }

  function mark() {  // what changes when a run changes: the progress numbers
    const progress = document.getElementById("progress") || document.getElementById("run-state")
      || document.getElementById("studies");
    return progress ? progress.textContent : "";
  }

  function lines(title, traces, div, yTitle) {
    const layout = {title: {text: title, font: {size: 14}}, margin: {t: 36, r: 10, b: 40, l: 56},
      xaxis: {title: {text: "frame"}}, yaxis: {title: {text: yTitle}}, legend: {font: {size: 10}},
      uirevision: title};
    window.Plotly.react(div, traces, layout, {displaylogo: false, responsive: true});
  }

  const PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
    "#7f7f7f", "#bcbd22", "#17becf"];

  function fade(color, alpha) {
    const n = parseInt(color.slice(1), 16);
    return `rgba(${(n >> 16) & 255},${(n >> 8) & 255},${n & 255},${alpha})`;
  }

  function seedLines(m) {  // every run of a method as one trace: its returns at m.frames, a gap between runs
    const x = [], y = [], text = [];
    m.seed_returns.forEach((returns, i) => {
      returns.forEach((value, j) => { x.push(m.frames[j]); y.push(value); text.push("seed " + m.seeds[i]); });
      x.push(null); y.push(null); text.push(null);
    });
    return {x, y, text};
  }

  let curvesPending = false;

  async function drawCurves(element) {
    const data = JSON.parse(await text(element.dataset.curves));
    if (data.error) { element.innerHTML = ""; element.textContent = data.error; return; }
    curvesPending = Boolean(data.pending);
    if (!data.tasks.length) {
      element.innerHTML = `<p class="c">${data.pending ? "computing the curves ..." : "no evaluation yet"}</p>`;
      return;
    }
    const methods = [...new Set(data.tasks.flatMap(t => t.methods.map(m => m.method)))].sort();
    for (const task of data.tasks) {
      const id = "curve-" + task.task.replace(/[^A-Za-z0-9_-]/g, "_");
      let div = document.getElementById(id);
      if (!div) {
        div = document.createElement("div");
        div.id = id;
        div.className = "curve";
        div.dataset.task = task.task;
        element.querySelectorAll("p.c").forEach(p => p.remove());
        element.appendChild(div);
      }
      const traces = [];
      for (const m of task.methods) {
        const color = PALETTE[methods.indexOf(m.method) % PALETTE.length];
        const seeds = seedLines(m);
        traces.push({x: seeds.x, y: seeds.y, text: seeds.text, mode: "lines", name: m.method + " runs",
          legendgroup: m.method, showlegend: false, line: {color: fade(color, 0.35), width: 1},
          hoverinfo: "text+y", connectgaps: false});
        traces.push({x: m.frames, y: m.low, mode: "lines", line: {width: 0}, legendgroup: m.method,
          showlegend: false, hoverinfo: "skip"});
        traces.push({x: m.frames, y: m.high, mode: "lines", line: {width: 0}, fill: "tonexty",
          fillcolor: fade(color, 0.2), legendgroup: m.method, showlegend: false, hoverinfo: "skip"});
        traces.push({x: m.frames, y: m.mean, mode: "lines+markers", name: `${m.method} (${m.runs} runs)`,
          legendgroup: m.method, line: {color: color, width: 3}, marker: {size: 4}});
      }
      lines(task.task, traces, div, "return");
      div.dataset.points = String(task.methods.reduce((n, m) => n + m.frames.length, 0));
    }
  }

  async function drawRun(curve) {
    const data = JSON.parse(await text(curve.dataset.run));
    if (data.error) { curve.textContent = data.error; return; }
    lines("evaluation return", [{x: data.curve.frames, y: data.curve.returns, mode: "lines+markers",
      name: "mean over episodes"}], curve, "return");
    curve.dataset.points = String(data.curve.frames.length);
    const traces = document.getElementById("traces");
    const names = Object.keys(data.traces);
    document.getElementById("traces-note").textContent = names.length ? ""
      : "no traces yet (a run's traces show once its attempt completes)";
    for (const name of names) {
      let div = document.getElementById("trace-" + name);
      if (!div) {
        div = document.createElement("div");
        div.id = "trace-" + name;
        traces.appendChild(div);
      }
      const t = data.traces[name];
      lines(t.label, [{x: t.frames, y: t.values, mode: "lines", name: t.label}], div, t.label);
    }
  }

  async function tick(first) {
    try {
      for (const element of document.querySelectorAll("[data-fragment][data-live]")) await refresh(element);
      if (body.dataset.page === "studies") await refresh(document.getElementById("studies"));
      const now = mark();
      const changed = now !== lastMark;
      lastMark = now;
      for (const element of document.querySelectorAll("[data-fragment]:not([data-live])")) {
        // a slow part still being built on the server is asked for again at every poll
        if (element.id !== "studies" && (first || changed || element.querySelector("[data-pending]"))) {
          await refresh(element);
        }
      }
      const curves = document.getElementById("curves");
      if (curves && window.Plotly && (first || changed || curvesPending)) await drawCurves(curves);
      if (first || changed) {
        const run = document.getElementById("curve");
        if (run && window.Plotly) await drawRun(run);
      }
      live.classList.remove("stale");
      live.textContent = "live: " + new Date().toLocaleTimeString();
    } catch (error) {
      live.classList.add("stale");
      live.textContent = "not updated: " + error.message.slice(0, 200);
    }
  }

  tick(true).finally(() => setInterval(() => tick(false), poll));
})();
