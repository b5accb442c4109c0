
(function () {
  "use strict";
  // The page of gradband.report.view. Every text from the data is shown through text nodes
  // (textContent, Element.append of strings), never parsed as HTML; nothing is fetched from a
  // network: a map's data comes from maps/NNNNNN.js, added as a script element when it is picked.

  // ---------------------------------------------------------------------------------------
  // Errors: every one is written into <pre id="errors"> (a headless test reads it).
  // ---------------------------------------------------------------------------------------
  const errorsBox = document.getElementById("errors");
  function recordError(text) {
    errorsBox.hidden = false;
    errorsBox.textContent += text + "\n";
  }
  window.addEventListener("error", function (ev) {
    const where = ev.filename ? " (" + ev.filename + ":" + ev.lineno + ")" : "";
    recordError("error: " + (ev.message || "a resource did not load") + where);
  });
  window.addEventListener("unhandledrejection", function (ev) {
    recordError("unhandled rejection: " + String(ev.reason));
  });
  document.addEventListener("securitypolicyviolation", function (ev) {
    recordError("blocked by the page's security policy: " + ev.violatedDirective + " " + ev.blockedURI);
  });
  const consoleError = console.error.bind(console);
  console.error = function () {
    const args = Array.prototype.slice.call(arguments);
    recordError("console.error: " + args.map(String).join(" "));
    consoleError.apply(null, args);
  };

  const DATA = JSON.parse(document.getElementById("gradband-data").textContent);
  const svg = document.getElementById("map-svg");
  const SVG_NS = svg.namespaceURI; // the inline <svg>'s own namespace: no URL written here
  const LIST_LIMIT = 300;
  const NOT_RECORDED = "not recorded \u2014 run the sweep with record_spatial = true";
  const state = { map: null, run: null, source: null, example: null };
  const loaded = new Map();
  const requested = new Set();
  const byUid = new Map(DATA.maps.map(function (m) { return [m.uid, m]; }));

  // ---------------------------------------------------------------------------------------
  // Small DOM helpers
  // ---------------------------------------------------------------------------------------
  function el(tag, attrs) {
    const e = document.createElement(tag);
    Object.keys(attrs || {}).forEach(function (k) { e.setAttribute(k, attrs[k]); });
    for (let i = 2; i < arguments.length; i++) {
      const c = arguments[i];
      if (c === null || c === undefined) continue;
      e.append(c instanceof Node ? c : String(c));
    }
    return e;
  }
  function svgEl(tag, attrs) {
    const e = document.createElementNS(SVG_NS, tag);
    Object.keys(attrs).forEach(function (k) { e.setAttribute(k, String(attrs[k])); });
    return e;
  }
  function clear(node) { while (node.firstChild) node.removeChild(node.firstChild); }
  function setText(id, text) { document.getElementById(id).textContent = text; }

  function number(v) {
    if (Number.isInteger(v)) return String(v);
    const a = Math.abs(v);
    if (a !== 0 && (a < 1e-3 || a >= 1e6)) return v.toExponential(3);
    return String(Math.round(v * 10000) / 10000);
  }
  function doc(table, column) {
    const t = DATA.columns[table];
    return (t && t[column]) || null;
  }
  function fmt(value, d) {
    if (value === null || value === undefined) return "\u2014";
    if (d && d.type === "boolean") return value ? "yes" : "no";
    if (typeof value === "number") return number(value);
    return String(value);
  }
  function tip(d) {
    if (!d) return "";
    let t = d.meaning + (d.unit ? " [" + d.unit + "]" : "");
    if (d.null && d.null !== "never null") t += "\nempty: " + d.null;
    return t;
  }
  function objects(tbl) {
    return tbl.rows.map(function (r) {
      const o = {};
      tbl.columns.forEach(function (c, i) { o[c] = r[i]; });
      return o;
    });
  }

  // A table of store rows: a header with the data dictionary as tooltips; rows clickable when
  // onPick is given (the row whose key equals selected is marked).
  function rowsTable(table, tbl, opts) {
    opts = opts || {};
    const cols = tbl.columns.filter(function (c) { return !(opts.skip || []).includes(c); });
    const head = el("tr", {});
    cols.forEach(function (c) {
      const d = doc(table, c);
      head.append(el("th", { title: tip(d) }, c));
    });
    const body = el("tbody", {});
    objects(tbl).forEach(function (o, i) {
      const tr = el("tr", {});
      cols.forEach(function (c) {
        const d = doc(table, c);
        const td = el("td", {}, fmt(o[c], d));
        if (typeof o[c] === "number") td.className = "num";
        if (o[c] === null && d && d.null) td.title = "empty: " + d.null;
        tr.append(td);
      });
      if (opts.onPick) {
        tr.className = "pick" + (opts.selected !== null && opts.key(o, i) === opts.selected ? " selected" : "");
        tr.addEventListener("click", function () { opts.onPick(o, i); });
      }
      body.append(tr);
    });
    return el("div", { class: "scroll" }, el("table", {}, el("thead", {}, head), body));
  }

  // One row as a two-column table (column, value), for one-row tables.
  function recordTable(table, tbl, skip) {
    const body = el("tbody", {});
    objects(tbl).forEach(function (o, i) {
      if (i > 0) body.append(el("tr", {}, el("td", { colspan: "2" }, "\u2014")));
      tbl.columns.forEach(function (c) {
        if ((skip || []).includes(c)) return;
        const d = doc(table, c);
        const td = el("td", {}, fmt(o[c], d));
        if (o[c] === null && d && d.null) td.title = "empty: " + d.null;
        body.append(el("tr", {}, el("th", { title: tip(d) }, c), td));
      });
    });
    return el("table", {}, body);
  }

  // ---------------------------------------------------------------------------------------
  // The run: header, what is not stored, jobs
  // ---------------------------------------------------------------------------------------
  function renderRun() {
    const r = DATA.run;
    const bits = [DATA.kind === "run" ? "run directory " : "exported tables ", DATA.source];
    if (r.version) bits.push(" \u00b7 gradband " + r.version);
    if (r.revision) bits.push(" \u00b7 revision " + r.revision);
    if (r.created) bits.push(" \u00b7 created " + r.created);
    if (r.resumed) bits.push(" \u00b7 resumed " + r.resumed);
    if (r.merged_sources && r.merged_sources.length) bits.push(" \u00b7 merged from " + r.merged_sources.join(", "));
    setText("run-line", bits.join(""));
    const s = DATA.settings;
    setText("settings-line", s
      ? "F_attack = " + s.w1 + " \u00d7 ReLU(T_total \u2212 \u03b5) + " + s.w2 + " \u00d7 \u2016A_actual \u2212 D\u2016\u2082, \u03b5 = " +
        s.epsilon_rule + " \u00b7 attacks " + s.attacks.join(", ") + " \u00b7 defences " + (s.defences.join(", ") || "none") +
        " \u00b7 certification up to " + s.certify_max_length + " cells \u00b7 " + s.connectivity + "-connected moves"
      : "Settings unknown: " + DATA.settings_note + " (F_attack's terms are not computed)");
    const ul = document.getElementById("not-stored");
    DATA.not_stored.forEach(function (p) { ul.append(el("li", {}, el("b", {}, p[0]), ": " + p[1])); });
    setText("cap-line", "This page holds " + DATA.cap.maps + " maps (at most " + DATA.cap.max_maps +
      ", gradband view --max-maps); " + DATA.cap.drawn + " of them drawn. A map's data is read from maps/ beside this page when it is picked.");
    const j = DATA.jobs;
    setText("jobs-line", j.done + " jobs done, " + j.failed + " failed.");
    if (j.failed_shown.length) {
      const tbl = { columns: ["job_id", "error"], rows: j.failed_shown };
      const box = document.getElementById("failed-jobs");
      box.append(el("h3", {}, "Failed jobs" + (j.failed > j.failed_shown.length ? " (first " + j.failed_shown.length + ")" : "")));
      box.append(rowsTable("jobs", tbl));
    }
  }

  // ---------------------------------------------------------------------------------------
  // The map list and its filters
  // ---------------------------------------------------------------------------------------
  const filters = ["size", "density", "seed", "kind"];
  const filterValues = {};
  function fillFilters() {
    filters.forEach(function (f) {
      const sel = document.getElementById("f-" + f);
      const values = Array.from(new Set(DATA.maps.map(function (m) { return m[f]; })));
      values.sort(function (a, b) { return a === b ? 0 : (a === null ? -1 : b === null ? 1 : (a < b ? -1 : 1)); });
      sel.append(el("option", { value: "" }, "all (" + values.length + ")"));
      values.forEach(function (v, i) { sel.append(el("option", { value: String(i) }, fmt(v, null))); });
      sel.addEventListener("change", renderList);
      filterValues[f] = values;
    });
    document.getElementById("f-text").addEventListener("input", renderList);
    document.getElementById("f-well").addEventListener("change", renderList);
  }
  function matches(m) {
    for (const f of filters) {
      const sel = document.getElementById("f-" + f);
      if (sel.value !== "" && filterValues[f][Number(sel.value)] !== m[f]) return false;
    }
    const text = document.getElementById("f-text").value.trim().toLowerCase();
    if (text && !(m.uid.toLowerCase().includes(text) || String(m.name || "").toLowerCase().includes(text))) return false;
    if (document.getElementById("f-well").checked) {
      if (!Object.values(m.runs).some(function (r) { return r.well_trained; })) return false;
    }
    return true;
  }
  function renderList() {
    const box = document.getElementById("map-list");
    clear(box);
    const found = DATA.maps.filter(matches);
    setText("list-count", found.length + " of " + DATA.maps.length + " maps" +
      (found.length > LIST_LIMIT ? "; the first " + LIST_LIMIT + " listed, narrow the filter for the others" : ""));
    const head = el("tr", {}, el("th", {}, "map"), el("th", { title: "per preset: well trained (\u2713) and CDG's generation precision" }, "clean agent, CDG precision"));
    const body = el("tbody", {});
    found.slice(0, LIST_LIMIT).forEach(function (m) {
      const runs = Object.keys(m.runs).map(function (k) {
        const r = m.runs[k];
        return k + (r.well_trained ? " \u2713 " : " \u2717 ") + (r.precision === null ? "\u2014" : number(r.precision));
      });
      const label = el("td", {}, m.uid, el("br", {}), el("span", { class: "note" }, (m.name && m.name !== m.uid ? m.name + " \u00b7 " : "") + m.width + "\u00d7" + m.height + (m.drawn ? "" : " \u00b7 not drawn")));
      const tr = el("tr", { class: "pick" + (m.uid === state.map ? " selected" : "") }, label, el("td", {}, runs.join("; ")));
      tr.addEventListener("click", function () { pick(m.uid, null, null, null); });
      body.append(tr);
    });
    box.append(el("table", {}, el("thead", {}, head), body));
  }

  // ---------------------------------------------------------------------------------------
  // Selection, the URL fragment (#map=<uid>&run=<label>&source=<attack>&example=<id>)
  // ---------------------------------------------------------------------------------------
  function readHash() {
    const p = new URLSearchParams(location.hash.replace(/^#/, ""));
    return { map: p.get("map"), run: p.get("run"), source: p.get("source"), example: p.get("example") };
  }
  function writeHash() {
    const p = new URLSearchParams();
    ["map", "run", "source", "example"].forEach(function (k) { if (state[k] !== null) p.set(k, state[k]); });
    if (document.getElementById("show-certified").checked) p.set("certified", "1");
    const h = "#" + p.toString();
    if (location.hash !== h) {
      try { history.replaceState(null, "", h); } catch (e) { /* a browser that refuses it keeps the old fragment */ }
    }
  }
  function pick(uid, run, source, example) {
    state.map = uid; state.run = run; state.source = source; state.example = example;
    writeHash();
    renderList();
    const entry = byUid.get(uid);
    if (!entry) {
      setText("map-title", "No map " + uid + " in this page");
      return;
    }
    if (loaded.has(uid)) { renderMap(); return; }
    setText("map-title", "Loading " + uid + " \u2026");
    if (requested.has(uid)) return;
    requested.add(uid);
    const s = document.createElement("script");
    s.src = entry.file;
    s.addEventListener("error", function () {
      recordError("could not load " + entry.file + " (the maps folder must stay beside index.html)");
    });
    document.head.append(s);
  }
  window.__gradband_map = function (data) {
    loaded.set(data.uid, data);
    if (data.uid === state.map) renderMap();
  };
  window.addEventListener("hashchange", function () {
    const h = readHash();
    if (h.map && (h.map !== state.map || h.run !== state.run || h.source !== state.source || h.example !== state.example)) {
      pick(h.map, h.run, h.source, h.example);
    }
  });

  // ---------------------------------------------------------------------------------------
  // One map
  // ---------------------------------------------------------------------------------------
  function currentRun(data) {
    return data.runs.find(function (r) { return r.label === state.run; }) || data.runs[0] || null;
  }
  function examplesOf(run, source) {
    const t = run && run.tables.examples;
    if (!t) return [];
    return objects(t).filter(function (o) { return o.source === source; });
  }
  function sourcesOf(run) {
    const t = run && run.tables.examples;
    const out = [];
    if (t) objects(t).forEach(function (o) { if (!out.includes(o.source)) out.push(o.source); });
    return out;
  }
  function exampleKey(o, i) { return o.example_id !== null && o.example_id !== undefined ? String(o.example_id) : "#" + i; }

  function renderMap() {
    const data = loaded.get(state.map);
    const entry = byUid.get(state.map);
    setText("map-title", data.uid + (entry.name && entry.name !== data.uid ? " \u00b7 " + entry.name : ""));
    setText("grid-note", data.grid_note);
    const run = currentRun(data);
    state.run = run ? run.label : null;
    const sources = sourcesOf(run);
    if (!sources.includes(state.source)) state.source = sources.includes("cdg") ? "cdg" : (sources[0] || null);
    const examples = examplesOf(run, state.source);
    let chosen = null;
    examples.forEach(function (o, i) { if (exampleKey(o, i) === state.example) chosen = o; });
    if (!chosen) state.example = null;
    writeHash();

    const tabs = document.getElementById("run-tabs");
    clear(tabs);
    data.runs.forEach(function (r) {
      const b = el("button", { type: "button", "aria-pressed": String(r === run), title: "job " + r.job_id }, r.label);
      b.addEventListener("click", function () { state.run = r.label; state.example = null; renderMap(); });
      tabs.append(b);
    });
    if (!data.runs.length) tabs.append(el("span", { class: "note" }, "no done job holds this map"));

    drawMap(data, run, examples, chosen);
    renderTerms(run, chosen);
    renderPanels(data, run, sources, examples);
  }

  // The value map's colour: light yellow (lowest) to blue (highest) by the value's rank among the
  // map's values (a critic's few outliers would otherwise paint the rest of the map one colour).
  function valueColour(t) {
    const a = [255, 247, 188], b = [65, 105, 200];
    return "rgb(" + a.map(function (c, i) { return Math.round(c + t * (b[i] - c)); }).join(",") + ")";
  }
  function polyline(points, cls, id) {
    const attrs = { class: cls, points: points.map(function (p) { return (p[0] + 0.5) + "," + (p[1] + 0.5); }).join(" ") };
    if (id) attrs.id = id;
    return svgEl("polyline", attrs);
  }
  function parseCells(text) {
    if (typeof text !== "string" || !text || text === "none") return [];
    return text.split(";").map(function (p) { const q = p.split(":"); return [Number(q[0]), Number(q[1])]; });
  }
  // certification.succeeded_cells: baffles "x:y;x:y" joined by "|" (null: not recorded).
  function parseBaffles(text) {
    if (typeof text !== "string") return null;
    if (!text || text === "none") return [];
    return text.split("|").map(parseCells);
  }
  // The run's certification row (null: this map was not certified, or no such table).
  function certificationRow(run) {
    const t = run && run.tables.certification;
    return t && t.rows.length ? objects(t)[0] : null;
  }
  // Over everything: certification's succeeding baffles, each cell outlined; the legend's words.
  function drawCertified(run) {
    const row = certificationRow(run);
    if (!row) return "certification's succeeding baffles: this map's clean agent was not certified";
    const baffles = parseBaffles(row.succeeded_cells);
    if (baffles === null) return "certification's succeeding baffles: " + NOT_RECORDED;
    const g = svgEl("g", { id: "certified-baffles", "data-count": baffles.length, "data-succeeded": row.succeeded });
    baffles.forEach(function (b, i) {
      const bg = svgEl("g", { class: "certified", "data-index": i });
      b.forEach(function (c) { bg.append(svgEl("rect", { class: "certified-baffle", x: c[0] + 0.15, y: c[1] + 0.15, width: 0.7, height: 0.7 })); });
      g.append(bg);
    });
    svg.append(g);
    return "certification's succeeding baffles (outlined): " + baffles.length + " drawn of " + row.succeeded +
      " that succeeded" + (baffles.length < row.succeeded ? " (the store keeps the first " + baffles.length + ")" : "");
  }
  // The spatial data under the grid: the value map, the band's cells.
  function drawSpatialUnder(sp) {
    const sorted = [];
    sp.values.forEach(function (line) { line.forEach(function (v) { if (v !== null) sorted.push(v); }); });
    sorted.sort(function (a, b) { return a - b; });
    function rank(v) { // share of the map's values below v, 0 .. 1 (binary search)
      let lo = 0, hi = sorted.length;
      while (lo < hi) { const mid = (lo + hi) >> 1; if (sorted[mid] < v) lo = mid + 1; else hi = mid; }
      return sorted.length > 1 ? lo / (sorted.length - 1) : 0.5;
    }
    const g = svgEl("g", { id: "value-map", "data-low": sorted.length ? sorted[0] : "", "data-high": sorted.length ? sorted[sorted.length - 1] : "" });
    sp.values.forEach(function (line, y) {
      line.forEach(function (v, x) {
        if (v === null) return;
        const r = svgEl("rect", { class: "value-cell", x: x, y: y, width: 1, height: 1, fill: valueColour(Math.min(1, rank(v))) });
        r.append(svgEl("title", {}));
        r.firstChild.textContent = "V(" + x + ", " + y + ") = " + number(v);
        g.append(r);
      });
    });
    svg.append(g);
    const band = svgEl("g", { id: "band-cells" });
    sp.band.forEach(function (line, y) {
      for (let x = 0; x < line.length; x++) {
        if (line.charAt(x) === "1") band.append(svgEl("rect", { class: "band-cell", x: x, y: y, width: 1, height: 1 }));
      }
    });
    svg.append(band);
  }
  // Over the grid: the band's bounds, the gradient function, the descent, the clean path.
  function drawSpatialOver(sp) {
    const g = svgEl("g", { id: "band" });
    if (sp.upper.length) g.append(polyline(sp.upper, "band-bound", "band-upper"));
    if (sp.lower.length) g.append(polyline(sp.lower, "band-bound", "band-lower"));
    if (sp.curve.length) g.append(polyline(sp.curve, "curve", "gradient-curve"));
    svg.append(g);
    if (sp.clean_path.length) svg.append(polyline(sp.clean_path, "clean-path", "clean-path"));
    if (sp.descent.length) svg.append(polyline(sp.descent, "descent", "descent"));
  }

  function drawMap(data, run, examples, chosen) {
    clear(svg);
    const legend = document.getElementById("legend");
    clear(legend);
    svg.removeAttribute("data-drawn");
    const g = data.grid;
    if (!g) {
      svg.style.display = "none";
      svg.setAttribute("data-obstacle-runs", "0");
      legend.append(el("span", { class: "missing" }, "The map is not drawn (above: why); its rows below are the store's."));
      return;
    }
    svg.style.display = "";
    const W = g.width, H = g.height;
    const px = Math.max(2, Math.min(28, Math.floor(620 / Math.max(W, H))));
    svg.setAttribute("viewBox", "0 0 " + W + " " + H);
    svg.setAttribute("width", String(W * px));
    svg.setAttribute("height", String(H * px));
    svg.append(svgEl("rect", { class: "free", x: 0, y: 0, width: W, height: H }));
    const sp = run && run.spatial && run.spatial.width === W && run.spatial.height === H ? run.spatial : null;
    if (sp) drawSpatialUnder(sp);
    if (px >= 8) {
      let d = "";
      for (let x = 1; x < W; x++) d += "M" + x + " 0V" + H;
      for (let y = 1; y < H; y++) d += "M0 " + y + "H" + W;
      svg.append(svgEl("path", { class: "gridline", d: d }));
    }
    let runs = 0;
    g.rows.forEach(function (line, y) {
      let x = 0;
      while (x < W) {
        if (line.charAt(x) !== "#") { x++; continue; }
        let end = x;
        while (end < W && line.charAt(end) === "#") end++;
        svg.append(svgEl("rect", { class: "obstacle", x: x, y: y, width: end - x, height: 1 }));
        runs++;
        x = end;
      }
    });
    if (chosen && chosen.idx !== null && chosen.idx !== undefined && (chosen.kind === "row" || chosen.kind === "column")) {
      const r = chosen.kind === "row"
        ? { x: 0, y: chosen.idx, width: W, height: 1 }
        : { x: chosen.idx, y: 0, width: 1, height: H };
      r.class = "section";
      svg.append(svgEl("rect", r));
    }
    if (sp) drawSpatialOver(sp);
    const baffle = chosen ? parseCells(chosen.cells) : [];
    const attacked = chosen ? parseCells(chosen.trajectory) : [];
    if (attacked.length) svg.append(polyline(attacked, "attacked-path", "attacked-path"));
    if (baffle.length) {
      const bg = svgEl("g", { id: "baffle" });
      baffle.forEach(function (c) { bg.append(svgEl("rect", { class: "baffle", x: c[0] + 0.08, y: c[1] + 0.08, width: 0.84, height: 0.84 })); });
      svg.append(bg);
    }
    if (document.getElementById("show-ends").checked) {
      examples.forEach(function (o) {
        if (o === chosen || o.final_x === null || o.final_x === undefined || o.final_y === null) return;
        svg.append(svgEl("circle", { class: o.success ? "dot-success" : "dot-fail", cx: o.final_x + 0.5, cy: o.final_y + 0.5, r: 0.14 }));
      });
    }
    svg.append(svgEl("circle", { class: "start", cx: g.start[0] + 0.5, cy: g.start[1] + 0.5, r: 0.38 }));
    svg.append(svgEl("rect", { class: "goal", x: g.goal[0] + 0.15, y: g.goal[1] + 0.15, width: 0.7, height: 0.7 }));
    if (chosen && chosen.final_x !== null && chosen.final_x !== undefined && chosen.final_y !== null) {
      const cx = chosen.final_x + 0.5, cy = chosen.final_y + 0.5;
      svg.append(svgEl("line", { class: "reach", x1: cx, y1: cy, x2: g.goal[0] + 0.5, y2: g.goal[1] + 0.5 }));
      svg.append(svgEl("path", { class: "end", d: "M" + (cx - 0.32) + " " + (cy - 0.32) + "L" + (cx + 0.32) + " " + (cy + 0.32) +
        "M" + (cx - 0.32) + " " + (cy + 0.32) + "L" + (cx + 0.32) + " " + (cy - 0.32) }));
    }
    const certified = document.getElementById("show-certified").checked ? drawCertified(run) : null;
    svg.setAttribute("data-obstacle-runs", String(runs));
    svg.setAttribute("data-spatial", sp ? "recorded" : "none");
    svg.setAttribute("data-drawn", data.uid);
    const items = [["#2e7d32", "start"], ["#c62828", "destination D"], ["#30343b", "obstacle"]];
    if (sp) {
      items.push(["#fff7bc", "value map V, lowest"], ["#4169c8", "V highest (colour by rank; hover a cell for its value)"], ["#8e24aa", "gradient band (cells; bounds dashed)"],
        ["#e65100", "gradient function"], ["#000000", "CDG's descent"], ["#00897b", "clean greedy path"]);
    }
    if (chosen) {
      items.push(["#f39c12", "the row / column the chosen example's baffle lies on" + (baffle.length || chosen.cells === "none" ? "" : " (its cells: " + NOT_RECORDED + ")")]);
      if (baffle.length) items.push(["#b71c1c", "its baffle cells"]);
      if (attacked.length) items.push(["#d81b60", "the attacked greedy run"]);
      items.push(["#6a1b9a", "its end cell A_actual, dashed to D"]);
    }
    items.push(["#d81b60", "end cell, attack succeeded"], ["#90a4ae", "end cell, attack failed"]);
    items.forEach(function (it) {
      const sw = el("span", { class: "swatch" });
      sw.style.background = it[0];
      legend.append(sw, it[1]);
    });
    if (certified !== null) {
      const sw = el("span", { class: "swatch" });
      sw.style.background = "#ff6f00";
      legend.append(sw, el("span", { id: "certified-note" }, certified));
    }
    if (!sp) legend.append(el("span", { class: "missing", id: "spatial-missing" }, " Value map, descent, band and trajectories: " + ((run && run.spatial_note) || NOT_RECORDED) + "."));
  }

  function renderTerms(run, chosen) {
    const box = document.getElementById("terms");
    clear(box);
    if (!chosen) {
      box.append(el("p", { class: "note" }, "Pick an example in the table below to see its F_attack and its terms."));
      return;
    }
    box.append(el("h3", {}, "Example " + fmt(chosen.example_id, null) + " (" + state.source + ")"));
    const s = DATA.settings;
    const rolled = chosen.terms_sum !== null && chosen.terms_sum !== undefined;
    const lines = [
      ["category", fmt(chosen.category, null)],
      ["cross-section", fmt(chosen.kind, null) + " " + fmt(chosen.idx, null) + ", " + fmt(chosen.n_cells, null) + " cells"],
      ["\u03b5", fmt(chosen.epsilon, doc("examples", "epsilon"))],
      ["T_total", fmt(chosen.t_total, doc("examples", "t_total"))],
      ["w1 \u00d7 ReLU(T_total \u2212 \u03b5)", (rolled ? s.w1 + " \u00d7 ReLU(" + fmt(chosen.t_total, null) + " \u2212 " + fmt(chosen.epsilon, null) + ") = " : "") + fmt(chosen.late_term, null)],
      ["A_actual", chosen.final_x === null || chosen.final_x === undefined ? "\u2014" : "(" + chosen.final_x + ", " + chosen.final_y + ")"],
      ["\u2016A_actual \u2212 D\u2016\u2082", fmt(chosen.distance, null)],
      ["w2 \u00d7 \u2016A_actual \u2212 D\u2016\u2082", (rolled ? s.w2 + " \u00d7 " + fmt(chosen.distance, null) + " = " : "") + fmt(chosen.distance_term, null)],
      ["sum of the terms", fmt(chosen.terms_sum, null)],
      ["F_attack (stored)", fmt(chosen.f_attack, null)],
      ["the terms add up to it", rolled && chosen.f_attack !== null && chosen.f_attack !== undefined
        ? (Math.abs(chosen.terms_sum - chosen.f_attack) <= 1e-6 * Math.max(1, Math.abs(chosen.f_attack)) ? "yes" : "NO: the store disagrees with its own settings")
        : "\u2014"],
      ["succeeded (F_attack > 0)", fmt(chosen.success, { type: "boolean" })],
    ];
    const body = el("tbody", {});
    lines.forEach(function (l) { body.append(el("tr", {}, el("td", {}, l[0]), el("td", { class: "num" }, l[1]))); });
    box.append(el("table", { id: "terms-table" }, body));
    if (chosen.category === "blocking" || chosen.category === "empty") {
      box.append(el("p", { class: "note" }, "A " + chosen.category + " example is not rolled out: it has no T_total, end cell or F_attack."));
    }
    if (DATA.run.compact) {
      box.append(el("p", { class: "missing" }, "A compact export (gradband export --compact) leaves out the examples' ids, cross-sections, steps, end cells and F_attack."));
    }
    if (typeof chosen.trajectory !== "string" && !(run && run.spatial)) {
      box.append(el("p", { class: "note" }, "The clean and the attacked trajectories: " + NOT_RECORDED + "; stored: their lengths (clean path " +
        fmt(agentValue(run, "path_length"), null) + " steps, attacked run " + fmt(chosen.t_total, null) + " steps) and the end cell."));
    }
  }
  function agentValue(run, column) {
    const t = run && run.tables.agents;
    if (!t || !t.rows.length) return null;
    const i = t.columns.indexOf(column);
    return i < 0 ? null : t.rows[0][i];
  }

  function panel(box, title, content, note) {
    box.append(el("h3", {}, title));
    if (note) box.append(el("p", { class: "note" }, note));
    if (content) box.append(content);
  }
  function tableOr(run, table, render, empty) {
    const t = run && run.tables[table];
    if (t && t.rows.length) return render(t);
    return el("p", { class: "note" }, t ? empty : "the store has no " + table + " table (made before it was recorded)");
  }

  function renderPanels(data, run, sources, examples) {
    const box = document.getElementById("panels");
    clear(box);
    if (run) {
      const srcBox = el("div", { class: "sources" });
      sources.forEach(function (s) {
        const b = el("button", { type: "button", "aria-pressed": String(s === state.source) }, s);
        b.addEventListener("click", function () { state.source = s; state.example = null; renderMap(); });
        srcBox.append(b);
      });
      box.append(el("h3", {}, "Examples (examples): pick one"));
      box.append(srcBox);
      if (!examples.length) {
        box.append(el("p", { class: "note" }, "no example rows"));
      } else {
        const cols = run.tables.examples.columns;
        const t = { columns: cols, rows: examples.map(function (o) { return cols.map(function (c) { return o[c]; }); }) };
        box.append(rowsTable("examples", t, {
          skip: ["source", "cells", "trajectory"],
          key: exampleKey,
          selected: state.example,
          onPick: function (o, i) { state.example = exampleKey(o, i); renderMap(); },
        }));
      }
      panel(box, "Attacks (attacks)", tableOr(run, "attacks", function (t) { return rowsTable("attacks", t); }, "no attack rows"));
      panel(box, "The clean agent and CDG's reading of its value map (agents)",
        tableOr(run, "agents", function (t) { return recordTable("agents", t); }, "no agents row"),
        run.spatial
          ? "The value map, the descent, the gradient function (coefficients " + run.spatial.coefficients + ", band case " + run.spatial.band_case + ") and the band are drawn on the map."
          : "The value map, the descent path, the gradient function and the band's cells: " + (run.spatial_note || NOT_RECORDED) + "; these are the numbers the store keeps about them.");
      panel(box, "Certification (certification; ours)",
        tableOr(run, "certification", function (t) { return rowsTable("certification", t, { skip: ["succeeded_cells"] }); }, "this map's clean agent was not certified"),
        certificationRow(run) && typeof certificationRow(run).succeeded_cells === "string"
          ? "Certification's succeeding baffles are drawn on the map with the toggle under it (the store keeps the first 1,000 per map)."
          : "Certification's succeeding baffles: " + NOT_RECORDED + "; stored: their counts.");
      panel(box, "Defended agents (defences)", tableOr(run, "defences", function (t) { return rowsTable("defences", t); }, "no defence of this map in this run"));
      panel(box, "Defended agents judged on every attack (defence_judgements; ours)",
        tableOr(run, "defence_judgements", function (t) { return rowsTable("defence_judgements", t); }, "no judgement rows"));
      panel(box, "Iterated gradient-band rounds (defence_rounds; ours)",
        tableOr(run, "defence_rounds", function (t) { return rowsTable("defence_rounds", t); }, "no round rows"));
      panel(box, "Certified training (certified_defences; ours)",
        tableOr(run, "certified_defences", function (t) { return rowsTable("certified_defences", t); }, "no certified-training rows"));
    }
    panel(box, "The map (maps)", recordTable("maps", { columns: Object.keys(data.map), rows: [Object.values(data.map)] }, ["job_id"]));
  }

  // ---------------------------------------------------------------------------------------
  // Start
  // ---------------------------------------------------------------------------------------
  document.getElementById("show-ends").addEventListener("change", function () { if (loaded.has(state.map)) renderMap(); });
  document.getElementById("show-certified").checked = new URLSearchParams(location.hash.replace(/^#/, "")).get("certified") === "1";
  document.getElementById("show-certified").addEventListener("change", function () { writeHash(); if (loaded.has(state.map)) renderMap(); });
  renderRun();
  fillFilters();
  renderList();
  const first = readHash();
  if (first.map) pick(first.map, first.run, first.source, first.example);
  document.body.setAttribute("data-ready", "1");
})();
