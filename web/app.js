// The shearcelld dashboard: runs list, a run's live page (series, profiles, snapshot, control,
// logs), submit, and a sweep view. Everything comes from the REST API (proto/openapi.json)
// with the tab's bearer token, kept in sessionStorage (gone when the tab closes). A read-scope
// token sees no controls (GET /v1 says the scope).
'use strict';

const state = { token: sessionStorage.getItem('shearcell-token') || '', scope: 'none',
                timers: [], streams: [],
                // the control change last announced (announceEffect)
                effect: { run: null, generation: 0, control: null, step: null, strain: null } };

// --- API --------------------------------------------------------------------------------------

class ApiError extends Error {
  constructor(status, problem) {
    super(problem && problem.detail ? problem.detail : `HTTP ${status}`);
    this.status = status;
    this.problem = problem || {};
  }
}

async function call(method, path, body, headers = {}) {
  const h = Object.assign({}, headers);
  if (state.token) h.Authorization = 'Bearer ' + state.token;
  let payload;
  if (body !== undefined) {
    payload = JSON.stringify(body);
    if (!h['Content-Type']) h['Content-Type'] = 'application/json';
  }
  const res = await fetch(path, { method, headers: h, body: payload });
  const text = await res.text();
  let json = null;
  try { json = text ? JSON.parse(text) : null; } catch (e) { json = null; }
  if (!res.ok) throw new ApiError(res.status, json);
  return { json, etag: res.headers.get('ETag') };
}
const get = (path) => call('GET', path).then((r) => r.json);

// Server-sent events read with fetch (EventSource cannot send a bearer token). Calls
// on(kind, data) per event; reconnects with Last-Event-ID until stopped.
function events(id, on) {
  const stream = { stopped: false, last: '0', controller: null };
  const run = async () => {
    while (!stream.stopped) {
      stream.controller = new AbortController();
      try {
        const h = { 'Last-Event-ID': stream.last };
        if (state.token) h.Authorization = 'Bearer ' + state.token;
        const res = await fetch(`/v1/runs/${id}/events`, { headers: h, signal: stream.controller.signal });
        if (!res.ok) throw new ApiError(res.status, null);
        const reader = res.body.getReader();
        const decoder = new TextDecoder();
        let buffer = '';
        for (;;) {
          const { value, done } = await reader.read();
          if (done) break;
          buffer += decoder.decode(value, { stream: true });
          let end;
          while ((end = buffer.indexOf('\n\n')) >= 0) {
            const frame = buffer.slice(0, end);
            buffer = buffer.slice(end + 2);
            let kind = 'message', data = '';
            for (const line of frame.split('\n')) {
              if (line.startsWith('event:')) kind = line.slice(6).trim();
              else if (line.startsWith('data:')) data += line.slice(5).trim();
              else if (line.startsWith('id:')) stream.last = line.slice(3).trim();
            }
            if (data) { try { on(kind, JSON.parse(data)); } catch (e) { console.warn('event', e); } }
          }
        }
        return;  // the server ends the stream once the run is over
      } catch (e) {
        if (stream.stopped) return;
        await new Promise((r) => setTimeout(r, 2000));
      }
    }
  };
  run();
  stream.stop = () => { stream.stopped = true; if (stream.controller) stream.controller.abort(); };
  state.streams.push(stream);
  return stream;
}

// --- helpers ----------------------------------------------------------------------------------

const el = (tag, attrs = {}, ...children) => {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === 'class') e.className = v;
    else if (k.startsWith('on')) e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return e;
};
const view = () => document.getElementById('view');
function notice(text, error = false) {
  const n = document.getElementById('notice');
  n.textContent = text;
  n.className = error ? 'error' : '';
}
// A control change in effect, announced from whichever comes first, the run's status taking
// the generation (the control form's refresh, which knows the control) or the run's control
// event (the stream, which knows the step), and completed by the other: one text, whatever
// their order.
function announceEffect(fields) {
  const effect = state.effect;
  if (fields.run !== effect.run || fields.generation !== effect.generation)
    Object.assign(effect, { control: null, step: null, strain: null });
  Object.assign(effect, fields);
  const c = effect.control;
  notice(`generation ${effect.generation} in effect` +
         (effect.step != null ? ` at step ${effect.step} (strain ${digits(effect.strain, 4)})` : '') +
         (c ? ` (pressure ${c.pressure}${c.protocol ? `, ${driveText(c)} in force` : ''})` : ''));
}
function every(ms, f) { f(); state.timers.push(setInterval(f, ms)); }
function leave() {
  state.timers.forEach(clearInterval);
  state.timers = [];
  state.streams.forEach((s) => s.stop());
  state.streams = [];
}
function digits(x, d = 4) {
  if (x === null || x === undefined || !isFinite(x)) return '–';
  return Math.abs(x) >= 1e4 ? x.toExponential(3) : Number(x).toPrecision(d);
}
// "value ± error", "± ?" while the error cannot be estimated (as the CLI prints it).
function withError(b) {
  if (!b || b.value === null || b.value === undefined) return '–';
  return `${digits(b.value)} ± ${b.error === null || b.error === undefined ? '?' : digits(b.error, 2)}`;
}
const bulk = (run, key) => ((run.status.observables || {}).bulk || {})[key];
function verdict(run) {
  const s = (run.status.statistics || {}).steady_state;
  return s ? s.verdict : '–';
}
const target = (run) => ((run.spec.scene || {}).run || {}).shear_strain;
// A run ends at run.shear_strain or run.max_time, whichever comes first (a jammed wall under
// stress control shears no strain): the progress and its label follow both.
function progress(run) {
  const cap = target(run) || 0;
  const maxTime = ((run.spec.scene || {}).run || {}).max_time || 0;
  const time = (run.status.statistics || {}).shear_time;
  let done = cap > 0 ? run.status.strain / cap : 0;
  let text = `${digits(run.status.strain, 3)} / ${cap}`;
  if (maxTime > 0 && typeof time === 'number') {
    done = Math.max(done, time / maxTime);
    text += `, time ${time.toFixed(0)} / ${maxTime}`;
  }
  return { done: Math.min(1, Math.max(0, done)), text };
}

