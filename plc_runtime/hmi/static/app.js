// tankrig operator HMI. Plain browser JavaScript: no build step, no library, no CDN.
//
// Data in: one EventSource (/api/events): a "snapshot" first, then the rig's MQTT messages.
// Data out: POST /api/cmd/<name> with an MQTT command body; the reply is shown as it came.
// Displays are drawn only from what the controller published (the retained "state"); a form
// holds what the operator is typing until the controller acknowledges or rejects it.
"use strict";

(() => {
  const $ = (id) => document.getElementById(id);
  const el = (tag, attrs, ...children) => {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (v === undefined || v === null || v === false) continue;
      if (k === "class") e.className = v;
      else if (k === "text") e.textContent = v;
      else if (k.startsWith("data-")) e.setAttribute(k, v);
      else if (k in e) e[k] = v;
      else e.setAttribute(k, v);
    }
    for (const c of children) if (c !== null && c !== undefined) e.append(c);
    return e;
  };
  const fmt = (x, d = 2) => (typeof x === "number" && isFinite(x) ? x.toFixed(d) : "—");
  const fmtg = (x) => {
    if (typeof x !== "number" || !isFinite(x)) return "—";
    const a = Math.abs(x);
    if (a !== 0 && (a < 1e-3 || a >= 1e5)) return x.toExponential(2);
    return String(Number(x.toPrecision(4)));
  };
  const fmtTime = (s) => {
    if (typeof s !== "number" || !isFinite(s)) return "—";
    const neg = s < 0; s = Math.abs(s);
    const h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), sec = Math.floor(s % 60);
    const p = (n) => String(n).padStart(2, "0");
    return (neg ? "-" : "") + (h > 0 ? `${h}:${p(m)}:${p(sec)}` : `${m}:${p(sec)}`);
  };
  const paramText = (params) => {
    const entries = Object.entries(params || {});
    if (!entries.length) return "";
    return entries.map(([k, v]) => `${k}=${Array.isArray(v) ? "[" + v.map(fmtg).join(", ") + "]"
      : typeof v === "number" ? fmtg(v) : String(v)}`).join(", ");
  };

  // ------------------------------------------------------------------ store
  const S = {
    state: null, schema: null, tuningSchema: null, status: null, health: null, tel: null,
    link: { sse: false, broker: false }, kpiRows: new Map(), tuneEvents: [], tuneResult: null,
    lastTelAt: 0, prefix: "", session: Math.random().toString(36).slice(2, 8), n: 0,
  };
  const MAX_POINTS = 40000;
  const T = { t: [], sp: [], pv: [], op: [], cmd: [], stem: [] };

  function addSample(d) {
    const t = d.t_s;
    if (typeof t !== "number") return;
    if (T.t.length && t < T.t[T.t.length - 1]) for (const k in T) T[k].length = 0; // restart
    T.t.push(t); T.sp.push(d.sp_cm); T.pv.push(d.pv_cm); T.op.push(d.op_pct);
    T.cmd.push(d.command_pct); T.stem.push(d.stem_pct);
    if (T.t.length > MAX_POINTS * 1.1) for (const k in T) T[k].splice(0, T.t.length - MAX_POINTS);
  }

  // ------------------------------------------------------------------ commands
  async function sendCommand(name, body, resultEl) {
    const id = `hmi-${S.session}-${++S.n}`;
    const full = { id, ...body };
    if (resultEl) { resultEl.className = "result pending"; resultEl.textContent = `sending ${name}…`; }
    let reply;
    try {
      const r = await fetch(`/api/cmd/${encodeURIComponent(name)}`, {
        method: "POST", headers: { "Content-Type": "application/json" },
        body: JSON.stringify(full), credentials: "same-origin",
      });
      reply = await r.json();
    } catch (err) {
      reply = { id, ok: false, reason: `HMI server not reachable: ${err}` };
    }
    if (resultEl) showReply(resultEl, reply);
    logCommand(name, full, reply);
    return reply;
  }

  function showReply(resultEl, reply) {
    if (reply.ok) {
      resultEl.className = "result ok";
      const at = reply.applied_at_scan !== null && reply.applied_at_scan !== undefined
        ? ` at scan ${reply.applied_at_scan}` : "";
      resultEl.textContent = `✓ acknowledged${at}`;
    } else {
      resultEl.className = "result err";
      resultEl.textContent = `✗ rejected: ${reply.reason || "no reason given"}`;
    }
    resultEl.dataset.ok = reply.ok ? "1" : "0";
    resultEl.dataset.id = reply.id || "";
  }

  function logCommand(name, body, reply) {
    const ul = $("log");
    const { id, ...rest } = body;
    const li = el("li", { class: reply.ok ? "ok" : "err" },
      el("span", { class: "when", text: new Date().toLocaleTimeString() }),
      el("span", { class: "what", text: `${name} ${JSON.stringify(rest)}` }),
      el("span", { class: "how", text: reply.ok ? `ok${reply.applied_at_scan != null ? " at scan " + reply.applied_at_scan : ""}` : reply.reason || "rejected" }));
    li.title = `id ${id}${reply.reason ? "\n" + reply.reason : ""}`;
    for (const none of ul.querySelectorAll("li.none")) none.remove();
    ul.prepend(li);
    while (ul.children.length > 40) ul.lastChild.remove();
  }

  // ------------------------------------------------------------------ forms from JSON schema
  // A field's text is sent as typed when it is not a number, so the controller (not the page)
  // decides what is valid and its reason is what the operator reads.
  function unwrap(prop) {
    if (prop && Array.isArray(prop.anyOf)) {
      const real = prop.anyOf.filter((p) => p.type !== "null");
      if (real.length === 1) {
        return { ...real[0], title: prop.title, description: prop.description,
                 default: prop.default, nullable: true };
      }
    }
    return prop || {};
  }

  function rangeHint(p) {
    const lo = p.minimum !== undefined ? `${p.minimum} ≤` : p.exclusiveMinimum !== undefined ? `${p.exclusiveMinimum} <` : "";
    const hi = p.maximum !== undefined ? `≤ ${p.maximum}` : p.exclusiveMaximum !== undefined ? `< ${p.exclusiveMaximum}` : "";
    return lo || hi ? `${lo} x ${hi}`.trim() : "";
  }

  function displayDefault(v) {
    if (v === undefined) return undefined;
    if (v === null) return "none";
    return Array.isArray(v) ? v.join(", ") : String(v);
  }

  // Builds inputs for one object schema; returns an object to read and fill them.
  function buildFields(container, objSchema, opts = {}) {
    container.replaceChildren();
    const props = (objSchema && objSchema.properties) || {};
    const required = new Set((objSchema && objSchema.required) || []);
    const skip = new Set(opts.skip || []);
    const only = opts.only ? new Set(opts.only) : null;
    const fields = [];
    for (const [key, raw] of Object.entries(props)) {
      if (skip.has(key) || (only && !only.has(key))) continue;
      const p = unwrap(raw);
      const isReq = required.has(key);
      const title = opts.labels && opts.labels[key] ? opts.labels[key] : key.replace(/_/g, "_\u200b");
      const desc = p.description || raw.description || "";
      let input, kind;
      const dflt = displayDefault(p.default);
      if (Array.isArray(p.enum) || p.type === "boolean" || p.const !== undefined) {
        kind = "enum";
        const values = p.type === "boolean" ? [true, false] : p.enum || [p.const];
        input = el("select", { id: `${opts.prefix}-${key}`, name: key });
        if (!isReq) input.append(el("option", { value: "", text: dflt !== undefined ? `${dflt} (default)` : "(default)" }));
        values.forEach((v, i) => input.append(el("option", { value: String(i), text: String(v) })));
        input._values = values;
      } else {
        kind = p.type === "array" ? "array" : p.type === "number" || p.type === "integer" ? "number"
          : p.type === "string" ? "string" : "json";
        input = el("input", { type: "text", id: `${opts.prefix}-${key}`, name: key,
          autocomplete: "off", spellcheck: false,
          inputMode: kind === "number" ? "decimal" : undefined,
          placeholder: isReq ? "required" : dflt !== undefined ? dflt : "" });
      }
      const hint = [rangeHint(p), p.type === "integer" ? "integer" : "", kind === "array" ? "comma-separated" : "",
                    kind === "json" ? "JSON" : "", !isReq && kind !== "enum" ? "empty: default" : ""].filter(Boolean).join(" · ");
      const row = el("label", { class: `field${isReq ? " req" : ""}`, title: desc },
        el("span", { class: "name" }, title, isReq ? el("i", { text: " *" }) : null),
        input,
        el("span", { class: "hint", text: [hint, desc].filter(Boolean).join(" — ") }));
      container.append(row);
      const f = { key, kind, input, p, isReq };
      input.addEventListener("input", () => { container._dirty = true; row.classList.add("edited"); });
      input.addEventListener("change", () => { container._dirty = true; row.classList.add("edited"); });
      f.row = row;
      fields.push(f);
    }
    const api = {
      fields,
      read() {
        const out = {};
        for (const f of fields) {
          const v = f.input.value.trim();
          if (f.kind === "enum") {
            if (v === "") continue;
            out[f.key] = f.input._values[Number(v)];
          } else if (v === "") {
            continue;
          } else if (f.kind === "number") {
            const n = Number(v);
            out[f.key] = v !== "" && isFinite(n) ? n : v;
          } else if (f.kind === "array") {
            out[f.key] = v.replace(/^\[|\]$/g, "").split(/[,;\s]+/).filter(Boolean)
              .map((x) => (isFinite(Number(x)) ? Number(x) : x));
          } else if (f.kind === "json") {
            try { out[f.key] = JSON.parse(v); } catch { out[f.key] = v; }
          } else {
            out[f.key] = v;
          }
        }
        return out;
      },
      fill(values) {
        for (const f of fields) {
          const has = values && Object.prototype.hasOwnProperty.call(values, f.key);
          const v = has ? values[f.key] : undefined;
          if (f.kind === "enum") {
            const i = has ? f.input._values.findIndex((x) => x === v) : -1;
            f.input.value = i >= 0 ? String(i) : f.isReq ? "0" : "";
          } else if (!has || v === null || v === undefined) {
            f.input.value = "";
          } else if (Array.isArray(v)) {
            f.input.value = v.join(", ");
          } else if (typeof v === "object") {
            f.input.value = JSON.stringify(v);
          } else {
            f.input.value = String(v);
          }
          f.row.classList.remove("edited");
        }
        container._dirty = false;
      },
      get dirty() { return !!container._dirty; },
      set dirty(v) { container._dirty = v; if (!v) fields.forEach((f) => f.row.classList.remove("edited")); },
    };
    return api;
  }

  // ------------------------------------------------------------------ controls
  const F = {};

  function commandSchema(name) {
    return (S.schema && S.schema.commands && S.schema.commands[name]) || { properties: {} };
  }

  function setupForms() {
    F.setpoint = buildFields($("setpoint-fields"), commandSchema("setpoint"),
      { prefix: "setpoint", skip: ["id", "reply_to"], labels: { value_cm: "Set-point, cm" } });
    F.pi = buildFields($("pi-fields"), commandSchema("pi"),
      { prefix: "pi", skip: ["id", "reply_to"], labels: { kc: "Kc (gain)", ti_s: "Ti, s", sp_weight: "SP weight b" } });
    F.mode = buildFields($("mode-fields"), commandSchema("mode"),
      { prefix: "mode", only: ["output_pct"], labels: { output_pct: "Manual OP, %" } });
    F.safe = buildFields($("safe-fields"), commandSchema("safe_action"),
      { prefix: "safe", skip: ["id", "reply_to"], labels: { action: "Action", output_pct: "Safe output, %" } });
    setupBlockForm("stiction", "stiction_models", "model");
    setupBlockForm("compensator", "compensators", "name");
    setupTuneForm();
    syncForms(true);
  }

  // stiction / compensator: a select of models and that model's parameter form
  function setupBlockForm(kind, schemaKey, nameField) {
    const select = $(`${kind}-name`);
    const models = (S.schema && S.schema[schemaKey]) || {};
    const current = select.value;
    select.replaceChildren(...Object.keys(models).map((n) => el("option", { value: n, text: n })));
    if (current && models[current]) select.value = current;
    const rebuild = () => {
      F[kind] = buildFields($(`${kind}-fields`), models[select.value], { prefix: `${kind}-param` });
      const active = S.state && S.state[kind];
      const activeName = active && (active[nameField] ?? active.name);
      F[kind].fill(activeName === select.value ? active.params : {});
      F[kind].modelDirty = activeName !== select.value;
    };
    select.onchange = () => { rebuild(); F[kind].dirty = true; F[kind].modelDirty = true; };
    F[`${kind}Rebuild`] = rebuild;
    rebuild();
  }

  const TUNE_MAIN = ["compensator", "taps", "population", "generations", "window_scans",
                     "settle_scans", "F", "CR", "seed", "w_energy", "w_stem"];

  function setupTuneForm() {
    const sch = S.tuningSchema || { properties: {} };
    F.tune = buildFields($("tune-fields"), sch, { prefix: "tune", only: TUNE_MAIN });
    const rest = Object.keys(sch.properties || {}).filter((k) => !TUNE_MAIN.includes(k) && k !== "method");
    F.tuneMore = buildFields($("tune-more"), sch, { prefix: "tune", only: rest });
    F.tune.fill({}); F.tuneMore.fill({});
  }

  // Re-fill the forms from the controller's state, except those being edited.
  function syncForms(force = false) {
    const st = S.state;
    if (!st) return;
    const maybe = (form, values) => { if (form && (force || !form.dirty)) form.fill(values); };
    maybe(F.setpoint, { value_cm: st.setpoint_cm });
    maybe(F.pi, st.pi || {});
    maybe(F.mode, { output_pct: st.manual_output_pct ?? (S.tel ? Number(S.tel.op_pct.toFixed(2)) : undefined) });
    maybe(F.safe, st.safe_action || {});
    for (const [kind, nameField] of [["stiction", "model"], ["compensator", "name"]]) {
      const f = F[kind];
      if (!f || (!force && f.dirty)) continue;
      const select = $(`${kind}-name`);
      const activeName = st[kind] && st[kind][nameField];
      if (activeName && select.value !== activeName) { select.value = activeName; F[`${kind}Rebuild`](); }
      else F[kind].fill(st[kind] ? st[kind].params : {});
    }
    $("setpoint-active").textContent = `active ${fmtg(st.setpoint_cm)} cm`;
    $("pi-active").textContent = st.pi ? `active Kc ${fmtg(st.pi.kc)}, Ti ${fmtg(st.pi.ti_s)} s, b ${fmtg(st.pi.sp_weight)}` : "";
  }

  function bindForms() {
    const submit = (formId, handler) => $(formId).addEventListener("submit", (ev) => { ev.preventDefault(); handler(); });
    const after = (form, reply) => { if (reply.ok) { form.dirty = false; syncForms(); } };
    submit("form-setpoint", async () => after(F.setpoint, await sendCommand("setpoint", F.setpoint.read(), $("setpoint-result"))));
    submit("form-pi", async () => after(F.pi, await sendCommand("pi", F.pi.read(), $("pi-result"))));
    submit("form-safe", async () => after(F.safe, await sendCommand("safe_action", F.safe.read(), $("safe-result"))));
    for (const b of document.querySelectorAll("#mode-buttons .seg")) {
      b.addEventListener("click", async () => {
        const body = { mode: b.dataset.mode };
        if (b.dataset.mode === "manual") Object.assign(body, F.mode.read());
        after(F.mode, await sendCommand("mode", body, $("mode-result")));
      });
    }
    submit("form-mode", async () => after(F.mode, await sendCommand("mode", { mode: "manual", ...F.mode.read() }, $("mode-result"))));
    submit("form-stiction", async () => {
      const reply = await sendCommand("stiction", { model: $("stiction-name").value, params: F.stiction.read() }, $("stiction-result"));
      after(F.stiction, reply);
    });
    submit("form-compensator", async () => {
      const reply = await sendCommand("compensator", { name: $("compensator-name").value, params: F.compensator.read() }, $("compensator-result"));
      after(F.compensator, reply);
    });
    $("form-record").addEventListener("submit", (ev) => ev.preventDefault());
    $("record-start").addEventListener("click", async () => {
      const file = $("record-file").value.trim();
      const reply = await sendCommand("record", file ? { action: "start", file } : { action: "start" }, $("record-result"));
      if (reply.ok && reply.file) $("record-result").textContent += ` — ${basename(reply.file)}`;
      refreshRecordings();
    });
    $("record-stop").addEventListener("click", async () => {
      const reply = await sendCommand("record", { action: "stop" }, $("record-result"));
      if (reply.ok) $("record-result").textContent += ` — ${reply.rows} rows in ${basename(reply.file)}`;
      refreshRecordings();
    });
    $("form-tune").addEventListener("submit", (ev) => ev.preventDefault());
    $("tune-start").addEventListener("click", async () => {
      const options = { ...F.tune.read(), ...F.tuneMore.read() };
      const reply = await sendCommand("tune", { method: "de", options }, $("tune-cmd-result"));
      if (reply.ok && reply.total_evaluations) $("tune-cmd-result").textContent += ` — ${reply.total_evaluations} evaluations`;
    });
    $("tune-cancel").addEventListener("click", () => sendCommand("tune_cancel", {}, $("tune-cmd-result")));
    $("kpi-now").addEventListener("click", () => sendCommand("kpi", {}, $("kpi-result")));
  }

  const basename = (p) => String(p || "").split(/[\\/]/).pop();

  async function refreshRecordings() {
    try {
      const r = await fetch("/api/recordings", { credentials: "same-origin" });
      const { files } = await r.json();
      const ul = $("recordings");
      const current = S.state && S.state.recording ? basename(S.state.recording) : null;
      ul.replaceChildren(...files.slice(0, 12).map((f) => el("li", { class: f.name === current ? "current" : "" },
        el("a", { href: f.url, download: f.name, text: f.name }),
        el("span", { class: "size", text: f.name === current ? "recording…" : `${(f.size / 1024).toFixed(1)} KiB` }))));
      if (!files.length) ul.append(el("li", { class: "none", text: "no recordings yet" }));
    } catch { /* the list is a convenience */ }
  }

  // ------------------------------------------------------------------ status displays
  function setPill(id, text, cls) {
    const p = $(id);
    p.textContent = text;
    p.className = `pill ${cls || ""}`;
  }

  function renderStatus() {
    const st = S.state;
    const online = S.status === "online";
    setPill("pill-rig", `controller ${S.status || "unknown"}`, online ? "good" : "alarm");
    const linkOk = S.link.sse && S.link.broker;
    setPill("pill-link", linkOk ? "link ok" : !S.link.sse ? "HMI server lost" : "broker lost", linkOk ? "good" : "alarm");
    if (st) {
      setPill("pill-mode", st.mode === "manual" ? `MANUAL ${fmt(st.manual_output_pct, 1)} %` : "AUTO", st.mode === "manual" ? "warn" : "neutral");
      $("mode-auto").classList.toggle("on", st.mode === "auto");
      $("mode-manual").classList.toggle("on", st.mode === "manual");
      $("mode-active").textContent = st.mode === "manual" ? `manual at ${fmt(st.manual_output_pct, 1)} %` : "in auto";
      $("pill-rec").hidden = !st.recording;
      $("pill-rec").title = st.recording || "";
      $("pill-tune").hidden = !st.tuning;
      $("pill-tune").className = "pill info";
      $("record-active").textContent = st.recording ? `→ ${basename(st.recording)}` : "not recording";
      const banner = $("banner");
      banner.hidden = !st.read_only;
      banner.textContent = st.read_only ? "Read-only: this controller accepts no commands (monitoring only)." : "";
      document.body.classList.toggle("read-only", !!st.read_only);
      if (!S.tel) $("scan").textContent = String(st.scan);
    }
    const tel = S.tel;
    const stale = tel && performance.now() - S.lastTelAt > 5000;
    if (tel) {
      const good = tel.quality === "good";
      setPill("pill-quality", stale ? "input stale" : `input ${tel.quality}`, stale ? "warn" : good ? "good" : "alarm");
      const alarms = tel.alarms || [];
      setPill("pill-alarms", alarms.length ? `${alarms.length} alarm${alarms.length > 1 ? "s" : ""}` : "no alarms", alarms.length ? "alarm" : "good");
    }
  }

  function renderReadouts() {
    const t = S.tel;
    if (!t) return;
    $("ro-pv").textContent = fmt(t.pv_cm, 2);
    $("ro-sp").textContent = fmt(t.sp_cm, 2);
    $("ro-op").textContent = fmt(t.op_pct, 1);
    $("ro-cmd").textContent = fmt(t.command_pct, 1);
    $("ro-stem").textContent = fmt(t.stem_pct, 1);
    $("ro-ma").textContent = fmt(t.current_ma, 2);
    $("scan").textContent = String(t.scan);
    $("simtime").textContent = fmtTime(t.t_s);
    const q = $("quality");
    q.textContent = t.quality;
    q.className = t.quality === "good" ? "q-good" : "q-bad";
    const ul = $("alarm-list");
    const alarms = t.alarms || [];
    const key = alarms.join("|");
    if (ul.dataset.key !== key) {
      ul.dataset.key = key;
      ul.replaceChildren(...(alarms.length ? alarms.map((a) => el("li", { class: "alarm", text: a.replace(/_/g, " ") }))
        : [el("li", { class: "none", text: "no active alarm" })]));
    }
  }

  function kvRows(container, rows) {
    container.replaceChildren(...rows.flatMap(([k, v, cls]) => [el("span", { class: "k", text: k }), el("b", { class: cls || "", text: v })]));
  }

  function renderHealth() {
    const h = S.health;
    if (!h) return;
    const bad = (x) => (x > 0 ? "warnv" : "");
    kvRows($("health"), [
      ["Scans", fmtg(h.scans)],
      ["Period", S.state ? `${fmtg(S.state.period_s)} s (${S.state.clock})` : "—"],
      ["Lateness p50 / p99", `${fmt(h.lateness_p50_ms, 2)} / ${fmt(h.lateness_p99_ms, 2)} ms`],
      ["Lateness max", `${fmt(h.lateness_max_ms, 2)} ms`],
      ["Scan time p50 / max", `${fmt(h.scan_duration_p50_ms, 2)} / ${fmt(h.scan_duration_max_ms, 2)} ms`],
      ["Overruns", fmtg(h.overruns), bad(h.overruns)],
      ["Skipped slots", fmtg(h.skipped_slots), bad(h.skipped_slots)],
      ["Read / write errors", `${h.read_errors} / ${h.write_errors}`, bad(h.read_errors + h.write_errors)],
      ["Bad-quality scans", String(h.bad_quality_scans), bad(h.bad_quality_scans)],
      ["Recorder dropped", String(h.recorder_dropped), bad(h.recorder_dropped)],
    ]);
  }

  function renderConfig() {
    const st = S.state;
    if (!st) return;
    const comp = st.compensator || {}, sti = st.stiction || {}, sa = st.safe_action || {};
    kvRows($("config"), [
      ["Set-point", `${fmtg(st.setpoint_cm)} cm`],
      ["Mode", st.mode === "manual" ? `manual, ${fmt(st.manual_output_pct, 1)} %` : "auto"],
      ["PI", st.pi ? `Kc ${fmtg(st.pi.kc)} · Ti ${fmtg(st.pi.ti_s)} s · b ${fmtg(st.pi.sp_weight)}` : "—"],
      ["Stiction", `${sti.model || "—"}${paramText(sti.params) ? "  (" + paramText(sti.params) + ")" : ""}`],
      ["Compensator", `${comp.name || "—"}${paramText(comp.params) ? "  (" + paramText(comp.params) + ")" : ""}`],
      ["Safe action", `${sa.action || "—"}${sa.action === "safe_output" ? " " + fmtg(sa.output_pct) + " %" : ""}`],
      ["Recording", st.recording ? basename(st.recording) : "off"],
      ["Tuning", st.tuning ? "running" : "idle"],
    ]);
    const ac = $("config").querySelectorAll("b")[4];
    if (ac) ac.id = "active-compensator";
    $("config").dataset.compensator = comp.name || "";
  }

  // ------------------------------------------------------------------ KPI table
  function renderKpi() {
    const tbody = $("kpi-table").tBodies[0];
    const rows = [...S.kpiRows.values()];
    if (!rows.length) return;
    const st = S.state;
    const activeKey = st ? JSON.stringify({ c: st.compensator, s: st.stiction }) : "";
    // rows are per compensator name; the active one is the row whose window used the active params
    tbody.replaceChildren(...rows.map((r) => {
      const k = r.kpi || {};
      const isActive = JSON.stringify({ c: r.compensator, s: r.stiction }) === activeKey;
      const comp = r.compensator || {}, sti = r.stiction || {};
      return el("tr", { class: isActive ? "active" : "" },
        el("td", { title: paramText(comp.params) }, el("b", { text: comp.name + (r.clean ? "" : " *") }),
          el("div", { class: "params", text: paramText(comp.params) })),
        el("td", { title: paramText(sti.params) }, sti.model || "—", el("div", { class: "params", text: paramText(sti.params) })),
        ...["ise", "iae", "var", "max_e", "energy", "stem_movements", "stem_travel"].map((m) => el("td", { class: "num", text: fmtg(k[m]) })),
        el("td", { class: "num", text: fmtg(k.samples ?? r.window) }),
        el("td", { class: "num", text: String(r.scan ?? "—") }));
    }));
  }

  // ------------------------------------------------------------------ tuning
  function renderTune() {
    const ev = S.tuneEvents[S.tuneEvents.length - 1];
    const res = S.tuneResult;
    const bar = $("tune-bar");
    if (ev) {
      const pct = ev.total_evaluations ? (100 * ev.evaluations) / ev.total_evaluations : 0;
      bar.style.width = `${Math.min(100, pct).toFixed(1)}%`;
      bar.className = `bar ${ev.status}`;
      $("tune-pct").textContent = `${ev.evaluations} / ${ev.total_evaluations}`;
      const eta = ev.status === "running" && ev.eta_wall_s != null ? ` · ETA ${fmtTime(ev.eta_wall_s)}` : "";
      $("tune-text").textContent = `${ev.status} · ${ev.event} · generation ${ev.generation}/${ev.generations}` +
        ` · best J ${fmtg(ev.best_score)}${eta}${ev.message ? " · " + ev.message : ""}`;
    }
    const out = $("tune-outcome");
    if (res && typeof res === "object") {
      const parts = [`Last run ${res.run_id || ""}: ${res.status}`];
      if (res.reason) parts.push(res.reason);
      if (res.best_params) parts.push(`best ${res.compensator} ${paramText(res.best_params)} (J ${fmtg(res.best_score)})`);
      if (typeof res.variance_reduction_pct === "number") parts.push(`variance −${fmt(res.variance_reduction_pct, 1)} %`);
      out.replaceChildren(el("span", { text: parts.join(" · ") }));
      for (const [key, label] of [["plot_file", "convergence plot"], ["history_file", "history JSON"]]) {
        if (res[key]) out.append(" ", el("a", { href: `/recordings/${basename(res[key])}`, download: basename(res[key]), text: label }));
      }
    }
    drawConvergence();
  }

  function convergencePoints() {
    // from the live progress events, else from the last result's history
    const pts = [];
    for (const e of S.tuneEvents) {
      if ((e.event === "evaluated" || e.event === "aborted") && typeof e.last_score === "number") {
        pts.push({ i: e.evaluations, score: e.last_score, failed: !!e.last_failed, best: e.best_score });
      }
    }
    if (!pts.length && S.tuneResult && Array.isArray(S.tuneResult.history)) {
      let best = Infinity;
      for (const r of S.tuneResult.history) {
        if (typeof r.score !== "number") continue;
        best = Math.min(best, r.score);
        pts.push({ i: r.evaluation + 1, score: r.score, failed: !!r.failed, best });
      }
    }
    return pts;
  }

  // ------------------------------------------------------------------ drawing
  const SERIES = [
    { key: "sp", label: "SP", unit: "cm", pane: 0, color: "#3c4450", dash: [6, 4], width: 1.6 },
    { key: "pv", label: "PV", unit: "cm", pane: 0, color: "#1565c0", width: 2 },
    { key: "op", label: "OP", unit: "%", pane: 1, color: "#e07b00", width: 1.5 },
    { key: "cmd", label: "OP compensated", unit: "%", pane: 1, color: "#8e44ad", width: 1.3 },
    { key: "stem", label: "Stem command", unit: "%", pane: 1, color: "#00897b", width: 1.5 },
  ];
  const DRAW_ORDER = ["cmd", "op", "stem", "sp", "pv"].map((k) => SERIES.find((s) => s.key === k));
  const hidden = new Set();
  let paused = null, hover = null, dirty = true;

  function setupLegend() {
    const lg = $("legend");
    lg.replaceChildren(...SERIES.map((s) => {
      const item = el("button", { type: "button", class: "lg", "data-key": s.key, title: `show/hide ${s.label}` },
        el("i", { class: s.dash ? "sw dash" : "sw" }), s.label, el("b", { class: "lv", id: `lv-${s.key}` }));
      item.querySelector(".sw").style.setProperty("--c", s.color);
      item.addEventListener("click", () => { hidden.has(s.key) ? hidden.delete(s.key) : hidden.add(s.key); item.classList.toggle("off"); dirty = true; });
      return item;
    }));
  }

  function fitCanvas(c) {
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(100, c.clientWidth), h = Math.max(80, c.clientHeight);
    if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) {
      c.width = Math.round(w * dpr); c.height = Math.round(h * dpr);
    }
    const ctx = c.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    return { ctx, w, h };
  }

  function niceTicks(lo, hi, n) {
    const span = hi - lo;
    if (!(span > 0)) return [lo];
    const raw = span / n, mag = Math.pow(10, Math.floor(Math.log10(raw)));
    const step = [1, 2, 2.5, 5, 10].map((m) => m * mag).find((s) => s >= raw) || 10 * mag;
    const out = [];
    for (let v = Math.ceil(lo / step) * step; v <= hi + 1e-9 * span; v += step) out.push(Number(v.toPrecision(12)));
    return out;
  }

  function timeTicks(lo, hi, n) {
    const steps = [1, 2, 5, 10, 15, 30, 60, 120, 300, 600, 900, 1800, 3600, 7200, 14400];
    const step = steps.find((s) => (hi - lo) / s <= n) || 28800;
    const out = [];
    for (let v = Math.ceil(lo / step) * step; v <= hi; v += step) out.push(v);
    return out;
  }

  function lowerBound(arr, x) {
    let lo = 0, hi = arr.length;
    while (lo < hi) { const mid = (lo + hi) >> 1; if (arr[mid] < x) lo = mid + 1; else hi = mid; }
    return lo;
  }

  function drawTrend() {
    const c = $("trend");
    const { ctx, w, h } = fitCanvas(c);
    ctx.clearRect(0, 0, w, h);
    const win = Number($("window").value);
    const n = T.t.length;
    let tEnd = paused !== null ? paused : n ? T.t[n - 1] : win;
    if (paused === null && tEnd < win) tEnd = win; // a young run fills the window from the left
    const tStart = tEnd - win;
    const i0 = Math.max(0, lowerBound(T.t, tStart) - 1);
    const i1 = paused !== null ? Math.min(n, lowerBound(T.t, tEnd) + 1) : n;
    const L = 54, R = 14, top = 10, gap = 26, bottom = 24;
    const paneH = [(h - top - gap - bottom) * 0.56, (h - top - gap - bottom) * 0.44];
    const paneY = [top, top + paneH[0] + gap];
    const X = (t) => L + ((t - tStart) / win) * (w - L - R);
    const panes = [0, 1].map((pi) => {
      let lo = Infinity, hi = -Infinity;
      for (const s of SERIES) {
        if (s.pane !== pi || hidden.has(s.key)) continue;
        const a = T[s.key];
        for (let i = i0; i < i1; i++) { const v = a[i]; if (v === null || v === undefined) continue; if (v < lo) lo = v; if (v > hi) hi = v; }
      }
      if (!isFinite(lo)) { lo = pi === 0 ? 0 : 0; hi = pi === 0 ? 30 : 100; }
      const minSpan = pi === 0 ? 1 : 5;
      if (hi - lo < minSpan) { const m = (hi + lo) / 2; lo = m - minSpan / 2; hi = m + minSpan / 2; }
      const pad = (hi - lo) * 0.08; lo -= pad; hi += pad;
      const y0 = paneY[pi], ph = paneH[pi];
      return { lo, hi, y0, ph, Y: (v) => y0 + ph - ((v - lo) / (hi - lo)) * ph };
    });
    ctx.font = "11px system-ui, sans-serif";
    ctx.lineWidth = 1;
    // panes, grid, y labels
    panes.forEach((p, pi) => {
      ctx.fillStyle = "#fbfcfd";
      ctx.fillRect(L, p.y0, w - L - R, p.ph);
      ctx.strokeStyle = "#e3e8ee";
      ctx.fillStyle = "#5b6673";
      ctx.textAlign = "right"; ctx.textBaseline = "middle";
      for (const v of niceTicks(p.lo, p.hi, pi === 0 ? 5 : 4)) {
        const y = Math.round(p.Y(v)) + 0.5;
        ctx.beginPath(); ctx.moveTo(L, y); ctx.lineTo(w - R, y); ctx.stroke();
        ctx.fillText(fmtg(v), L - 6, y);
      }
      ctx.save();
      ctx.translate(13, p.y0 + p.ph / 2); ctx.rotate(-Math.PI / 2);
      ctx.textAlign = "center"; ctx.fillStyle = "#3c4450";
      ctx.font = "600 11px system-ui, sans-serif";
      ctx.fillText(pi === 0 ? "Level, cm" : "Valve, %", 0, 0);
      ctx.restore();
      ctx.strokeStyle = "#c5cdd6";
      ctx.strokeRect(L + 0.5, p.y0 + 0.5, w - L - R - 1, p.ph - 1);
    });
    // x grid + labels
    ctx.textAlign = "center"; ctx.textBaseline = "top"; ctx.fillStyle = "#5b6673";
    for (const t of timeTicks(tStart, tEnd, Math.max(3, Math.floor((w - L - R) / 110)))) {
      const x = Math.round(X(t)) + 0.5;
      ctx.strokeStyle = "#e3e8ee";
      for (const p of panes) { ctx.beginPath(); ctx.moveTo(x, p.y0); ctx.lineTo(x, p.y0 + p.ph); ctx.stroke(); }
      ctx.fillText(fmtTime(t), x, panes[1].y0 + panes[1].ph + 6);
    }
    // series: min/max per pixel column, so fast oscillations stay visible
    let drawn = 0;
    for (const s of DRAW_ORDER) {
      if (hidden.has(s.key)) continue;
      const p = panes[s.pane], a = T[s.key];
      ctx.save();
      ctx.beginPath(); ctx.rect(L, p.y0, w - L - R, p.ph); ctx.clip();
      ctx.strokeStyle = s.color; ctx.lineWidth = s.width; ctx.setLineDash(s.dash || []);
      ctx.lineJoin = "round";
      ctx.beginPath();
      let pen = false, col = null, mn = 0, mx = 0, last = 0;
      const flush = () => { if (col === null) return; const ymn = p.Y(mn), ymx = p.Y(mx); if (!pen) { ctx.moveTo(col, p.Y(last)); pen = true; } ctx.lineTo(col, ymn); ctx.lineTo(col, ymx); ctx.lineTo(col, p.Y(last)); };
      for (let i = i0; i < i1; i++) {
        const v = a[i];
        if (v === null || v === undefined) { flush(); col = null; pen = false; continue; }
        const x = Math.round(X(T.t[i]));
        if (x !== col) { flush(); col = x; mn = mx = v; } else { if (v < mn) mn = v; if (v > mx) mx = v; }
        last = v; drawn++;
      }
      flush();
      ctx.stroke();
      ctx.restore();
    }
    // hover: cursor line and values
    if (hover && n) {
      const t = tStart + ((hover.x - L) / (w - L - R)) * win;
      const i = Math.min(n - 1, Math.max(0, lowerBound(T.t, t)));
      if (i >= i0 && i < i1 && hover.x >= L && hover.x <= w - R) {
        const x = X(T.t[i]);
        ctx.strokeStyle = "rgba(30,40,50,.45)"; ctx.setLineDash([3, 3]);
        ctx.beginPath(); ctx.moveTo(x, top); ctx.lineTo(x, panes[1].y0 + panes[1].ph); ctx.stroke(); ctx.setLineDash([]);
        const lines = [`t ${fmtTime(T.t[i])}`, ...SERIES.filter((s) => !hidden.has(s.key)).map((s) => `${s.label} ${fmt(T[s.key][i], s.unit === "cm" ? 2 : 1)} ${s.unit}`)];
        const bw = 150, bh = 8 + lines.length * 15, bx = x + 10 + bw > w - R ? x - 10 - bw : x + 10, by = top + 6;
        ctx.fillStyle = "rgba(255,255,255,.94)"; ctx.strokeStyle = "#c5cdd6";
        ctx.fillRect(bx, by, bw, bh); ctx.strokeRect(bx + 0.5, by + 0.5, bw, bh);
        ctx.textAlign = "left"; ctx.textBaseline = "top"; ctx.fillStyle = "#1f2933";
        lines.forEach((ln, k) => ctx.fillText(ln, bx + 8, by + 5 + k * 15));
      }
    }
    if (paused !== null) {
      ctx.fillStyle = "rgba(183,121,31,.9)"; ctx.textAlign = "right"; ctx.textBaseline = "top";
      ctx.font = "600 11px system-ui, sans-serif"; ctx.fillText("PAUSED", w - R - 6, top + 4);
    }
    c.dataset.points = String(drawn);
    c.dataset.tLast = n ? String(T.t[n - 1]) : "";
    if (n) for (const s of SERIES) { const v = T[s.key][n - 1]; const lv = $(`lv-${s.key}`); if (lv) lv.textContent = fmt(v, s.unit === "cm" ? 2 : 1); }
  }

  function drawConvergence() {
    const c = $("convergence");
    const { ctx, w, h } = fitCanvas(c);
    ctx.clearRect(0, 0, w, h);
    const pts = convergencePoints();
    const L = 54, R = 10, top = 10, bottom = 26;
    ctx.fillStyle = "#fbfcfd"; ctx.fillRect(L, top, w - L - R, h - top - bottom);
    ctx.strokeStyle = "#c5cdd6"; ctx.strokeRect(L + 0.5, top + 0.5, w - L - R - 1, h - top - bottom - 1);
    ctx.font = "11px system-ui, sans-serif"; ctx.fillStyle = "#5b6673";
    c.dataset.points = String(pts.length);
    if (!pts.length) {
      ctx.textAlign = "center"; ctx.textBaseline = "middle";
      ctx.fillText("convergence: score J per evaluation (appears during a tuning run)", L + (w - L - R) / 2, top + (h - top - bottom) / 2);
      return;
    }
    const total = Math.max(pts[pts.length - 1].i, (S.tuneEvents.at(-1) || {}).total_evaluations || 0, 2);
    const ok = pts.filter((p) => !p.failed).map((p) => p.score);
    let lo = Math.min(...(ok.length ? ok : pts.map((p) => p.score))), hi = Math.max(...(ok.length ? ok : pts.map((p) => p.score)));
    const useLog = lo > 0 && hi / lo > 30;
    const f = useLog ? Math.log10 : (v) => v;
    let flo = f(lo), fhi = f(hi);
    if (fhi - flo < 1e-12) { flo -= 0.5; fhi += 0.5; }
    const pad = (fhi - flo) * 0.1; flo -= pad; fhi += pad;
    const X = (i) => L + ((i - 1) / Math.max(1, total - 1)) * (w - L - R);
    const Y = (v) => { const y = top + (h - top - bottom) * (1 - (f(Math.max(v, useLog ? 1e-300 : -Infinity)) - flo) / (fhi - flo)); return Math.min(h - bottom - 2, Math.max(top + 2, y)); };
    ctx.textAlign = "right"; ctx.textBaseline = "middle";
    const logTicks = () => {
      const out = [];
      for (let d = Math.floor(flo); d <= Math.ceil(fhi); d++) {
        for (const m of fhi - flo < 2.5 ? [1, 2, 5] : [1]) { const v = d + Math.log10(m); if (v >= flo && v <= fhi) out.push(v); }
      }
      return out.length >= 2 ? out : niceTicks(flo, fhi, 4);
    };
    for (const v of useLog ? logTicks() : niceTicks(flo, fhi, 4)) {
      const y = Math.round(top + (h - top - bottom) * (1 - (v - flo) / (fhi - flo))) + 0.5;
      ctx.strokeStyle = "#e3e8ee"; ctx.beginPath(); ctx.moveTo(L, y); ctx.lineTo(w - R, y); ctx.stroke();
      ctx.fillText(fmtg(useLog ? Math.pow(10, v) : v), L - 6, y);
    }
    ctx.textAlign = "center"; ctx.textBaseline = "top";
    for (const i of niceTicks(1, total, 6)) if (X(i) < w - R - 80) ctx.fillText(String(Math.round(i)), X(i), h - bottom + 6);
    ctx.textAlign = "right"; ctx.fillText(`evaluation (of ${total})`, w - R, h - bottom + 6);
    ctx.textAlign = "left"; ctx.textBaseline = "top"; ctx.font = "600 11px system-ui, sans-serif";
    ctx.fillText(useLog ? "J (log)" : "J", 4, top); ctx.font = "11px system-ui, sans-serif";
    // candidates
    for (const p of pts) {
      const x = X(p.i), y = Y(p.score);
      if (p.failed) {
        ctx.strokeStyle = "#c62828"; ctx.lineWidth = 1.5;
        ctx.beginPath(); ctx.moveTo(x - 3, y - 3); ctx.lineTo(x + 3, y + 3); ctx.moveTo(x + 3, y - 3); ctx.lineTo(x - 3, y + 3); ctx.stroke();
      } else {
        ctx.fillStyle = "rgba(21,101,192,.45)"; ctx.beginPath(); ctx.arc(x, y, 2.8, 0, 2 * Math.PI); ctx.fill();
      }
    }
    // best so far
    ctx.strokeStyle = "#e07b00"; ctx.lineWidth = 2; ctx.beginPath();
    let best = Infinity, started = false;
    for (const p of pts) {
      if (!p.failed) best = Math.min(best, p.score);
      if (!isFinite(best)) continue;
      const x = X(p.i), y = Y(best);
      if (!started) { ctx.moveTo(x, y); started = true; } else { ctx.lineTo(x, y); }
    }
    ctx.stroke();
    $("conv-best").textContent = fmtg(best);
  }

  // ------------------------------------------------------------------ events
  function applySnapshot(s) {
    S.prefix = s.prefix;
    $("rig-id").textContent = s.rig_id;
    $("prefix").textContent = s.prefix;
    document.title = `tankrig HMI · ${s.rig_id}`;
    S.link.broker = !!(s.link && s.link.broker);
    S.status = s.status; S.state = s.state; S.health = s.health; S.tel = s.telemetry;
    if (S.tel) S.lastTelAt = performance.now();
    const schemaChanged = JSON.stringify(S.schema) !== JSON.stringify(s.schema) || !F.setpoint;
    S.schema = s.schema; S.tuningSchema = (s.schema && s.schema.tuning) || s.tuning_schema;
    for (const k in T) T[k].length = 0;
    const tr = s.trend || {};
    for (const k in T) if (Array.isArray(tr[k])) T[k].push(...tr[k]);
    S.kpiRows = new Map((s.kpi_rows || []).map((r) => [r.key, r]));
    S.tuneEvents = (s.tune && s.tune.events) || [];
    S.tuneResult = s.tune ? s.tune.result : null;
    if (schemaChanged) setupForms(); else syncForms();
    renderAll();
    refreshRecordings();
    document.body.dataset.ready = s.state ? "1" : "0";
  }

  function renderAll() {
    renderStatus(); renderReadouts(); renderHealth(); renderConfig(); renderKpi(); renderTune();
    dirty = true;
  }

  function connect() {
    const es = new EventSource("/api/events");
    es.addEventListener("open", () => { S.link.sse = true; renderStatus(); });
    es.addEventListener("error", () => { S.link.sse = false; renderStatus(); });
    const on = (name, fn) => es.addEventListener(name, (e) => { try { fn(JSON.parse(e.data)); } catch (err) { console.error(name, err); } });
    on("snapshot", applySnapshot);
    on("telemetry", (d) => { S.tel = d; S.lastTelAt = performance.now(); addSample(d); dirty = true; telDirty = true; });
    on("state", (d) => {
      const recChanged = !S.state || S.state.recording !== d.recording;
      S.state = d; syncForms(); renderStatus(); renderConfig(); renderKpi(); renderHealth();
      document.body.dataset.ready = "1";
      if (recChanged) refreshRecordings();
    });
    on("status", (d) => { S.status = d; renderStatus(); });
    on("health", (d) => { S.health = d; renderHealth(); });
    on("link", (d) => { S.link.broker = !!d.broker; renderStatus(); });
    on("schema", (d) => { if (JSON.stringify(d) !== JSON.stringify(S.schema)) { S.schema = d; S.tuningSchema = d.tuning || S.tuningSchema; setupForms(); } });
    on("kpi", (d) => { if (d.row) { S.kpiRows.delete(d.row.key); S.kpiRows.set(d.row.key, d.row); renderKpi(); } });
    on("tune_progress", (d) => { if (d.event === "started") S.tuneEvents = []; S.tuneEvents.push(d); tuneDirty = true; });
    on("tune_result", (d) => { S.tuneResult = d; tuneDirty = true; refreshRecordings(); });
  }

  let telDirty = false, tuneDirty = false;
  function frame() {
    if (telDirty) {
      renderReadouts(); renderStatus(); telDirty = false;
      if (F.mode && !F.mode.dirty && S.state && S.state.mode === "auto" && S.tel) F.mode.fill({ output_pct: Number(S.tel.op_pct.toFixed(1)) });
    }
    if (tuneDirty) { renderTune(); tuneDirty = false; }
    if (dirty) { drawTrend(); dirty = false; }
    requestAnimationFrame(frame);
  }

  function init() {
    setupLegend();
    bindForms();
    $("window").addEventListener("change", () => { dirty = true; });
    $("pause").addEventListener("click", () => {
      paused = paused === null ? (T.t.length ? T.t[T.t.length - 1] : 0) : null;
      $("pause").textContent = paused === null ? "Pause" : "Resume";
      $("pause").classList.toggle("on", paused !== null);
      dirty = true;
    });
    const c = $("trend");
    c.addEventListener("mousemove", (e) => { const r = c.getBoundingClientRect(); hover = { x: e.clientX - r.left }; dirty = true; });
    c.addEventListener("mouseleave", () => { hover = null; dirty = true; });
    window.addEventListener("resize", () => { dirty = true; tuneDirty = true; });
    setInterval(() => renderStatus(), 1000);
    setInterval(refreshRecordings, 15000);
    connect();
    requestAnimationFrame(frame);
  }

  document.addEventListener("DOMContentLoaded", init);
})();
