// The fusion-planner page: plain JavaScript, no framework, no build step. It uses the public API only.
// Points are [x, y] = [column, row] of the map image; cell (x, y) is centred at point (x, y), so it covers
// [x - 0.5, x + 0.5] and is drawn at canvas pixels [x * scale, (x + 1) * scale).
"use strict";

(function () {
  const COLORS = { grid: "#3ca0e6", key: "#f07828", smooth: "#14aa3c", start: "#7b2fd0", goal: "#d62839" };
  const TIMING_ORDER = ["field", "astar", "keynodes", "smoothing", "total"];

  const $ = (id) => document.getElementById(id);
  const els = {
    form: $("controls"), example: $("example"), loadExample: $("load-example"), upload: $("upload"),
    mapInfo: $("map-info"), startX: $("start-x"), startY: $("start-y"), goalX: $("goal-x"), goalY: $("goal-y"),
    clear: $("clear-points"), plan: $("plan"), status: $("status"), error: $("error"), canvas: $("map"),
    box: $("canvas-box"), cursor: $("cursor"), resultEmpty: $("result-empty"), resultBody: $("result-body"),
    timings: $("timings"), showCosts: $("show-costs"),
  };
  const ctx = els.canvas.getContext("2d");

  const state = {
    map: null,        // {info: MapInfo, image: ImageBitmap|HTMLImageElement, free: Uint8Array (1 = free)}
    scale: 1,
    start: null,      // [x, y]
    goal: null,
    result: null,     // PlanResponse
    cursor: null,     // [x, y]: the keyboard cursor on the canvas (arrow keys move it, Enter sets a point)
    loadSeq: 0,       // the latest map load wins; earlier ones that finish late are dropped
    examples: [],
    costs: null,      // {key, image}: the cost layer (GET v1/maps/{id}/costs.png) for the preparing options
    costSeq: 0,
  };

  // ---- API -----------------------------------------------------------------------------------------

  class ApiProblem extends Error {
    constructor(message, code, status, requestId) {
      super(message);
      this.code = code || null;
      this.status = status || null;
      this.requestId = requestId || null;
    }
  }

  // With FUSION_API_KEYS on the server, the API needs "Authorization: Bearer <key>": the page asks for the
  // key on the first 401 and keeps it for this browser tab only (sessionStorage).
  const KEY_ITEM = "fusion-planner-api-key";

  function withKey(init) {
    const key = window.sessionStorage.getItem(KEY_ITEM);
    if (!key) return init;
    const headers = new Headers((init && init.headers) || {});
    headers.set("Authorization", "Bearer " + key);
    return Object.assign({}, init || {}, { headers: headers });
  }

  async function request(url, init, retried) {
    let response;
    try {
      response = await fetch(url, withKey(init));
    } catch (exc) {
      throw new ApiProblem("Could not reach the service (" + (exc && exc.message ? exc.message : exc) + ").",
                           "network_error");
    }
    if (response.status === 401 && !retried) {
      const key = window.prompt("This service needs an API key:");
      if (key) {
        window.sessionStorage.setItem(KEY_ITEM, key.trim());
        return request(url, init, true);
      }
    }
    if (response.ok) return response;
    let body = null;
    try {
      body = await response.json();
    } catch (_) { /* not JSON: a proxy's error page, say */ }
    const err = body && body.error;
    if (err && typeof err.message === "string") {
      throw new ApiProblem(err.message, err.code, response.status, err.request_id);
    }
    throw new ApiProblem("The service answered HTTP " + response.status + " " + (response.statusText || "") +
                         " without an error message.", "http_" + response.status, response.status);
  }

  async function getJson(url) {
    return (await request(url)).json();
  }

  // ---- messages ------------------------------------------------------------------------------------

  function setStatus(text, phase) {
    els.status.textContent = text || "";
    document.body.dataset.phase = phase || "idle";
  }

  function showError(err) {
    const box = els.error;
    box.replaceChildren();
    const title = document.createElement("strong");
    const code = err instanceof ApiProblem ? err.code : null;
    title.textContent = code ? humanize(code) + ": " : "Error: ";
    box.append(title, document.createTextNode(err && err.message ? err.message : String(err)));
    if (code) {
      const meta = document.createElement("div");
      meta.className = "code";
      const bits = ["code " + code];
      if (err.status) bits.push("HTTP " + err.status);
      if (err.requestId) bits.push("request " + err.requestId);
      meta.textContent = bits.join(" · ");
      box.append(meta);
    }
    box.hidden = false;
    setStatus("", "error");
  }

  function clearError() {
    els.error.hidden = true;
    els.error.replaceChildren();
  }

  function humanize(code) {
    const text = code.replace(/_/g, " ");
    return text.charAt(0).toUpperCase() + text.slice(1);
  }

  // ---- maps ----------------------------------------------------------------------------------------

  async function loadExamples() {
    try {
      state.examples = await getJson("ui/examples");
    } catch (err) {
      els.example.replaceChildren(new Option("(no examples)", ""));
      showError(err);
      return;
    }
    els.example.replaceChildren(...state.examples.map((e) => new Option(e.title, e.name)));
  }

  async function loadDefaults() {
    let defaults;
    try {
      defaults = await getJson("ui/defaults");
    } catch (_) {
      return; // placeholders are a nicety; the planner applies its defaults anyway
    }
    for (const el of els.form.querySelectorAll("[data-option]")) {
      const value = defaults[el.dataset.option];
      if (value === undefined || value === null) continue;
      if (el.tagName === "SELECT") el.options[0].textContent = "default (" + value + ")";
      else el.placeholder = String(value);
    }
  }

  async function loadExample() {
    const entry = state.examples.find((e) => e.name === els.example.value);
    if (!entry) return;
    const seq = ++state.loadSeq;
    clearError();
    setStatus("Loading " + entry.name + "…", "loading");
    try {
      const blob = await (await request(entry.url)).blob();
      const fileName = entry.url.split("/").pop() + (blob.type === "image/png" ? ".png" : ".map");
      await useMap(blob, fileName, seq);
      if (seq !== state.loadSeq) return;
      setPoints(entry.start, entry.goal);
      setStatus("Loaded " + entry.name + ": press Plan, or click new points.", "ready");
    } catch (err) {
      if (seq === state.loadSeq) showError(err);
    }
  }

  async function uploadFile() {
    const file = els.upload.files && els.upload.files[0];
    if (!file) return;
    const seq = ++state.loadSeq;
    clearError();
    setStatus("Uploading " + file.name + "…", "loading");
    try {
      await useMap(file, file.name, seq);
      if (seq !== state.loadSeq) return;
      setPoints(null, null);
      setStatus("Uploaded " + file.name + ": click a start and a goal.", "ready");
    } catch (err) {
      if (seq === state.loadSeq) showError(err);
    }
  }

  // Upload the file (POST /v1/maps), then fetch the occupancy as the service sees it and show that.
  async function useMap(blob, fileName, seq) {
    const form = new FormData();
    form.append("file", blob, fileName);
    const info = await (await request("v1/maps", { method: "POST", body: form })).json();
    const png = await (await request("v1/maps/" + encodeURIComponent(info.map_id) + "/image")).blob();
    const image = await decodeImage(png);
    if (seq !== state.loadSeq) return;
    state.map = { info, image, free: occupancy(image, info.width, info.height) };
    state.result = null;
    state.costs = null;
    showResult(null);
    els.mapInfo.textContent = info.width + " × " + info.height + " cells, " +
      (100 * info.free_fraction).toFixed(1) + "% free" +
      (info.resolution ? ", " + info.resolution + " m/cell" : "") + " · map_id " + info.map_id.slice(0, 12) + "…";
    for (const el of [els.startX, els.goalX]) el.max = String(info.width - 1);
    for (const el of [els.startY, els.goalY]) el.max = String(info.height - 1);
    fit();
    if (els.showCosts.checked) updateCosts();
  }

  async function decodeImage(blob) {
    if (window.createImageBitmap) return createImageBitmap(blob);
    const url = URL.createObjectURL(blob);
    try {
      const img = new Image();
      img.src = url;
      await img.decode();
      return img;
    } finally {
      URL.revokeObjectURL(url);
    }
  }

  function occupancy(image, width, height) {
    const off = document.createElement("canvas");
    off.width = width;
    off.height = height;
    const octx = off.getContext("2d");
    octx.drawImage(image, 0, 0);
    const rgba = octx.getImageData(0, 0, width, height).data;
    const free = new Uint8Array(width * height);
    for (let i = 0; i < free.length; i++) free[i] = rgba[4 * i] > 127 ? 1 : 0;
    return free;
  }

  // ---- canvas --------------------------------------------------------------------------------------

  function fit() {
    if (!state.map) return;
    const { width, height } = state.map.info;
    const style = getComputedStyle(els.box);
    const availW = Math.max(100, els.box.clientWidth - parseFloat(style.paddingLeft) -
                                 parseFloat(style.paddingRight) - 2);
    const availH = Math.max(240, window.innerHeight - 150);
    const scale = Math.min(availW / width, availH / height);
    state.scale = scale;
    els.canvas.width = Math.max(1, Math.round(width * scale));
    els.canvas.height = Math.max(1, Math.round(height * scale));
    els.canvas.dataset.scale = String(scale);
    draw();
  }

  // Canvas event -> cell [x, y]: CSS pixels -> canvas pixels -> cells (floor), clamped to the map.
  function cellAt(event) {
    const rect = els.canvas.getBoundingClientRect();
    const px = (event.clientX - rect.left - els.canvas.clientLeft) * (els.canvas.width / els.canvas.clientWidth);
    const py = (event.clientY - rect.top - els.canvas.clientTop) * (els.canvas.height / els.canvas.clientHeight);
    const { width, height } = state.map.info;
    const x = Math.min(width - 1, Math.max(0, Math.floor(px / state.scale)));
    const y = Math.min(height - 1, Math.max(0, Math.floor(py / state.scale)));
    return [x, y];
  }

  function isFree(cell) {
    const { width } = state.map.info;
    return state.map.free[cell[1] * width + cell[0]] === 1;
  }

  // a point [x, y] in cell coordinates -> canvas pixels (the centre of cell (x, y) for integers)
  function toCanvas(p) {
    return [(p[0] + 0.5) * state.scale, (p[1] + 0.5) * state.scale];
  }

  function polyline(points, color, width) {
    if (!points || points.length < 2) return;
    ctx.beginPath();
    points.forEach((p, i) => {
      const [cx, cy] = toCanvas(p);
      if (i === 0) ctx.moveTo(cx, cy);
      else ctx.lineTo(cx, cy);
    });
    ctx.strokeStyle = color;
    ctx.lineWidth = width;
    ctx.lineJoin = "round";
    ctx.lineCap = "round";
    ctx.stroke();
  }

  function dot(p, radius, fill, stroke) {
    const [cx, cy] = toCanvas(p);
    ctx.beginPath();
    ctx.arc(cx, cy, radius, 0, 2 * Math.PI);
    ctx.fillStyle = fill;
    ctx.fill();
    if (stroke) {
      ctx.lineWidth = 2;
      ctx.strokeStyle = stroke;
      ctx.stroke();
    }
  }

  function marker(p, color, letter) {
    const r = Math.max(7, Math.min(12, state.scale * 1.5));
    dot(p, r, color, "#ffffff");
    const [cx, cy] = toCanvas(p);
    ctx.fillStyle = "#ffffff";
    ctx.font = "bold " + Math.round(r * 1.2) + "px system-ui, sans-serif";
    ctx.textAlign = "center";
    ctx.textBaseline = "middle";
    ctx.fillText(letter, cx, cy + 0.5);
  }

  function draw() {
    const { canvas } = els;
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    if (!state.map) return;
    ctx.imageSmoothingEnabled = false;
    ctx.drawImage(state.map.image, 0, 0, canvas.width, canvas.height);
    if (state.costs && els.showCosts.checked) ctx.drawImage(state.costs.image, 0, 0, canvas.width, canvas.height);
    const s = state.scale;
    const r = state.result;
    if (r) {
      polyline(r.grid_path, COLORS.grid, Math.max(2, s * 0.6));
      polyline(r.key_nodes, COLORS.key, Math.max(1.5, s * 0.35));
      const nodeR = Math.max(3, Math.min(6, s));
      for (const k of r.key_nodes) dot(k, nodeR, COLORS.key, null);
      polyline(r.waypoints, COLORS.smooth, Math.max(2.5, s * 0.5));
    }
    if (state.start) marker(state.start, COLORS.start, "S");
    if (state.goal) marker(state.goal, COLORS.goal, "G");
    if (state.cursor && document.activeElement === canvas) {
      const [cx, cy] = toCanvas(state.cursor);
      const half = Math.max(4, s / 2);
      ctx.lineWidth = 2;
      ctx.strokeStyle = "#1a5fd0";
      ctx.strokeRect(cx - half, cy - half, 2 * half, 2 * half);
    }
  }

  // ---- start and goal ------------------------------------------------------------------------------

  function setPoints(start, goal) {
    state.start = start ? [start[0], start[1]] : null;
    state.goal = goal ? [goal[0], goal[1]] : null;
    els.startX.value = state.start ? state.start[0] : "";
    els.startY.value = state.start ? state.start[1] : "";
    els.goalX.value = state.goal ? state.goal[0] : "";
    els.goalY.value = state.goal ? state.goal[1] : "";
    draw();
  }

  function onCanvasClick(event) {
    if (!state.map) return;
    const cell = cellAt(event);
    if (state.cursor) state.cursor = cell.slice();
    choose(cell);
  }

  function choose(cell) {
    clearError();
    if (!state.start || state.goal) {
      state.result = null;
      showResult(null);
      setPoints(cell, null);
      setStatus("Start " + fmtPoint(cell) + ": now click the goal.", "ready");
    } else {
      setPoints(state.start, cell);
      setStatus("Goal " + fmtPoint(cell) + ": press Plan.", "ready");
    }
  }

  function onCanvasMove(event) {
    if (!state.map) return;
    showCursor(cellAt(event));
  }

  function showCursor(cell) {
    els.cursor.textContent = "x " + cell[0] + ", y " + cell[1] + (isFree(cell) ? " · free" : " · blocked");
  }

  const KEY_STEPS = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, -1], ArrowDown: [0, 1] };

  // Keyboard use of the map: arrows move a cursor (Shift: 10 cells), Enter or Space sets the point there.
  function onCanvasKey(event) {
    if (!state.map) return;
    const { width, height } = state.map.info;
    if (!state.cursor) state.cursor = state.start ? state.start.slice() : [width >> 1, height >> 1];
    const step = KEY_STEPS[event.key];
    if (step) {
      const k = event.shiftKey ? 10 : 1;
      state.cursor = [Math.min(width - 1, Math.max(0, state.cursor[0] + step[0] * k)),
                      Math.min(height - 1, Math.max(0, state.cursor[1] + step[1] * k))];
    } else if (event.key === "Enter" || event.key === " ") {
      choose(state.cursor.slice());
    } else {
      return;
    }
    event.preventDefault();
    showCursor(state.cursor);
    draw();
  }

  function pointFromInputs(ex, ey) {
    if (ex.value === "" && ey.value === "") return null;
    const x = Number(ex.value), y = Number(ey.value);
    if (ex.value === "" || ey.value === "" || !Number.isInteger(x) || !Number.isInteger(y)) return undefined;
    return [x, y];
  }

  function onPointInput() {
    const start = pointFromInputs(els.startX, els.startY);
    const goal = pointFromInputs(els.goalX, els.goalY);
    if (start !== undefined) state.start = start;
    if (goal !== undefined) state.goal = goal;
    draw();
  }

  // ---- plan ----------------------------------------------------------------------------------------

  function labelOf(el) {
    const label = document.querySelector('label[for="' + el.id + '"]');
    return label ? label.textContent.trim() : el.id;
  }

  function collectOptions() {
    const options = {};
    for (const el of els.form.querySelectorAll("[data-option]")) {
      if (el.validity && el.validity.badInput) {
        throw new ApiProblem(labelOf(el) + ": not a number; correct it or leave it empty for the default.",
                             "invalid_input");
      }
      if (el.value === "") continue;
      options[el.dataset.option] = el.dataset.type === "bool" ? el.value === "true"
        : el.tagName === "SELECT" ? el.value : Number(el.value);
    }
    return options;
  }

  // ---- the cost layer ------------------------------------------------------------------------------

  // The options that shape the cost layer (the rest are per query).
  function prepareOptions(options) {
    const out = {};
    for (const name of ["robot_radius", "inflation_radius", "cost_scaling_factor", "allow_unknown"]) {
      if (name in options) out[name] = options[name];
    }
    return out;
  }

  // Shown when the toggle is on: fetched for the current map and preparing options (once per set).
  async function updateCosts() {
    const seq = ++state.costSeq;
    if (!els.showCosts.checked || !state.map) {
      state.costs = null;
      document.body.dataset.costs = "hidden";
      draw();
      return;
    }
    let options;
    try {
      options = prepareOptions(collectOptions());
    } catch (err) {
      showError(err);
      return;
    }
    const key = state.map.info.map_id + JSON.stringify(options);
    if (state.costs && state.costs.key === key) {
      document.body.dataset.costs = "shown";
      draw();
      return;
    }
    document.body.dataset.costs = "loading";
    try {
      const query = Object.keys(options).length ? "?options=" + encodeURIComponent(JSON.stringify(options)) : "";
      const blob = await (await request("v1/maps/" + encodeURIComponent(state.map.info.map_id) +
                                        "/costs.png" + query)).blob();
      const image = await decodeImage(blob);
      if (seq !== state.costSeq) return;
      state.costs = { key, image };
      document.body.dataset.costs = "shown";
    } catch (err) {
      if (seq !== state.costSeq) return;
      state.costs = null;
      document.body.dataset.costs = "error";
      showError(err);
    }
    draw();
  }

  async function plan(event) {
    if (event) event.preventDefault();
    clearError();
    if (!state.map) {
      showError(new ApiProblem("Load an example map or upload one first.", "no_map"));
      return;
    }
    const start = pointFromInputs(els.startX, els.startY);
    const goal = pointFromInputs(els.goalX, els.goalY);
    if (!start || !goal) {
      showError(new ApiProblem("Set a start and a goal first: click the map twice, or type whole-number " +
                               "x and y for both.", "missing_point"));
      return;
    }
    let options;
    try {
      options = collectOptions();
    } catch (err) {
      showError(err);
      return;
    }
    state.start = start;
    state.goal = goal;
    const body = { map_id: state.map.info.map_id, start, goal, options, include_grid_path: true };
    els.plan.disabled = true;
    setStatus("Planning…", "planning");
    try {
      const response = await request("v1/plan", {
        method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
      });
      state.result = await response.json();
      showResult(state.result);
      if (els.showCosts.checked) await updateCosts();  // the options may have changed the layer
      setStatus("Planned in " + state.result.run_time_ms.toFixed(1) + " ms.", "done");
    } catch (err) {
      state.result = null;
      showResult(null);
      showError(err);
    } finally {
      els.plan.disabled = false;
      draw();
    }
  }

  // ---- result panel --------------------------------------------------------------------------------

  function fmtPoint(p) {
    return "[" + p[0] + ", " + p[1] + "]";
  }

  function fmt(value, digits) {
    if (value === null || value === undefined) return "—";
    if (typeof value === "number") return Number.isInteger(value) && digits === 0 ? String(value) : value.toFixed(digits);
    return String(value);
  }

  function showResult(r) {
    els.resultEmpty.hidden = !!r;
    els.resultBody.hidden = !r;
    if (!r) return;
    const cells = els.resultBody.querySelectorAll("[data-field]");
    const values = {
      path_length: fmt(r.path_length, 2), grid_path_length: fmt(r.grid_path_length, 2),
      key_path_length: fmt(r.key_path_length, 2), waypoints: String(r.waypoints.length),
      key_nodes: String(r.key_nodes.length), expansions: fmt(r.expansions, 0),
      apf_fallbacks: fmt(r.apf_fallbacks, 0), max_turn_deg: fmt(r.max_turn_deg, 1),
      min_clearance: fmt(r.min_clearance, 2), cache: r.cache, path_cost: fmt(r.path_cost, 2),
      mean_cost: fmt(r.mean_cost, 1), max_cost: fmt(r.max_cost, 0),
    };
    for (const td of cells) td.textContent = values[td.dataset.field];
    const keys = TIMING_ORDER.filter((k) => k in r.timings)
      .concat(Object.keys(r.timings).filter((k) => !TIMING_ORDER.includes(k)));
    els.timings.replaceChildren(...keys.map((k) => {
      const tr = document.createElement("tr");
      const th = document.createElement("th");
      th.scope = "row";
      th.textContent = k;
      const td = document.createElement("td");
      td.dataset.timing = k;
      td.textContent = r.timings[k].toFixed(3);
      tr.append(th, td);
      return tr;
    }));
  }

  // ---- wiring --------------------------------------------------------------------------------------

  els.form.addEventListener("submit", plan);
  els.showCosts.addEventListener("change", updateCosts);
  els.loadExample.addEventListener("click", loadExample);
  els.upload.addEventListener("change", uploadFile);
  els.clear.addEventListener("click", () => {
    state.result = null;
    showResult(null);
    setPoints(null, null);
    clearError();
    setStatus("", "ready");
  });
  for (const el of [els.startX, els.startY, els.goalX, els.goalY]) el.addEventListener("input", onPointInput);
  els.canvas.addEventListener("click", onCanvasClick);
  els.canvas.addEventListener("mousemove", onCanvasMove);
  els.canvas.addEventListener("keydown", onCanvasKey);
  els.canvas.addEventListener("blur", draw);
  els.canvas.addEventListener("mouseleave", () => { els.cursor.textContent = "\u00a0"; });
  let pending = false;
  window.addEventListener("resize", () => {
    if (pending) return;
    pending = true;
    requestAnimationFrame(() => { pending = false; fit(); });
  });

  setStatus("", "idle");
  loadDefaults();
  loadExamples().then(() => {
    if (state.examples.length && !state.map && state.loadSeq === 0) loadExample();
  });
})();