// --- login ------------------------------------------------------------------------------------

async function whoami() {
  try {
    const info = await get('/v1');
    state.scope = info.access ? info.access.scope : 'admin';
    document.getElementById('who').textContent =
      info.access && info.access.tokens ? `scope: ${state.scope}` : 'no token needed';
    notice('');
  } catch (e) {
    state.scope = 'none';
    document.getElementById('who').textContent = '';
    notice(e.status === 401 ? 'This daemon needs a token: enter it above.' : e.message, true);
  }
  document.body.classList.toggle('read-only', state.scope === 'read' || state.scope === 'none');
}

// --- runs list --------------------------------------------------------------------------------

function runsView() {
  const filter = el('input', { placeholder: 'label filter, e.g. lab=grenoble', id: 'filter' });
  filter.value = sessionStorage.getItem('shearcell-filter') || '';
  const body = el('tbody');
  const table = el('table', { id: 'runs' },
    el('thead', {}, el('tr', {}, ...['run', 'name', 'state', 'labels', 'progress', 'steady', 'mu*',
                                      'nu', 'I'].map((h) => el('th', {}, h)))), body);
  view().append(el('p', {}, filter), table);
  const refresh = async () => {
    sessionStorage.setItem('shearcell-filter', filter.value);
    const q = filter.value ? `?label_selector=${encodeURIComponent(filter.value)}` : '';
    try {
      const list = await get(`/v1/runs${q}`);
      body.replaceChildren(...list.runs.map((r) => {
        const { done, text } = progress(r);
        return el('tr', { 'data-run': r.metadata.id },
          el('td', {}, el('a', { href: `#/run/${r.metadata.id}` }, r.metadata.id)),
          el('td', {}, r.spec.scene.name || ''),
          el('td', { class: `state-${r.status.state}` }, r.status.state),
          el('td', {}, ...Object.entries(r.metadata.labels || {}).map(([k, v]) => el('span', { class: 'label' }, `${k}=${v}`))),
          el('td', {}, el('span', { class: 'bar' }, el('i', { style: `width:${(100 * done).toFixed(0)}%` })),
             text),
          el('td', {}, verdict(r)),
          el('td', { class: 'num mu' }, withError(bulk(r, 'friction'))),
          el('td', { class: 'num nu' }, withError(bulk(r, 'solid_fraction'))),
          el('td', { class: 'num inertial' }, withError(bulk(r, 'inertial_number'))));
      }));
      if (!list.runs.length) body.append(el('tr', {}, el('td', { colspan: 9, class: 'muted' }, 'no runs')));
    } catch (e) { notice(e.message, true); }
  };
  filter.addEventListener('change', refresh);
  every(2000, refresh);
}

// --- a run ------------------------------------------------------------------------------------

// Series of the observables page (name in /observables, label, unit).
const SERIES = [['friction', 'μ* (central layer)', ''], ['solid_fraction', 'ν', ''],
                ['inertial_number', 'I (central layer)', ''],
                ['height', 'H', 'd'], ['wall_pressure', 'P_w', 'm/T²'],
                ['kinetic_energy', 'E_c', 'm d²/T²']];
// The monitor's series of each (status.statistics.steady_state.series), for the mean ± error band.
const MONITORED = { friction: 'friction', solid_fraction: 'solid_fraction', height: 'height',
                    kinetic_energy: 'kinetic_energy' };
// Stress control (issue 18), against the shear time in sqrt(m/P): a jammed wall shears no
// strain, so these are not against strain. (name, label, unit, log scale)
const STRESS = [['wall_velocity', 'wall velocity V', 'd/T', false],
                ['stress_ratio', 'S/P applied and μ* measured at the wall', '', false],
                ['wall_inertial_number', 'I_w of the Flowing / Jammed criterion', '', true]];
// The condition's shading: jammed blue, flowing green (unknown: none).
const FLOW_SHADE = { jammed: 'rgba(21,101,192,0.14)', flowing: 'rgba(46,125,50,0.10)' };
const finite = (x) => (Number.isFinite(x) ? x : null);
const PROFILES = [['solid_fraction', 'ν(y)'], ['velocity_x', 'v_x(y)  [d/T]'],
                  ['shear_rate', 'γ̇(y)  [1/T]'], ['rotation', 'ω(y)  [1/T]'], ['friction', 'μ*(y)'],
                  ['inertial_number', 'I(y)']];

