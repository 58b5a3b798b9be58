// pptof view: polls the viewer's server (/api/state) and draws the latest frame.
"use strict";

const $ = (id) => document.getElementById(id);
const POLL_MS = 250;
// No frame for this long while connected: said on the page (the daemon may be idle).
const STALE_S = 5;

// Validity codes (docs/depth.md) and their colours.
const CODES = [
  ["valid", "#2a7"], ["no signal", "#333"], ["peak outside the window", "#c60"],
  ["not converged", "#a3c"], ["saturated", "#fdf6a0"], ["NaN input", "#f0f"],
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
let yaw = 0.6, pitch = 0.3, zoom = 1;
// The latest frame's arrays, for the image and the cursor's readout.
let frame = { width: 0, height: 0, validity: null, depth: null, amplitude: null, crlb: null };
// The colour map's range of the view drawn last, in its display units.
let shownRange = null;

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

// Display units of each output: its scale from the frame's values, and its unit.
const UNITS = { depth: [1000, "mm"], crlb: [1000, "mm"], amplitude: [1, "DN"] };

async function fetchFrame(width, height) {
  const names = ["validity", "depth", "amplitude", "crlb"];
  const replies = await Promise.all(names.map((n) => fetch(`api/frame/${n}`)));
  if (replies.some((r) => !r.ok)) return false;
  const bufs = await Promise.all(replies.map((r) => r.arrayBuffer()));
  frame = {
    width, height,
    validity: new Uint8Array(bufs[0]),
    depth: new Float32Array(bufs[1]),
    amplitude: new Float32Array(bufs[2]),
    crlb: new Float32Array(bufs[3]),
  };
  return true;
}

// The colour map's range, in the output's display units: the fixed one when ticked and
// sensible, else the 2nd to 98th percentile of the valid values.
function colourRange(values, valid, scale) {
  if ($("fixed-range").checked) {
    const lo = parseFloat($("range-min").value), hi = parseFloat($("range-max").value);
    if (Number.isFinite(lo) && Number.isFinite(hi) && hi > lo) return [lo / scale, hi / scale];
  }
  return percentileRange(values, valid);
}

function drawImage(output) {
  const { width, height, validity } = frame;
  if (!validity || validity.length !== width * height) return;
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
    shownRange = null;
    $("range-unit").textContent = "";
    drawLegend();
  } else {
    const values = frame[output];
    const [scale, unit] = UNITS[output];
    const valid = Array.from(validity, (v) => v === 0);
    const range = colourRange(values, valid, scale);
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
    $("range-unit").textContent = unit;
    if (range) {
      shownRange = [lo * scale, hi * scale];
      drawColorbar(lo, hi, unit, scale);
    } else {
      shownRange = null;
      drawLegend();
    }
  }
  g.putImageData(img, 0, 0);
}

// What the cursor is over: the pixel and its depth, amplitude, CRLB and validity.
function readout(e) {
  const c = $("image"), { width, height, validity } = frame;
  if (!validity) return;
  const r = c.getBoundingClientRect();
  const col = Math.floor((e.clientX - r.left) * width / r.width);
  const row = Math.floor((e.clientY - r.top) * height / r.height);
  if (col < 0 || row < 0 || col >= width || row >= height) return;
  const i = row * width + col;
  const code = validity[i];
  const name = CODES[code] ? CODES[code][0] : `code ${code}`;
  const mm = (v) => Number.isFinite(v) ? `${(v * 1000).toFixed(1)} mm` : "—";
  const dn = (v) => Number.isFinite(v) ? `${v.toFixed(1)} DN` : "—";
  $("readout").textContent = `(${col}, ${row}): depth ${mm(frame.depth[i])}, ` +
    `amplitude ${dn(frame.amplitude[i])}, CRLB ${mm(frame.crlb[i])}, ${name}`;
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
  const s = zoom * 0.45 * Math.min(c.width, c.height) / extent;
  const [cyaw, syaw, cp, sp] = [Math.cos(yaw), Math.sin(yaw), Math.cos(pitch), Math.sin(pitch)];
  const project = (x, y, z) => {
    const x1 = cyaw * x + syaw * z, z1 = -syaw * x + cyaw * z;
    return [c.width / 2 + s * x1, c.height / 2 + s * (cp * y - sp * z1)];
  };
  const zspan = zmax > zmin ? zmax - zmin : 1;
  for (let i = 0; i < n; i++) {
    const [u, v] = project(points[3 * i] - cx, points[3 * i + 1] - cy, points[3 * i + 2] - cz);
    const [r, gg, b] = turbo((points[3 * i + 2] - zmin) / zspan);
    g.fillStyle = `rgb(${r},${gg},${b})`;
    g.fillRect(u, v, 1.5, 1.5);
  }
  // Axes through the cloud's centre, each as long as its half extent, labelled.
  const len = extent;
  const [ou, ov] = project(0, 0, 0);
  g.lineWidth = 2;
  g.font = "12px monospace";
  [["x", [len, 0, 0], "#f55"], ["y", [0, len, 0], "#5f5"], ["z", [0, 0, len], "#59f"]]
    .forEach(([name, [x, y, z], colour]) => {
      const [u, v] = project(x, y, z);
      g.strokeStyle = colour;
      g.fillStyle = colour;
      g.beginPath(); g.moveTo(ou, ov); g.lineTo(u, v); g.stroke();
      g.fillText(name, u + 3, v - 3);
    });
  $("points-zoom").textContent =
    `axes ${(len * 1000).toFixed(0)} mm long from the cloud's centre (z ${(cz * 1000).toFixed(0)} mm); zoom ${zoom.toFixed(2)}x`;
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
      if (await fetchFrame(f.width, f.height)) drawImage($("output").value);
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
$("output").onchange = () => drawImage($("output").value);
$("image").onmousemove = readout;
// Ticking the fixed range starts it at the range shown, so the map does not jump.
$("fixed-range").onchange = () => {
  if ($("fixed-range").checked && shownRange &&
      !($("range-min").value && $("range-max").value)) {
    $("range-min").value = shownRange[0].toFixed(1);
    $("range-max").value = shownRange[1].toFixed(1);
  }
  drawImage($("output").value);
};
$("range-min").onchange = $("range-max").onchange = () => drawImage($("output").value);
$("points").onwheel = (e) => {
  e.preventDefault();
  zoom = Math.min(50, Math.max(0.1, zoom * Math.exp(-e.deltaY * 0.001)));
  drawPoints();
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
