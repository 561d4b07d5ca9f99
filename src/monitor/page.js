// pickplace training monitor: polls /api/state every 500 ms for what changed, keeps each
// run's curves (episode and average reward, Episode Q0 against V*, the evaluator's statistic,
// success rate and mean steps, epsilon, loss), draws them with uPlot, and draws the lesson's
// environment figure of the latest evaluation episode step by step on a canvas.
(function () {
  "use strict";

  const token = new URLSearchParams(location.search).get("token") || "";
  const POLL_MS = 500;
  const RETRY_MS = 2000;
  // Points per series kept in the page before it thins them to every other one.
  const CAP = 40000;
  const CHART_HEIGHT = 210;

  let seq = 0;
  let sawLive = false;
  let stopping = false;
  const runs = new Map();
  const main = document.getElementById("runs");
  const conn = document.getElementById("conn");
  const stopButton = document.getElementById("stop");
  const notice = document.getElementById("notice");
  const serverNote = document.getElementById("server-note");

  // ---- numbers ----------------------------------------------------------------------------
  function fmt(x, digits) {
    if (x === null || x === undefined || Number.isNaN(x)) return "–";
    if (digits !== undefined) return Number(x).toFixed(digits);
    const a = Math.abs(x);
    if (a !== 0 && (a < 1e-3 || a >= 1e6)) return Number(x).toExponential(2);
    return Number(x).toFixed(a >= 100 ? 1 : 3);
  }
  function pct(x) {
    return x === null || x === undefined ? "–" : (100 * x).toFixed(0) + " %";
  }
  function actionName(a) {
    if (a === 1) return "pick";
    if (a === 2) return "place";
    return "move to " + (a - 2);
  }

  // ---- the lesson's figure ----------------------------------------------------------------
  // Layout and colours as src/report/frame.rs draws plot(env): MATLAB's r b g m c y.
  const CYCLE = ["rgb(230,25,25)", "rgb(25,60,230)", "rgb(20,160,40)",
    "rgb(210,30,210)", "rgb(0,175,200)", "rgb(235,190,0)"];
  const F = { SPACING: 80, LEFT: 50, RIGHT: 20, LEGEND_W: 290, MIN_WIDTH: 800, HEIGHT: 400,
    STATUS_Y: 32, REWARD_Y: 62, COMPLETED_Y: 98, ARM_Y: 172, ARM_R: 26, HELD_R: 15,
    OBJECT_Y: 246, OBJECT_R: 16, TARGET_Y: 290, TARGET_HALF: 10, BASE_Y: 318, LABEL_Y: 344 };
  const FONT = '"DejaVu Sans", "Helvetica Neue", Arial, sans-serif';

  function trackWidth(m) { return Math.max(m * F.SPACING, F.MIN_WIDTH - F.LEFT - F.RIGHT - F.LEGEND_W); }
  function locX(m, loc) { return Math.round(F.LEFT + (loc - 0.5) * trackWidth(m) / m); }
  function colour(i) { return CYCLE[i % CYCLE.length]; }

  function text(c, s, x, y, size, ink, align) {
    c.font = size + "px " + FONT;
    c.fillStyle = ink;
    c.textAlign = align || "center";
    c.textBaseline = "middle";
    c.fillText(s, x, y);
  }
  function disc(c, x, y, r, fill) {
    c.beginPath();
    c.arc(x, y, r, 0, 2 * Math.PI);
    c.fillStyle = fill;
    c.fill();
  }
  function cross(c, x, y, half, ink, width) {
    c.strokeStyle = ink;
    c.lineWidth = width || 4;
    c.beginPath();
    c.moveTo(x - half, y - half); c.lineTo(x + half, y + half);
    c.moveTo(x - half, y + half); c.lineTo(x + half, y - half);
    c.stroke();
  }
  function object(c, x, y, r, i) {
    disc(c, x, y, r, colour(i));
    text(c, String(i + 1), x, y + 1, Math.round(r * 1.2), i % CYCLE.length >= 4 ? "#000" : "#fff");
  }

  // state = [arm_pos, arm_state, objects_pos(1..n), target_pos(1..n)], 1-based, 0 = carried.
  function drawFrame(canvas, n, m, state, reward) {
    const w = F.LEFT + trackWidth(m) + F.LEGEND_W + F.RIGHT, h = F.HEIGHT;
    const dpr = window.devicePixelRatio || 1;
    if (canvas.width !== w * dpr) { canvas.width = w * dpr; canvas.height = h * dpr; }
    const c = canvas.getContext("2d");
    c.setTransform(dpr, 0, 0, dpr, 0, 0);
    c.fillStyle = "#fff";
    c.fillRect(0, 0, w, h);
    const arm = state[0], held = state[1];
    const objects = state.slice(2, 2 + n), targets = state.slice(2 + n, 2 + 2 * n);
    const track = trackWidth(m), centre = F.LEFT + track / 2;

    const status = "Arm at Location " + arm + " | Status: " + (held === 0 ? "Empty" : "Carrying Object " + held);
    text(c, status, centre, F.STATUS_Y, 22, "#000");
    if (reward !== null) text(c, "Current Reward: " + reward.toFixed(2), centre, F.REWARD_Y, 20, "#000");
    if (objects.every((p, i) => p === targets[i])) text(c, "EPISODE COMPLETED!", centre, F.COMPLETED_Y, 28, "rgb(0,150,40)");

    // The base line, a tick and a 'Loc k' label under each location.
    c.strokeStyle = "#000"; c.lineWidth = 3;
    c.beginPath(); c.moveTo(F.LEFT - 20, F.BASE_Y); c.lineTo(F.LEFT + track + 20, F.BASE_Y); c.stroke();
    for (let loc = 1; loc <= m; loc++) {
      const x = locX(m, loc);
      c.strokeStyle = "rgb(90,90,90)"; c.lineWidth = 2;
      c.beginPath(); c.moveTo(x, F.BASE_Y); c.lineTo(x, F.BASE_Y + 7); c.stroke();
      text(c, "Loc " + loc, x, F.LABEL_Y, 18, "#000");
    }
    // Targets: a cross each, side by side when several share a location.
    for (let loc = 1; loc <= m; loc++) {
      const here = [];
      targets.forEach((t, i) => { if (t === loc) here.push(i); });
      const step = 2 * F.TARGET_HALF + 18;
      const x0 = locX(m, loc) - (here.length - 1) * step / 2;
      here.forEach((i, j) => {
        const x = x0 + j * step;
        cross(c, x, F.TARGET_Y, F.TARGET_HALF, colour(i));
        text(c, String(i + 1), x + F.TARGET_HALF + 3, F.TARGET_Y + 6, 17, colour(i), "left");
      });
    }
    objects.forEach((p, i) => { if (p > 0) object(c, locX(m, p), F.OBJECT_Y, F.OBJECT_R, i); });
    // The arm: a black disc above its location, holding its object inside a white ring.
    const ax = locX(m, arm);
    disc(c, ax, F.ARM_Y, F.ARM_R, "#000");
    if (held > 0) {
      disc(c, ax, F.ARM_Y, F.HELD_R + 2, "#fff");
      object(c, ax, F.ARM_Y, F.HELD_R, held - 1);
    }
    // The legend: the arm, then object i beside target i.
    const row = 26, lx0 = F.LEFT + track + 30, lx1 = lx0 + F.LEGEND_W - 40;
    const lh = (n + 1) * row + 16, ly0 = (F.ARM_Y + F.BASE_Y) / 2 - lh / 2;
    c.strokeStyle = "rgb(150,150,150)"; c.lineWidth = 1;
    c.strokeRect(lx0, ly0, lx1 - lx0, lh);
    let y = ly0 + 8 + row / 2;
    disc(c, lx0 + 18, y, 8, "#000");
    text(c, "Arm", lx0 + 36, y, 16, "#000", "left");
    const column = (lx1 - lx0) / 2;
    for (let i = 0; i < n; i++) {
      y += row;
      const xo = lx0 + 18, xt = lx0 + 18 + column;
      disc(c, xo, y, 8, colour(i));
      text(c, "Object " + (i + 1), xo + 18, y, 16, "#000", "left");
      cross(c, xt, y, 6, colour(i), 3);
      text(c, "Target " + (i + 1), xt + 18, y, 16, "#000", "left");
    }
  }

  // ---- charts -----------------------------------------------------------------------------
  // name -> which records feed it ("ep" or "ev"), its series, and its y scale.
  const CHARTS = {
    reward: { src: "ep", series: [
      { label: "Episode reward", stroke: "#86b5e6", width: 1, key: "reward" },
      { label: "Average reward", stroke: "#0b3d91", width: 2, key: "average_reward" },
      { label: "Episode Q0", stroke: "#e39b00", width: 1.5, key: "q0" },
      { label: "V* (mean)", stroke: "#444", width: 1.5, dash: [7, 5], ref: "v_star_mean" }] },
    statistic: { src: "ev", series: [
      { label: "Evaluation statistic", stroke: "#1f8a3a", width: 2, key: "statistic", points: true },
      { label: "Best plans' mean return", stroke: "#444", width: 1.5, dash: [7, 5], ref: "optimal_mean_return" }] },
    success: { src: "ev", range: [0, 1], series: [
      { label: "Success rate", stroke: "#7b2cbf", width: 2, key: "success_rate", points: true }] },
    steps: { src: "ev", series: [
      { label: "Evaluation mean steps", stroke: "#c2410c", width: 2, key: "mean_steps", points: true },
      { label: "Shortest plans' mean steps", stroke: "#444", width: 1.5, dash: [7, 5], ref: "optimal_mean_steps" }] },
    epsilon: { src: "ep", range: [0, 1], series: [
      { label: "ε", stroke: "#0f766e", width: 2, key: "epsilon" }] },
    loss: { src: "ep", log: true, series: [
      { label: "Mean loss", stroke: "#b91c1c", width: 1, key: "mean_loss" }] },
  };
  const EP_KEYS = ["episode", "reward", "average_reward", "q0", "epsilon", "mean_loss", "steps", "total_steps"];
  const EV_KEYS = ["episode", "statistic", "mean_reward", "success_rate", "mean_steps", "total_steps"];

  function columns(keys) { const o = {}; keys.forEach(k => { o[k] = []; }); return o; }
  function thin(cols) {
    for (const k in cols) cols[k] = cols[k].filter((_, i) => i % 2 === 0);
  }

  class Run {
    constructor(id) {
      this.id = id;
      this.el = document.getElementById("run-template").content.firstElementChild.cloneNode(true);
      this.el.dataset.run = String(id);
      this.el.dataset.episodes = "0";
      this.el.dataset.evaluations = "0";
      main.appendChild(this.el);
      this.ep = columns(EP_KEYS);
      this.ev = columns(EV_KEYS);
      this.meta = null;
      this.charts = {};
      this.frames = null;
      this.frame = 0;
      this.playing = true;
      this.timer = null;
      this.dirty = false;
      const q = s => this.el.querySelector(s);
      this.canvas = q(".env-canvas");
      this.slider = q(".env-slider");
      this.play = q(".env-play");
      this.slider.addEventListener("input", () => { this.frame = Number(this.slider.value); this.drawFrame(); });
      this.play.addEventListener("click", () => {
        this.playing = !this.playing;
        this.play.textContent = this.playing ? "Pause" : "Play";
        if (this.playing) this.schedule();
      });
      this.q = q;
    }

    setMeta(meta) {
      this.meta = meta;
      const q = this.q;
      q(".run-name").textContent = meta.name;
      q(".run-dir").textContent = meta.dir || "";
      const st = meta.status.state;
      const status = q(".status");
      status.className = "status " + st;
      status.textContent = st === "finished" ? "finished: " + meta.status.reason : st === "stopping" ? "stopping…" : "running";
      this.el.dataset.status = st === "finished" ? meta.status.reason : st;
      if (st !== "finished") sawLive = true;
      q(".max-episodes").textContent = meta.max_episodes ? " / " + meta.max_episodes : "";
      q(".stop-rule").textContent = meta.stop_rule ? "Stop rule: " + meta.stop_rule : "";
      const ref = meta.reference;
      if (ref && ref.starts) q(".stop-rule").textContent += "  ·  dashed lines, the exact planner's optimum: " + ref.starts;
      if (st === "finished" && !this.frames) {
        q(".env-caption").textContent = "No environment figure: the run has no PickPlace agent to replay";
      }
      q(".config-text").textContent = meta.config_toml || "";
      const box = q(".summary-box");
      box.hidden = !meta.summary;
      if (meta.summary) q(".summary-text").textContent = JSON.stringify(meta.summary, null, 2);
      const x = meta.summary && meta.summary.holdout && meta.summary.holdout.exact;
      const split = q(".exact-split");
      split.hidden = !x;
      if (x) {
        const pt = (p) => (100 * p.success_rate).toFixed(2) + " % · " + p.mean_steps.toFixed(3) + " steps";
        const g = (v) => (v >= 0 ? "+" : "") + v.toFixed(3);
        split.textContent = "Exact, " + x.starts + " held-out starts: agent " + pt(x.agent) +
          "; task optimum " + pt(x.task_optimum) + ". Gap in steps: mask " + g(x.mask_gap.steps) +
          ", objective " + g(x.objective_gap.steps) + ", learning " + g(x.learning_gap.steps) +
          " (" + x.objective + ")";
      }
      this.dirty = true;
    }

    addEpisodes(list) {
      for (const r of list) for (const k of EP_KEYS) this.ep[k].push(r[k] === undefined ? null : r[k]);
      if (this.ep.episode.length > CAP) thin(this.ep);
      if (list.length) this.dirty = true;
    }

    addEvaluations(list) {
      for (const r of list) for (const k of EV_KEYS) this.ev[k].push(r[k] === undefined ? null : r[k]);
      if (this.ev.episode.length > CAP) thin(this.ev);
      if (list.length) this.dirty = true;
    }

    showLatest(e, v) {
      const q = this.q;
      if (e) {
        q(".episode-count").textContent = String(e.episode);
        this.el.dataset.episodes = String(e.episode);
        q(".total-steps").textContent = e.total_steps.toLocaleString("en-US");
        q(".last-reward").textContent = fmt(e.reward);
        q(".last-average").textContent = fmt(e.average_reward);
        q(".last-q0").textContent = fmt(e.q0);
        q(".last-epsilon").textContent = fmt(e.epsilon, 4);
        q(".last-loss").textContent = fmt(e.mean_loss);
      }
      if (v) {
        this.el.dataset.evaluations = String(this.ev.episode.length);
        q(".last-eval").textContent = "statistic " + fmt(v.statistic) + ", success " + pct(v.success_rate) +
          ", mean steps " + fmt(v.mean_steps, 2) + " (after episode " + v.episode + ")";
      }
    }

    data(name) {
      const spec = CHARTS[name];
      const cols = spec.src === "ep" ? this.ep : this.ev;
      const ref = (this.meta && this.meta.reference) || {};
      const out = [cols.episode];
      for (const s of spec.series) {
        if (s.ref) {
          const v = ref[s.ref];
          out.push(cols.episode.map(() => (v === null || v === undefined ? null : v)));
        } else if (spec.log) {
          out.push(cols[s.key].map(y => (y === null || !(y > 0) ? null : y)));
        } else {
          out.push(cols[s.key]);
        }
      }
      return out;
    }

    redraw() {
      if (!this.dirty) return;
      this.dirty = false;
      for (const name in CHARTS) {
        const spec = CHARTS[name];
        const fig = this.el.querySelector('[data-chart="' + name + '"]');
        const plot = fig.querySelector(".plot");
        const n = (spec.src === "ep" ? this.ep : this.ev).episode.length;
        if (n === 0) {
          const ended = this.meta && this.meta.status.state === "finished";
          plot.textContent = "no " + (spec.src === "ev" ? "evaluation" : "episode") +
            (ended ? " in this run" : " yet");
          continue;
        }
        const data = this.data(name);
        if (!this.charts[name]) {
          plot.textContent = "";
          const chart = new uPlot(chartOptions(spec, plot.clientWidth), data, plot);
          this.charts[name] = chart;
          // Follow the column's width as runs are added beside this one or the window changes.
          let width = plot.clientWidth;
          new ResizeObserver(() => {
            if (plot.clientWidth === width) return;
            width = plot.clientWidth;
            chart.setSize({ width: Math.max(280, width), height: CHART_HEIGHT });
          }).observe(plot);
        } else {
          const chart = this.charts[name];
          chart.setData(data);
          // Not hovered: show the new latest values.
          if (chart.cursor.idx === null || chart.cursor.idx === undefined) chart.setLegend({ idx: null });
        }
      }
    }

    setFrames(f) {
      this.frames = f;
      this.frame = 0;
      this.el.dataset.frames = String(f.states.length);
      this.slider.max = String(f.states.length - 1);
      const steps = f.actions.length;
      this.canvas.hidden = false;
      this.q(".env-controls").hidden = false;
      this.q(".env-caption").textContent = "Greedy episode of the agent evaluated after episode " + f.after_episode +
        ", from reset seed " + f.seed + ": " + (f.success ? "reached the goal in " : "did not reach the goal in ") +
        steps + " step" + (steps === 1 ? "" : "s");
      this.drawFrame();
      this.schedule();
    }

    drawFrame() {
      const f = this.frames;
      if (!f) return;
      const k = Math.min(this.frame, f.states.length - 1);
      this.slider.value = String(k);
      drawFrame(this.canvas, f.objects, f.locations, f.states[k], k > 0 ? f.rewards[k - 1] : null);
      this.q(".env-step").textContent = k === 0 ? "start (step 0 of " + f.actions.length + ")"
        : "step " + k + " of " + f.actions.length + ": " + actionName(f.actions[k - 1]) +
          " (action " + f.actions[k - 1] + "), reward " + fmt(f.rewards[k - 1], 2);
    }

    schedule() {
      if (this.timer !== null || !this.frames) return;
      const last = this.frames.states.length - 1;
      this.timer = setTimeout(() => {
        this.timer = null;
        if (!this.playing || !this.frames) return;
        this.frame = this.frame >= last ? 0 : this.frame + 1;
        this.drawFrame();
        this.schedule();
      }, this.frame >= last ? 2000 : 700);
    }
  }

  // The last value of a column that is not null (what the legend shows when not hovered).
  function latest(column) {
    for (let i = column.length - 1; i >= 0; i--) if (column[i] !== null && column[i] !== undefined) return column[i];
    return null;
  }

  // The legend shows the hovered point's values, and the latest values when nothing is
  // hovered (uPlot's own legend shows "--" then).
  function legendValue(u, v, si, idx) {
    const x = idx === null || idx === undefined ? latest(u.data[si]) : v;
    return si === 0 ? (x === null ? "–" : String(x)) : fmt(x);
  }

  function chartOptions(spec, width) {
    const series = [{ label: "Episode", value: legendValue }];
    for (const s of spec.series) {
      const o = { label: s.label, stroke: s.stroke, width: s.width, spanGaps: false, value: legendValue };
      if (s.dash) o.dash = s.dash;
      o.points = { show: s.points ? true : false, size: 5, fill: s.stroke };
      series.push(o);
    }
    const y = {};
    if (spec.range) y.range = () => spec.range;
    if (spec.log) { y.distr = 3; y.log = 10; }
    return {
      width: Math.max(280, width),
      height: CHART_HEIGHT,
      scales: { x: { time: false }, y },
      series,
      axes: [{ label: "Episode", labelSize: 18, size: 36 }, { size: 56 }],
      legend: { live: true },
      cursor: { drag: { x: true, y: false } },
    };
  }

  // ---- polling ----------------------------------------------------------------------------
  function apply(state) {
    for (const d of state.runs) {
      let run = runs.get(d.id);
      if (!run) { run = new Run(d.id); runs.set(d.id, run); }
      if (d.meta) run.setMeta(d.meta);
      run.addEpisodes(d.episodes);
      run.addEvaluations(d.evaluations);
      run.showLatest(d.latest_episode, d.latest_evaluation);
      if (d.frames) run.setFrames(d.frames);
      run.redraw();
    }
    seq = state.seq;
    document.body.dataset.seq = String(seq);
    const live = [...runs.values()].some(r => r.meta && r.meta.status.state !== "finished");
    stopButton.hidden = !sawLive;
    stopButton.disabled = !state.can_stop || stopping;
    if (!live && sawLive) stopButton.textContent = "Training ended";
    notice.hidden = !state.notice;
    notice.textContent = state.notice || "";
    document.body.dataset.notice = state.notice ? "shown" : "";
    conn.classList.remove("lost");
    conn.textContent = live ? "live · updated " + new Date().toLocaleTimeString()
      : state.notice ? "training ended · kept open until Ctrl-C" : "all runs finished";
    showServer(state.server);
  }

  // A line under the page when the server has turned clients away (an attack, or a client
  // gone wrong) or could not accept connections.
  function showServer(sv) {
    if (!sv) return;
    const turned = sv.refused_heads + sv.write_timeouts + sv.evicted;
    const parts = [];
    if (turned > 0) parts.push("the server has turned away " + turned + " connection" + (turned === 1 ? "" : "s") +
      " (oversized requests, clients that did not read, or past " + "its cap)");
    if (sv.accept_errors > 0) parts.push("accepting a connection failed " + sv.accept_errors + " time" +
      (sv.accept_errors === 1 ? "" : "s") + " (" + (sv.last_error || "") + "), retried");
    serverNote.textContent = parts.length ? "Note: " + parts.join("; ") + "." : "";
  }

  async function poll() {
    let wait = POLL_MS;
    try {
      const r = await fetch("/api/state?since=" + seq, { headers: { "X-Pickplace-Token": token }, cache: "no-store" });
      if (!r.ok) throw new Error(r.status + " " + (await r.text()));
      apply(await r.json());
    } catch (e) {
      wait = RETRY_MS;
      conn.classList.add("lost");
      conn.textContent = sawLive
        ? "disconnected: the training process has ended or stopped serving (its files are in the run folder)"
        : "cannot reach the monitor: " + e.message;
      if (sawLive) { stopButton.disabled = true; }
    }
    setTimeout(poll, wait);
  }

  stopButton.addEventListener("click", async () => {
    stopping = true;
    stopButton.disabled = true;
    stopButton.textContent = "Stopping…";
    try {
      const r = await fetch("/api/stop", { method: "POST", headers: { "X-Pickplace-Token": token } });
      if (!r.ok) throw new Error(await r.text());
    } catch (e) {
      stopping = false;
      stopButton.textContent = "Stop training";
      conn.textContent = "stop failed: " + e.message;
    }
  });

  poll();
})();