function runView(id) {
  const head = el('h2', {}, id);
  const cards = el('div', { class: 'cards' });
  const controls = controlForm(id);
  const charts = el('div', { class: 'grid' });
  const profiles = el('div', { class: 'grid' });
  const canvas = el('canvas', { class: 'snapshot', width: 900, height: 420 });
  const logs = el('div', { class: 'logs' });
  const stressHead = el('h3', { id: 'stress-head', hidden: '' },
                        'Stress control against shear time [√(m/P)]');
  const band = el('p', { id: 'flow-band', class: 'muted', hidden: '' });
  const stress = el('div', { class: 'grid', id: 'stress-charts', hidden: '' });
  view().append(head, cards, controls.form, el('h3', {}, 'Time series against shear strain'), charts,
                stressHead, band, stress,
                el('h3', {}, 'Profiles (latest window)'), profiles,
                el('h3', {}, 'Snapshot'), el('div', { class: 'panel' }, canvas, el('p', { id: 'snapshot-caption', class: 'muted' })),
                el('h3', {}, 'Logs'), logs);
  const data = { since: 0, rows: [], steady_since: null, monitor: {}, changes: [], protocol: null,
                 root_pressure: 1 };
  const graphs = {};
  for (const [key, label, unit] of SERIES) {
    const div = el('div', { class: 'chart', id: `chart-${key}` });
    charts.append(el('div', { class: 'panel' }, el('h3', {}, unit ? `${label} [${unit}]` : label), div));
    graphs[key] = { div, graph: null };
  }
  const stressGraphs = {};
  for (const [key, label, unit] of STRESS) {
    const div = el('div', { class: 'chart', id: `chart-${key}` });
    stress.append(el('div', { class: 'panel' }, el('h3', {}, unit ? `${label} [${unit}]` : label), div));
    stressGraphs[key] = { div, graph: null };
  }
  // Shear time in sqrt(m/P) of the scene's P, from the first shear sample.
  const shearTime = (r) => (r.time - data.rows[0].time) * data.root_pressure;
  const flowShade = (key) => (ctx, area, g) => {
    // Jammed and Flowing as bands; the protocol's mu_start and mu_stop as dashed lines.
    let from = null;
    for (let i = 0; i <= data.rows.length; i++) {
      const r = data.rows[i];
      if (from !== null && (!r || r.flow !== data.rows[from].flow)) {
        const shade = FLOW_SHADE[data.rows[from].flow];
        if (shade) {
          const x0 = g.toDomXCoord(shearTime(data.rows[from]));
          const x1 = g.toDomXCoord(shearTime(data.rows[Math.max(from, i - 1)]));
          ctx.fillStyle = shade;
          ctx.fillRect(x0, area.y, Math.max(1, x1 - x0), area.h);
        }
        from = null;
      }
      if (r && from === null) from = i;
    }
    const p = data.protocol;
    if (key !== 'stress_ratio' || !p) return;
    ctx.setLineDash([6, 4]);
    for (const [value, colour] of [[p.mu_start, 'rgba(230,81,0,0.9)'], [p.mu_stop, 'rgba(106,27,154,0.9)']]) {
      if (!Number.isFinite(value)) continue;
      const y = g.toDomYCoord(value);
      ctx.strokeStyle = colour;
      ctx.beginPath(); ctx.moveTo(area.x, y); ctx.lineTo(area.x + area.w, y); ctx.stroke();
    }
    ctx.setLineDash([]);
  };
  // The condition's periods, in words, under the stress charts' heading.
  const flowPeriods = () => {
    const periods = [];
    for (const r of data.rows) {
      const last = periods[periods.length - 1];
      if (last && last.flow === r.flow) last.to = shearTime(r);
      else periods.push({ flow: r.flow, from: shearTime(r), to: shearTime(r) });
    }
    // The last six (near the threshold I_w flickers across it sample by sample).
    const shown = periods.slice(-6).map((q) => `${q.flow} ${digits(q.from, 3)}–${digits(q.to, 3)}`);
    return (periods.length > 6 ? `(${periods.length - 6} earlier) … ` : '') + shown.join(', ');
  };
  const drawStress = () => {
    if (!data.rows.some((r) => Number.isFinite(r.stress_ratio))) return;  // velocity control only
    for (const e of [stressHead, band, stress]) e.hidden = false;
    band.textContent = `Flowing (green) / Jammed (blue) by the wall's I_w: ${flowPeriods()}` +
      (data.protocol ? `; protocol ${data.protocol.kind} ${data.protocol.from} → ${data.protocol.to}: ` +
        `μ_start ${digits(data.protocol.mu_start)} (orange), μ_stop ${digits(data.protocol.mu_stop)} (purple)` : '');
    // From a little before the first stress-controlled sample (a run switched to it late
    // would otherwise show mostly its velocity-controlled past).
    const first = data.rows.find((r) => Number.isFinite(r.stress_ratio));
    const t0 = shearTime(first), t1 = shearTime(data.rows[data.rows.length - 1]);
    const span = [Math.max(0, t0 - 0.1 * (t1 - t0 || 1)), Math.max(t1, t0 + 1e-9)];
    for (const [key, label, , log] of STRESS) {
      let rows, labels, range = null, extra = {};
      if (key === 'stress_ratio') {
        // The wall's S_w/P_w, a running mean over 10 samples (one sample of a small cell is
        // noise of order 1), against the applied S/P.
        labels = ['t', 'S/P applied', 'μ* = S_w/P_w (wall, mean of 10 samples)'];
        const wall = data.rows.map((r) => (r.wall_pressure ? finite(r.wall_shear_stress / r.wall_pressure) : null));
        rows = data.rows.map((r, i) => {
          const recent = wall.slice(Math.max(0, i - 9), i + 1).filter((x) => x !== null);
          return [shearTime(r), finite(r.stress_ratio),
                  recent.length ? recent.reduce((a, b) => a + b, 0) / recent.length : null];
        });
        extra = { colors: ['#e65100', '#00796b'], series: { 'S/P applied': { strokeWidth: 2.5 } } };
        // The range of the applied and the wall's: the central layer's spikes would flatten them.
        const v = rows.flatMap((r) => [r[1], r[2]]).filter((x) => x !== null)
          .concat([data.protocol && data.protocol.mu_start, data.protocol && data.protocol.mu_stop]
            .filter(Number.isFinite)).sort((a, b) => a - b);
        if (v.length) {
          const lo = v[Math.floor(0.01 * (v.length - 1))], hi = v[Math.ceil(0.99 * (v.length - 1))];
          const pad = 0.2 * (hi - lo || Math.abs(hi) || 1);
          range = [lo - pad, hi + pad];
        }
      } else {
        labels = ['t', label];
        if (log) extra = { axes: { y: { axisLabelWidth: 64, axisLabelFormatter: (x) => Number(x).toExponential(0) } } };
        rows = data.rows.map((r) => [shearTime(r), log && !(r[key] > 0) ? null : finite(r[key])]);
      }
      if (!rows.some((r) => r.slice(1).some((x) => x !== null))) continue;
      const g = stressGraphs[key];
      if (!g.div.isConnected) return;
      const options = { file: rows, valueRange: range, dateWindow: span };
      if (!g.graph) {
        g.graph = new Dygraph(g.div, rows, Object.assign({ labels, xlabel: 'shear time [√(m/P)]',
          logscale: log, underlayCallback: flowShade(key), legend: 'follow', strokeWidth: 1,
          valueRange: range, dateWindow: span }, extra));
      } else {
        g.graph.updateOptions(options);
      }
    }
  };
  const shade = (key) => (canvasCtx, area, g) => {
    // The steady part, shaded; its mean ± error as a band; control changes as red lines.
    if (data.steady_since !== null) {
      const x0 = g.toDomXCoord(data.steady_since);
      canvasCtx.fillStyle = 'rgba(46,125,50,0.08)';
      canvasCtx.fillRect(x0, area.y, area.x + area.w - x0, area.h);
      const m = data.monitor[MONITORED[key]];
      if (m && m.error !== null && m.error !== undefined && isFinite(m.mean)) {
        const y0 = g.toDomYCoord(m.mean + m.error), y1 = g.toDomYCoord(m.mean - m.error);
        canvasCtx.fillStyle = 'rgba(46,125,50,0.25)';
        canvasCtx.fillRect(x0, y0, area.x + area.w - x0, Math.max(1, y1 - y0));
      }
    }
    canvasCtx.strokeStyle = 'rgba(198,40,40,0.8)';
    for (const c of data.changes) {
      const x = g.toDomXCoord(c.strain);
      canvasCtx.beginPath(); canvasCtx.moveTo(x, area.y); canvasCtx.lineTo(x, area.y + area.h); canvasCtx.stroke();
    }
  };
  const draw = () => {
    for (const [key, label] of SERIES) {
      // (Number.isFinite: a time sample of stress control has null bulk values.)
      const rows = data.rows.filter((r) => Number.isFinite(r[key]) && r.strain > 0).map((r) => [r.strain, r[key]]);
      if (!rows.length) continue;
      const g = graphs[key];
      if (!g.div.isConnected) return;  // the page was left while a refresh was on its way
      // The y range of the 1st to 99th percentile, widened by a fifth: a few collisional spikes
      // (mu* of the central layer reaches 30 for one sample) would flatten the rest.
      const sorted = rows.map((r) => r[1]).sort((a, b) => a - b);
      const lo = sorted[Math.floor(0.01 * (sorted.length - 1))], hi = sorted[Math.ceil(0.99 * (sorted.length - 1))];
      const pad = 0.2 * (hi - lo || Math.abs(hi) || 1);
      const range = [lo - pad, hi + pad];
      if (!g.graph) {
        g.graph = new Dygraph(g.div, rows, { labels: ['strain', label], xlabel: 'shear strain',
          underlayCallback: shade(key), legend: 'follow', strokeWidth: 1, valueRange: range });
      } else {
        g.graph.updateOptions({ file: rows, valueRange: range });
      }
    }
  };
  const strainAtStep = (step) => {
    let best = null;
    for (const r of data.rows) if (r.step <= step) best = r.strain;
    return best;
  };
  const refresh = async () => {
    try {
      const run = await get(`/v1/runs/${id}`);
      controls.update(run);
      head.replaceChildren(`${run.spec.scene.name || 'run'} `, el('span', { class: 'muted' }, id), ' ',
                           el('span', { class: `state-${run.status.state}`, id: 'run-state' }, run.status.state));
      const s = (run.status.statistics || {}).steady_state || {};
      data.steady_since = s.verdict === 'steady' && s.steady_since !== undefined ? s.steady_since : null;
      data.monitor = s.series || {};
      const precision = (run.status.statistics || {}).precision;
      data.protocol = (run.status.statistics || {}).protocol || null;
      data.root_pressure = Math.sqrt((((run.spec.scene || {}).control || {}).pressure) || 1);
      const last = data.rows.length ? data.rows[data.rows.length - 1] : {};
      const c = run.spec.control || {};
      const stressed = c.stress_ratio !== undefined || c.shear_stress !== undefined ||
        Number.isFinite(last.stress_ratio);
      cards.replaceChildren(
        card('strain', `${digits(run.status.strain, 4)} / ${target(run)}`, 'strain'),
        card('steady', `${s.verdict || '–'}${data.steady_since !== null ? ' since ' + digits(data.steady_since, 3) : ''}`, 'verdict'),
        card('μ*', withError(bulk(run, 'friction')), 'mu'),
        card('ν', withError(bulk(run, 'solid_fraction')), 'nu'),
        card('I', withError(bulk(run, 'inertial_number')), 'inertial'),
        card('H [d]', withError((run.status.observables || {}).height), 'height'),
        card('steps/s', digits(run.status.steps_per_second, 3), 'speed'),
        card('drive', driveText(run.spec.control || {}), 'drive'),
        card('generation', `${run.metadata.generation} (in effect: ${run.status.observed_generation})`, 'generation'),
        ...(precision && precision.strain_needed !== undefined && precision.strain_needed !== null
          ? [card('strain still needed', digits(precision.strain_needed, 3), 'needed')] : []),
        ...(stressed ? [card('flow', flowText(run), 'flow'),
                        card('V [d/T]', digits(last.wall_velocity), 'wall-velocity'),
                        card('S/P applied', digits(last.stress_ratio), 'stress-ratio')] : []),
        ...(data.protocol ? protocolCards(data.protocol) : []));
      const page = await get(`/v1/runs/${id}/observables?since_step=${data.since}`);
      const cols = page.columns || {};
      const n = (cols.step || []).length;
      for (let i = 0; i < n; i++) {
        const row = {};
        for (const k of Object.keys(cols)) row[k] = cols[k][i];
        data.rows.push(row);
      }
      if (page.next_since_step !== undefined) data.since = page.next_since_step;
      draw();
      drawStress();
      const logPage = await get(`/v1/runs/${id}/logs`);
      logs.replaceChildren(...(logPage.items || []).slice(-200).map((l) =>
        el('div', {}, `${l.wall_time || ''} ${l.level} step ${l.step}: ${l.message}`)));
      // Control changes (also those before this page was opened): the worker logs each
      // "setpoints of generation N in force from step S".
      for (const l of logPage.items || []) {
        const m = /generation (\d+) in force from step (\d+)/.exec(l.message || '');
        if (!m || data.changes.some((c) => c.generation === Number(m[1]))) continue;
        const at = strainAtStep(Number(m[2]));
        if (at !== null) { data.changes.push({ strain: at, generation: Number(m[1]) }); draw(); }
      }
    } catch (e) { notice(e.message, true); }
  };
  const refreshSlow = async () => {
    try {
      const p = await get(`/v1/runs/${id}/profiles/latest`);
      profiles.replaceChildren(...PROFILES.filter(([k]) => p[k]).map(([k, label]) => {
        const div = el('div', { class: 'chart' });
        const panel = el('div', { class: 'panel' }, el('h3', {}, `${label} (${p.averaged_over}, strain ${digits(p.from_strain, 3)}–${digits(p.to_strain, 3)})`), div);
        const rows = p.y.map((y, i) => [y, p[k][i]]).filter((r) => isFinite(r[1]));
        setTimeout(() => {
          if (div.isConnected) new Dygraph(div, rows, { labels: ['y', label], xlabel: 'y [d]', strokeWidth: 1.5 });
        }, 0);
        return panel;
      }));
    } catch (e) { /* no profile before shearing */ }
    try {
      // snapshot.vtu has the walls' grains and the contacts with their forces (the snapshot
      // route has the flowing grains only).
      const h = state.token ? { Authorization: 'Bearer ' + state.token } : {};
      const res = await fetch(`/v1/runs/${id}/files/snapshot.vtu`, { headers: h });
      if (res.ok && canvas.isConnected) drawSnapshot(canvas, parseVtu(await res.text()));
    } catch (e) { /* none yet */ }
  };
  events(id, (kind, body) => {
    if (kind !== 'control') return;
    const step = body.step !== undefined ? body.step : (body.header || {}).step;
    const strain = body.strain !== undefined ? body.strain : strainAtStep(step);
    if (strain !== null && strain !== undefined && (body.generation || 0) > 1) {
      if (!data.changes.some((c) => c.generation === body.generation))
        data.changes.push({ strain, generation: body.generation });
      announceEffect({ run: id, generation: body.generation, step, strain });
      draw();
    }
  });
  every(1000, refresh);
  every(5000, refreshSlow);
}

