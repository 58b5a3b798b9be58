// pptof view: polls the viewer's server (/api/state) and draws the latest frame.
"use strict";

const $ = (id) => document.getElementById(id);
const POLL_MS = 250;
// No frame for this long while connected: said on the page (the daemon may be idle).
const STALE_S = 5;

// Validity codes (docs/depth.md) and their colours.
const CODES = [
  ["valid", "#2a7"], ["no signal", "#333"], ["peak outside the window", "#c60"],
  ["not converged", "#a3c"], ["saturated", "#fff"], ["NaN input", "#f0f"],
  ["degenerate geometry", "#08c"], ["no light", "#000"], ["mixed", "#fc0"], ["not needed", "#777"],
  ["ambiguous", "#e35"],
];

// Turbo colour map (Mikhailov's polynomial fit), t in [0, 1] -> [r, g, b] 0..255.
function turbo(t) {
  t = Math.min(1, Math.max(0, t));
  const r = 34.61 + t * (1172.33 + t * (-10793.56 + t * (33300.12 + t * (-38394.49 + t * 14825.05))));
  const g = 23.31 + t * (557.33 + t * (1225.33 + t * (-3574.96 + t * (1073.77 + t * 707.56))));
  const b = 27.2 + t * (3211.1 + t * (-15327.97 + t * (27814 + t * (-22569.18 + t * 6838.66))));
  return [r, g, b].map((v) => Math.max(0, Math.min(255, Math.round(v))));
}

let lastSequence = null;
let lastState = null;
let points = new Float32Array(0);
let yaw = 0.6, pitch = 0.3;

function percentileRange(values, valid) {
  const v = [];
  for (let i = 0; i < values.length; i++) {
    if (valid[i] && Number.isFinite(values[i])) v.push(values[i]);
  }
  if (v.length === 0) return null;
  v.sort((a, b) => a - b);
  const at = (q) => v[Math.round((v.length - 1) * q)];
  return [at(0.02), at(0.98)];
}

function drawColorbar(lo, hi, unit, scale) {
  const c = $("colorbar"), g = c.getContext("2d");
  for (let x = 0; x < c.width; x++) {
    const [r, gg, b] = turbo(x / (c.width - 1));
    g.fillStyle = `rgb(${r},${gg},${b})`;
    g.fillRect(x, 0, 1, c.height);
  }
  const digits = (hi - lo) * scale < 10 ? 2 : 1;
  $("colorbar-min").textContent = (lo * scale).toFixed(digits);
  $("colorbar-max").textContent = (hi * scale).toFixed(digits);
  $("colorbar-unit").textContent = unit;
  $("colorbar").hidden = false;
  $("legend").hidden = true;
}

function drawLegend() {
  $("legend").innerHTML = CODES.map(([name, colour], code) =>
    `<span><i style="background:${colour}"></i>${code} ${name}</span>`).join("");
  $("legend").hidden = false;
  $("colorbar").hidden = true;
  $("colorbar-min").textContent = "";
  $("colorbar-max").textContent = "";
  $("colorbar-unit").textContent = "";
}

async function drawImage(output, width, height) {
  const [valResp, dataResp] = await Promise.all([
    fetch("api/frame/validity"), fetch(`api/frame/${output}`),
  ]);
  if (!valResp.ok || !dataResp.ok) return;
  const validity = new Uint8Array(await valResp.arrayBuffer());
  const c = $("image");
  if (c.width !== width || c.height !== height) { c.width = width; c.height = height; }
  const g = c.getContext("2d");
  const img = g.createImageData(width, height);
  const px = img.data;
  if (output === "validity") {
    const rgb = CODES.map(([, colour]) => {
      const h = colour.length === 4
        ? colour.slice(1).split("").map((d) => parseInt(d + d, 16))
        : [1, 3, 5].map((k) => parseInt(colour.slice(k, k + 2), 16));
      return h;
    });
    for (let i = 0; i < validity.length; i++) {
      const [r, gg, b] = rgb[validity[i]] || [255, 0, 0];
      px.set([r, gg, b, 255], 4 * i);
    }
    drawLegend();
  } else {
    const values = new Float32Array(await dataResp.arrayBuffer());
    const valid = Array.from(validity, (v) => v === 0);
    const range = percentileRange(values, valid);
    const [lo, hi] = range || [0, 1];
    const span = hi > lo ? hi - lo : 1;
    for (let i = 0; i < values.length; i++) {
      const row = Math.floor(i / width), col = i % width;
      if (valid[i] && Number.isFinite(values[i])) {
        const [r, gg, b] = turbo((values[i] - lo) / span);
        px.set([r, gg, b, 255], 4 * i);
      } else {
        // Invalid: grey, hatched so it cannot be read as a colour of the map.
        const v = (row + col) % 4 === 0 ? 150 : 110;
        px.set([v, v, v, 255], 4 * i);
      }
    }
    if (range) {
      const metres = output !== "amplitude";
      drawColorbar(lo, hi, metres ? "mm" : "DN", metres ? 1000 : 1);
    }
  }
  g.putImageData(img, 0, 0);
}

async function fetchPoints() {
  const r = await fetch("api/points");
  if (r.ok) points = new Float32Array(await r.arrayBuffer());
  drawPoints();
}