// The Flowing condition of the run's status (DAEMON.md): Flowing, Jammed or unknown, with I_w.
function flowText(run) {
  const c = (run.status.conditions || []).find((x) => x.type === 'Flowing');
  const flow = (run.status.statistics || {}).flow || {};
  const word = !c ? '–' : c.status === 'True' ? 'Flowing' : c.status === 'False' ? 'Jammed' : 'unknown';
  return Number.isFinite(flow.wall_inertial_number) ? `${word} (I_w ${digits(flow.wall_inertial_number, 2)})` : word;
}

// The S/P protocol (status.statistics.protocol, summary.json's): what it is, mu_start, mu_stop.
function protocolCards(p) {
  const threshold = (x) => (Number.isFinite(x)
    ? `${digits(x)}${Number.isFinite(p.resolution) ? ` (resolution ${digits(p.resolution, 2)})` : ''}` : '–');
  return [card('protocol', `${p.kind} ${p.from} → ${p.to}${p.active ? '' : ' (ended)'}`, 'protocol'),
          card('μ_start', threshold(p.mu_start), 'mu-start'),
          card('μ_stop', threshold(p.mu_stop), 'mu-stop')];
}

function card(k, v, name) {
  return el('div', { class: 'card', 'data-card': name }, el('div', { class: 'k' }, k), el('div', { class: 'v' }, v));
}

// The grains, contacts and forces of a snapshot.vtu (VTK XML, ASCII; proto/OUTPUTS.md).
function parseVtu(text) {
  const doc = new DOMParser().parseFromString(text, 'application/xml');
  const array = (name, scope = doc) => {
    const a = [...scope.getElementsByTagName('DataArray')].find((d) => d.getAttribute('Name') === name);
    return a ? a.textContent.trim().split(/\s+/).map(Number) : [];
  };
  const points = doc.getElementsByTagName('Points')[0];
  return {
    length: array('length')[0], height: array('height')[0], strain: array('strain')[0],
    xyz: points ? points.getElementsByTagName('DataArray')[0].textContent.trim().split(/\s+/).map(Number) : [],
    radius: array('radius'), velocity: array('velocity'), kind: array('kind'),
    connectivity: array('connectivity'), normal: array('normal_force'),
  };
}

// Grains as discs coloured by v_x (blue: slow, red: fast; wall grains grey), and the force
// network: a line between the centres of each pair in contact, as wide as its normal force
// over the largest (pairs across the periodic boundary are left out).
function drawSnapshot(canvas, s) {
  const ctx = canvas.getContext('2d');
  const L = s.length || 1, n = s.radius.length;
  let ymin = Infinity, ymax = -Infinity;
  for (let i = 0; i < n; i++) { ymin = Math.min(ymin, s.xyz[3 * i + 1] - s.radius[i]); ymax = Math.max(ymax, s.xyz[3 * i + 1] + s.radius[i]); }
  const top = 18, scale = Math.min(canvas.width / L, (canvas.height - top - 4) / (ymax - ymin || 1));
  const X = (x) => x * scale, Y = (y) => canvas.height - 4 - (y - ymin) * scale;
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  let vmin = Infinity, vmax = -Infinity;
  for (let i = 0; i < n; i++) if (s.kind[i] === 0) { vmin = Math.min(vmin, s.velocity[3 * i]); vmax = Math.max(vmax, s.velocity[3 * i]); }
  for (let i = 0; i < n; i++) {
    const t = vmax > vmin ? (s.velocity[3 * i] - vmin) / (vmax - vmin) : 0.5;
    ctx.fillStyle = s.kind[i] === 0 ? `rgb(${Math.round(60 + 190 * t)},${Math.round(120 - 40 * t)},${Math.round(230 - 190 * t)})` : '#9aa3ad';
    ctx.beginPath();
    ctx.arc(X(s.xyz[3 * i]), Y(s.xyz[3 * i + 1]), Math.max(0.5, s.radius[i] * scale), 0, 2 * Math.PI);
    ctx.fill();
  }
  const fmax = Math.max(1e-12, ...s.normal);
  ctx.strokeStyle = 'rgba(20,20,20,0.85)';
  ctx.lineCap = 'round';
  for (let c = 0; c < s.normal.length; c++) {
    const i = s.connectivity[2 * c], j = s.connectivity[2 * c + 1];
    if (Math.abs(s.xyz[3 * i] - s.xyz[3 * j]) > L / 2 || !(s.normal[c] > 0)) continue;
    ctx.lineWidth = Math.max(0.3, 0.3 * scale * s.normal[c] / fmax);  // 0.3 d at the largest, as render
    ctx.beginPath();
    ctx.moveTo(X(s.xyz[3 * i]), Y(s.xyz[3 * i + 1]));
    ctx.lineTo(X(s.xyz[3 * j]), Y(s.xyz[3 * j + 1]));
    ctx.stroke();
  }
  const caption = `strain ${digits(s.strain, 4)}: ${n} grains (walls grey), ${s.normal.length} contacts; ` +
    `colour v_x ${digits(vmin, 2)} (blue) to ${digits(vmax, 2)} d/T (red); line width ∝ normal force, ` +
    `widest ${digits(fmax, 3)} m d/T²`;
  ctx.fillStyle = '#1d2430';
  ctx.fillText(caption, 6, 12);
  const p = document.getElementById('snapshot-caption');
  if (p) p.textContent = caption;
}