function drawPoints() {
  const c = $("points"), g = c.getContext("2d");
  g.fillStyle = "#111";
  g.fillRect(0, 0, c.width, c.height);
  const n = points.length / 3;
  if (n === 0) return;
  let zmin = Infinity, zmax = -Infinity, cx = 0, cy = 0, cz = 0;
  for (let i = 0; i < n; i++) {
    const z = points[3 * i + 2];
    zmin = Math.min(zmin, z); zmax = Math.max(zmax, z);
    cx += points[3 * i]; cy += points[3 * i + 1]; cz += z;
  }
  cx /= n; cy /= n; cz /= n;
  let extent = 1e-6;
  for (let i = 0; i < n; i++) {
    extent = Math.max(extent, Math.abs(points[3 * i] - cx), Math.abs(points[3 * i + 1] - cy),
      Math.abs(points[3 * i + 2] - cz));
  }
  const s = 0.45 * Math.min(c.width, c.height) / extent;
  const [cyaw, syaw, cp, sp] = [Math.cos(yaw), Math.sin(yaw), Math.cos(pitch), Math.sin(pitch)];
  const zspan = zmax > zmin ? zmax - zmin : 1;
  for (let i = 0; i < n; i++) {
    const x = points[3 * i] - cx, y = points[3 * i + 1] - cy, z = points[3 * i + 2] - cz;
    const x1 = cyaw * x + syaw * z, z1 = -syaw * x + cyaw * z;
    const y1 = cp * y - sp * z1;
    const [r, gg, b] = turbo((points[3 * i + 2] - zmin) / zspan);
    g.fillStyle = `rgb(${r},${gg},${b})`;
    g.fillRect(c.width / 2 + s * x1, c.height / 2 + s * y1, 1.5, 1.5);
  }
}

function setText(id, text) { $(id).textContent = text; }

function showState(s) {
  const badge = $("daemon-state"), banner = $("banner");
  setText("socket", s.socket);
  if (!s.connected) {
    badge.textContent = "daemon unreachable";
    badge.className = "state down";
    banner.textContent = `The daemon is not answering on ${s.socket}: ${s.error || "no connection"}. ` +
      "The image shows its last frame; the viewer reconnects every second.";
    banner.hidden = false;
  } else if (s.seconds_since_frame === null || s.seconds_since_frame > STALE_S) {
    const state = s.status ? s.status.state : "?";
    badge.textContent = `connected, ${state}, no frame` +
      (s.seconds_since_frame === null ? " yet" : ` for ${s.seconds_since_frame.toFixed(0)} s`);
    badge.className = "state idle";
    banner.hidden = true;
  } else {
    badge.textContent = `connected, ${s.status ? s.status.state : "?"}`;
    badge.className = "state ok";
    banner.hidden = true;
  }
  setText("frame-counter", String(s.frames));
  setText("fps", s.fps.toFixed(2));
  const f = s.frame;
  if (f && f.sequence !== undefined) {
    setText("sequence", String(f.sequence));
    setText("bench-seconds", f.bench_seconds.toFixed(3));
    setText("latency", `${f.latency_ms.toFixed(1)} ms`);
    setText("drops", `${f.drops.board} / ${f.drops.depth_stage} / ${f.drops.client}`);
    setText("raw-frames", `${f.raw_frames_used} / ${f.raw_frames_discarded}`);
    setText("sweep-name", f.sweep);
    setText("delays", f.delays_ps.map((d) => (d / 1000).toFixed(2)).join(", "));
  }
  if (s.pixels > 0) {
    setText("valid", `${s.valid} of ${s.pixels} (${(100 * s.valid / s.pixels).toFixed(1)} %); ` +
      `${s.points} drawn as points`);
  }
  if (s.status) {
    setText("run-state", s.status.state);
    const fault = s.status.last_fault;
    setText("fault", fault ? `${fault.kind}: ${fault.message}` : "none");
    const select = $("sweep"), names = s.status.sweeps || [];
    if (select.options.length !== names.length) {
      select.innerHTML = names.map((n) => `<option>${n}</option>`).join("");
      if (s.status.sweep) select.value = s.status.sweep;
    }
  }
}

async function poll() {
  try {
    const r = await fetch("api/state", { cache: "no-store" });
    if (!r.ok) throw new Error(`HTTP ${r.status}`);
    const s = await r.json();
    lastState = s;
    showState(s);
    const f = s.frame;
    if (f && f.sequence !== undefined && f.sequence !== lastSequence) {
      lastSequence = f.sequence;
      await drawImage($("output").value, f.width, f.height);
      await fetchPoints();
    }
  } catch (e) {
    const badge = $("daemon-state");
    badge.textContent = "viewer unreachable";
    badge.className = "state down";
    $("banner").textContent = `The viewer's server does not answer (${e.message}): is pptof view still running?`;
    $("banner").hidden = false;
  }
  setTimeout(poll, POLL_MS);
}

async function command(path, body) {
  // This run's token (in the page the viewer served): the viewer refuses a change without it.
  const token = document.querySelector('meta[name="pptof-token"]').content;
  const r = await fetch(path, { method: "POST",
    headers: { "content-type": "application/json", "x-pptof-token": token },
    body: JSON.stringify(body || {}) });
  const v = await r.json().catch(() => ({ ok: false, error: `HTTP ${r.status}` }));
  setText("command-result", v.ok ? "done" : v.error);
}

$("start").onclick = () => command("api/start", { sweep: $("sweep").value || null });
$("stop").onclick = () => command("api/stop");
$("output").onchange = () => {
  if (lastState && lastState.frame && lastState.frame.width) {
    drawImage($("output").value, lastState.frame.width, lastState.frame.height);
  }
};
let drag = null;
$("points").onmousedown = (e) => { drag = [e.clientX, e.clientY]; };
window.onmouseup = () => { drag = null; };
window.onmousemove = (e) => {
  if (!drag) return;
  yaw += (e.clientX - drag[0]) * 0.01;
  pitch += (e.clientY - drag[1]) * 0.01;
  drag = [e.clientX, e.clientY];
  drawPoints();
};
poll();