const driveText = (c) => {
  if (c.protocol) return `S/P ${c.protocol.kind} ${c.protocol.from} → ${c.protocol.to}`;
  const [k, , short] = driveOf(c);
  return `${short} = ${c[k]}`;
};

// The drives of the moving wall (proto/control.schema.json): a control holds exactly one, and a
// patch that sets one replaces the others.
const DRIVES = [['inertial_number', 'inertial number I_g', 'I_g'], ['wall_velocity', 'wall velocity V [d/T]', 'V'],
                ['stress_ratio', 'stress ratio S/P', 'S/P'], ['shear_stress', 'shear stress S [m/T²]', 'S']];
const driveOf = (c) => DRIVES.find(([k]) => c[k] !== undefined && c[k] !== null) || DRIVES[0];

// The control form: pressure, the wall's drive (velocity, I_g, S/P or S), gravity, and a live
// S/P protocol (control.protocol: kind ramp or step, from, to, rate, hold; "end" sends null);
// PATCH with If-Match; pause, resume, cancel. A refusal is shown under the field of the key
// its detail names (control.pressure, control.protocol.rate, ...), and in the notice. The
// protocol goes into the patch only once one of its fields is edited, so that a later
// pressure change leaves a ramp in force on its clock. Hidden for a read-only token.
const PROTOCOL_KEYS = ['from', 'to', 'rate', 'hold'];
function controlForm(id) {
  const pressure = el('input', { type: 'number', step: 'any', id: 'set-pressure' });
  const drive = el('select', { id: 'set-drive' }, ...DRIVES.map(([k, label]) => el('option', { value: k }, label)));
  const value = el('input', { type: 'number', step: 'any', id: 'set-drive-value' });
  const gravity = el('input', { type: 'number', step: 'any', id: 'set-gravity' });
  const kind = el('select', { id: 'set-protocol-kind' },
    el('option', { value: '' }, '–'), el('option', { value: 'ramp' }, 'ramp'),
    el('option', { value: 'step' }, 'step'), el('option', { value: 'end' }, 'end it'));
  const protocolInputs = Object.fromEntries(PROTOCOL_KEYS.map((k) =>
    [k, el('input', { type: 'number', step: 'any', id: `set-protocol-${k}`, size: 6 })]));
  // Where each key's refusal shows: the drives under the drive's value, control.protocol
  // alone (with another drive, or a bad document) under its kind.
  const errors = {};
  const field = (label, input, ...keys) => {
    const error = el('span', { class: 'field-error', 'data-error-for': keys[0] });
    for (const k of keys) errors[k] = error;
    return el('label', {}, label, input, error);
  };
  let generation = 1, filled = false, current = DRIVES[0][0], protocolEdited = false;
  const showErrors = (detail) => {
    for (const e of Object.values(errors)) e.textContent = '';
    const keys = (detail || '').match(/control\.[a-z_]+(\.[a-z_]+)?/g) || [];
    const shown = new Set();
    for (const key of keys) {
      const target = errors[key] || errors[key.split('.').slice(0, 2).join('.')];
      if (target && !shown.has(target)) { target.textContent = detail; shown.add(target); }
    }
  };
  const send = async (ev) => {
    ev.preventDefault();
    const patch = {};
    if (pressure.value !== '') patch.pressure = Number(pressure.value);
    if (value.value !== '' && (value.dataset.changed === '1' || drive.value !== current))
      patch[drive.value] = Number(value.value);
    if (gravity.value !== '') patch.gravity = Number(gravity.value);
    if (protocolEdited && kind.value === 'end') patch.protocol = null;
    else if (protocolEdited && kind.value !== '') {
      patch.protocol = { kind: kind.value };
      for (const k of PROTOCOL_KEYS)
        if (protocolInputs[k].value !== '') patch.protocol[k] = Number(protocolInputs[k].value);
    }
    showErrors('');
    try {
      const r = await call('PATCH', `/v1/runs/${id}`, patch,
                           { 'Content-Type': 'application/merge-patch+json', 'If-Match': `"${generation}"` });
      generation = r.json.metadata.generation;
      protocolEdited = false;
      notice(`set ${JSON.stringify(patch)}: generation ${generation}, waiting for the run to take it`);
    } catch (e) {
      if (e.status === 412) {
        notice('someone changed the run first: the form shows the new values; send again', true);
        filled = false;
      } else {  // the form keeps what was typed, to be corrected
        showErrors(e.message);
        notice(e.message, true);
      }
    }
  };
  value.addEventListener('input', () => { value.dataset.changed = '1'; });
  kind.addEventListener('change', () => { protocolEdited = true; });
  for (const input of Object.values(protocolInputs))
    input.addEventListener('input', () => { protocolEdited = true; });
  const action = (verb) => el('button', { type: 'button', id: `run-${verb}`, onclick: async () => {
    try { await call('POST', `/v1/runs/${id}:${verb}`, {}); notice(`${verb} asked`); } catch (e) { notice(e.message, true); }
  } }, verb);
  const form = el('form', { class: 'control needs-control panel', id: 'control', onsubmit: send },
    field('pressure P', pressure, 'control.pressure'), el('label', {}, 'drive', drive),
    field('value', value, ...DRIVES.map(([k]) => `control.${k}`)),
    field('gravity', gravity, 'control.gravity'),
    field('S/P protocol', kind, 'control.protocol', 'control.protocol.kind'),
    ...PROTOCOL_KEYS.map((k) => field(k, protocolInputs[k], `control.protocol.${k}`)),
    el('button', { type: 'submit', id: 'set-submit' }, 'Set'), action('pause'), action('resume'), action('cancel'));
  return {
    form,
    update(run) {
      const c = run.spec.control || {};
      if (!filled || run.metadata.generation !== generation) {
        generation = run.metadata.generation;
        if (document.activeElement === null || !form.contains(document.activeElement)) {
          pressure.value = c.pressure;
          current = driveOf(c)[0];
          drive.value = current;
          value.value = c[current] !== undefined ? c[current] : '';
          value.dataset.changed = '';
          gravity.value = c.gravity;
          const p = c.protocol || {};
          kind.value = p.kind || '';
          for (const k of PROTOCOL_KEYS) protocolInputs[k].value = p[k] !== undefined ? p[k] : '';
          protocolEdited = false;
          filled = true;
        }
      }
      const announced = state.effect.run === id && state.effect.generation === generation;
      if (run.status.observed_generation === generation && generation > 1 &&
          ((announced && !state.effect.control) ||
           document.getElementById('notice').textContent.includes('waiting for the run')))
        announceEffect({ run: id, generation, control: c });
    },
  };
}

// --- submit -----------------------------------------------------------------------------------

const EXAMPLE_SCENE = {
  name: 'dashboard-example', seed: 1, grains: { count: 400 }, cell: { length: 20 },
  control: { pressure: 1, inertial_number: 0.1 }, run: { shear_strain: 10 },
};

function submitView() {
  const text = el('textarea', { id: 'scene-text', spellcheck: 'false' });
  text.value = JSON.stringify(EXAMPLE_SCENE, null, 2);
  const file = el('input', { type: 'file', accept: '.json,application/json', id: 'scene-file' });
  file.addEventListener('change', async () => { if (file.files[0]) text.value = await file.files[0].text(); });
  const labels = el('input', { id: 'scene-labels', placeholder: 'labels: lab=grenoble,project=p1' });
  const errors = el('ul', { class: 'errors', id: 'scene-errors' });
  const submit = async (ev) => {
    ev.preventDefault();
    errors.replaceChildren();
    let scene;
    try { scene = JSON.parse(text.value); } catch (e) {
      errors.append(el('li', {}, `not JSON: ${e.message}`));
      return;
    }
    const body = { scene };
    if (labels.value.trim()) {
      body.labels = Object.fromEntries(labels.value.split(',').map((kv) => kv.trim().split('=')));
    }
    try {
      const r = await call('POST', '/v1/runs', body);
      location.hash = `#/run/${r.json.metadata.id}`;
    } catch (e) {
      // "scene.grains.count: must be ..." -> the key, then why.
      const detail = e.message;
      const colon = detail.indexOf(': ');
      errors.append(colon > 0 && !detail.slice(0, colon).includes(' ')
        ? el('li', {}, el('code', {}, detail.slice(0, colon)), ` ${detail.slice(colon + 2)}`)
        : el('li', {}, detail));
    }
  };
  view().append(el('h2', {}, 'Submit a scene'),
    el('form', { onsubmit: submit, id: 'submit-form' }, el('p', {}, file, ' or edit:'), text,
       el('p', {}, labels, ' ', el('button', { type: 'submit', id: 'scene-submit' }, 'Submit'))), errors);
}

// --- sweep ------------------------------------------------------------------------------------

// mu*(I) and nu(I) of the runs that match the filter, with the paper's laws (da Cruz et al.
// 2005, eqs. for mu = 0.4: mu* = 0.22 + 1.0 I, nu = 0.81 - 0.3 I) and a weighted straight-line
// fit of the points that have errors.
function fit(points) {
  let sw = 0, sx = 0, sy = 0, sxx = 0, sxy = 0;
  for (const [x, y, e] of points) { const w = 1 / (e * e); sw += w; sx += w * x; sy += w * y; sxx += w * x * x; sxy += w * x * y; }
  const d = sw * sxx - sx * sx;
  if (points.length < 2 || d <= 0) return null;
  return { a: (sxx * sy - sx * sxy) / d, b: (sw * sxy - sx * sy) / d,
           ea: Math.sqrt(sxx / d), eb: Math.sqrt(sw / d) };
}

function sweepView() {
  const filter = el('input', { placeholder: 'label filter, e.g. sweep=paper', id: 'sweep-filter' });
  filter.value = sessionStorage.getItem('shearcell-filter') || '';
  const mu = el('div', { class: 'chart', id: 'sweep-mu' }), nu = el('div', { class: 'chart', id: 'sweep-nu' });
  const fits = el('p', { id: 'sweep-fits' });
  view().append(el('h2', {}, 'Sweep: μ*(I) and ν(I)'), el('p', {}, filter, ' (runs with a value of I)'), fits,
                el('div', { class: 'grid' }, el('div', { class: 'panel' }, el('h3', {}, 'μ*(I)'), mu),
                   el('div', { class: 'panel' }, el('h3', {}, 'ν(I)'), nu)));
  const graphs = new Map();  // chart div -> its Dygraph, redrawn with new rows on each refresh
  const refresh = async () => {
    const q = filter.value ? `?label_selector=${encodeURIComponent(filter.value)}` : '';
    const runs = (await get(`/v1/runs${q}`)).runs.filter((r) => bulk(r, 'inertial_number') && isFinite(bulk(r, 'inertial_number').value));
    const plot = (div, key, law, name) => {
      const pts = runs.map((r) => [bulk(r, 'inertial_number').value, bulk(r, key).value, bulk(r, key).error]).filter((p) => isFinite(p[1])).sort((a, b) => a[0] - b[0]);
      const f = fit(pts.filter((p) => p[2] > 0));
      // The points with their error bars; the paper's law and the fit as lines from I = 0 to
      // beyond the largest I (rows at the points' I and at both ends).
      const xmax = Math.max(0.1, ...pts.map((p) => 1.2 * p[0]));
      const xs = [0, ...pts.map((p) => p[0]), xmax];
      const rows = xs.map((x, i) => {
        const p = i > 0 && i <= pts.length ? pts[i - 1] : null;
        return [x, p ? [p[1], p[2] > 0 ? p[2] : 0] : [null, null], [law(x), 0],
                f ? [f.a + f.b * x, 0] : [null, null]];
      });
      if (pts.length && div.isConnected) {
        if (graphs.has(div)) graphs.get(div).updateOptions({ file: rows, dateWindow: [0, xmax] });
        else graphs.set(div, new Dygraph(div, rows, { labels: ['I', name, 'paper', 'fit'], errorBars: true,
          xlabel: 'I', connectSeparatedPoints: true, dateWindow: [0, xmax], legend: 'always',
          series: { [name]: { strokeWidth: 0, drawPoints: true, pointSize: 4 } } }));
      }
      return f;
    };
    const fm = plot(mu, 'friction', (I) => 0.22 + 1.0 * I, 'mu*');
    const fn = plot(nu, 'solid_fraction', (I) => 0.81 - 0.3 * I, 'nu');
    fits.textContent = `${runs.length} runs. ` +
      (fm ? `fit μ* = ${digits(fm.a)} ± ${digits(fm.ea, 2)} + (${digits(fm.b)} ± ${digits(fm.eb, 2)}) I (paper: 0.22 + 1.0 I); ` : '') +
      (fn ? `fit ν = ${digits(fn.a)} ± ${digits(fn.ea, 2)} − (${digits(-fn.b)} ± ${digits(fn.eb, 2)}) I (paper: 0.81 − 0.3 I)` : '');
  };
  // Every few seconds, as the runs list: runs of a sweep finish while the view is open.
  const update = () => refresh().catch((e) => notice(e.message, true));
  filter.addEventListener('change', update);
  every(3000, update);
}

// --- routing ----------------------------------------------------------------------------------

async function route() {
  leave();
  view().replaceChildren();
  await whoami();
  if (state.scope === 'none') return;  // the notice asks for a token; nothing to show yet
  const hash = location.hash || '#/';
  const m = hash.match(/^#\/run\/(r-[0-9a-f]+)$/);
  if (m) runView(m[1]);
  else if (hash === '#/submit') submitView();
  else if (hash === '#/sweep') sweepView();
  else runsView();
}

document.getElementById('login').addEventListener('submit', (ev) => {
  ev.preventDefault();
  state.token = document.getElementById('token').value.trim();
  sessionStorage.setItem('shearcell-token', state.token);
  route();
});
document.getElementById('token').value = state.token;
window.addEventListener('hashchange', route);
route();
