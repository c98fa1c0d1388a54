// jaxmoc viewer: plays the motions embedded in this page (see jaxmoc/viewer.py for the data format).
// Canvas 2D with a small perspective camera: a skeleton is a few dozen segments a frame.
"use strict";
(function () {
  const data = JSON.parse(document.getElementById("jaxmoc-data").textContent);
  const $ = (id) => document.getElementById(id);
  const canvas = $("view");
  const ctx = canvas.getContext("2d");

  // Error colours, low to high (ColorBrewer RdYlBu, reversed): the legend uses the same stops.
  const STOPS = [[44, 123, 182], [171, 217, 233], [255, 255, 191], [253, 174, 97], [215, 25, 28]];
  const NEUTRAL = "rgb(216, 222, 233)";
  const ORIGINAL = "rgb(154, 165, 184)";
  const CONTACT = "rgb(163, 230, 53)";
  const NEAR = 1; // cm: nearer than this to the eye is not drawn

  function colourOf(t) {
    const x = Math.min(Math.max(t, 0), 1) * (STOPS.length - 1);
    const i = Math.min(Math.floor(x), STOPS.length - 2);
    const f = x - i;
    const c = STOPS[i].map((v, k) => Math.round(v + f * (STOPS[i + 1][k] - v)));
    return `rgb(${c[0]}, ${c[1]}, ${c[2]})`;
  }

  // -- the embedded arrays --------------------------------------------------------------------
  async function unpack(b64) {
    const text = atob(b64);
    const bytes = new Uint8Array(text.length);
    for (let i = 0; i < text.length; i++) bytes[i] = text.charCodeAt(i);
    const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("gzip"));
    return new DataView(await new Response(stream).arrayBuffer());
  }

  // (P, 3, T) int16 time differences of order 1 or 2 -> (T, P, 3) cm, in frame order for drawing.
  async function positionsOf(track) {
    const view = await unpack(track.positions);
    const T = data.frames, stride = data.points * 3;
    if (view.byteLength !== 2 * T * stride) {
      throw new Error(`${track.label}: ${view.byteLength} bytes of positions, expected ${2 * T * stride}`);
    }
    if (track.order !== 1 && track.order !== 2) throw new Error(`${track.label}: difference order ${track.order}`);
    const out = new Float32Array(T * stride);
    for (let c = 0; c < stride; c++) {
      let value = 0, velocity = 0;
      for (let f = 0; f < T; f++) {
        const d = view.getInt16(2 * (c * T + f), true);
        if (f === 0) value = d;
        else if (track.order === 1) value += d;
        else { velocity = f === 1 ? d : velocity + d; value += velocity; }
        out[f * stride + c] = data.origin[c % 3] + value * data.step_cm;
      }
    }
    return out;
  }

  // (T * P) distance of every point to the original's, cm.
  function errorsOf(original, decoded) {
    const n = data.frames * data.points;
    const out = new Float32Array(n);
    for (let i = 0; i < n; i++) {
      const dx = decoded[3 * i] - original[3 * i], dy = decoded[3 * i + 1] - original[3 * i + 1];
      const dz = decoded[3 * i + 2] - original[3 * i + 2];
      out[i] = Math.sqrt(dx * dx + dy * dy + dz * dz);
    }
    return out;
  }

  // -- camera -----------------------------------------------------------------------------------
  const [low, high] = data.bounds_cm;
  const size = Math.max(data.height_cm, 50); // cm: what the camera frames (a tiny or flat skeleton as a small person)
  const cam = {
    yaw: 0.7, pitch: 0.28, fov: 0.8,
    dist: 2.9 * size,
    target: [(low[0] + high[0]) / 2, data.floor_cm + 0.5 * data.height_cm, (low[2] + high[2]) / 2],
    pan: [0, 0, 0],
  };
  const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
  const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];

  function cameraFrame(centre) {
    const cy = Math.cos(cam.yaw), sy = Math.sin(cam.yaw), cp = Math.cos(cam.pitch), sp = Math.sin(cam.pitch);
    const back = [cp * sy, sp, cp * cy]; // from the target to the eye
    const target = [centre[0] + cam.pan[0], centre[1] + cam.pan[1], centre[2] + cam.pan[2]];
    const eye = [target[0] + cam.dist * back[0], target[1] + cam.dist * back[1], target[2] + cam.dist * back[2]];
    const forward = [-back[0], -back[1], -back[2]];
    const right = [cy, 0, -sy];
    const up = [right[1] * forward[2] - right[2] * forward[1], right[2] * forward[0] - right[0] * forward[2],
                right[0] * forward[1] - right[1] * forward[0]];
    return { eye, forward, right, up };
  }

  function toCamera(frame, p) {
    const d = sub(p, frame.eye);
    return [dot(d, frame.right), dot(d, frame.up), dot(d, frame.forward)];
  }

  // A segment in camera space, cut at the near plane; null when wholly behind it.
  function clipped(a, b) {
    if (a[2] < NEAR && b[2] < NEAR) return null;
    if (a[2] < NEAR) a = lerp(b, a, (b[2] - NEAR) / (b[2] - a[2]));
    else if (b[2] < NEAR) b = lerp(a, b, (a[2] - NEAR) / (a[2] - b[2]));
    return [a, b];
  }
  const lerp = (a, b, t) => [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), a[2] + t * (b[2] - a[2])];

  // -- state ------------------------------------------------------------------------------------
  const state = { frame: 0, playing: false, speed: 1, overlay: false, follow: true, dirty: true, ready: false };
  let tracks = [];      // [{label, positions}], the original first when there is one
  let errors = null;    // Float32Array (T * P) cm, or null
  const comparing = data.errors !== null;
  const parents = data.parents;

  function point(track, f, i) {
    const o = (f * data.points + i) * 3;
    return [track.positions[o], track.positions[o + 1], track.positions[o + 2]];
  }

  // -- drawing ----------------------------------------------------------------------------------
  // The view's centre sits below the middle, so that the figures in the top corner leave the head alone.
  function project(vp, focal, c) {
    return [vp.x + vp.w / 2 + (focal * c[0]) / c[2], vp.y + 0.58 * vp.h - (focal * c[1]) / c[2]];
  }

  function drawLine(vp, focal, frame, p, q, style, width) {
    const seg = clipped(toCamera(frame, p), toCamera(frame, q));
    if (!seg) return;
    const [a, b] = seg.map((c) => project(vp, focal, c));
    ctx.strokeStyle = style;
    ctx.lineWidth = width;
    ctx.beginPath();
    ctx.moveTo(a[0], a[1]);
    ctx.lineTo(b[0], b[1]);
    ctx.stroke();
  }

  function drawGrid(vp, focal, frame) {
    const spacing = 50;
    const margin = 150;
    const x0 = Math.floor((low[0] - margin) / spacing) * spacing, x1 = Math.ceil((high[0] + margin) / spacing) * spacing;
    const z0 = Math.floor((low[2] - margin) / spacing) * spacing, z1 = Math.ceil((high[2] + margin) / spacing) * spacing;
    const y = data.floor_cm;
    for (let x = x0; x <= x1; x += spacing) {
      drawLine(vp, focal, frame, [x, y, z0], [x, y, z1], x % 100 === 0 ? "#4c566a" : "#343b47", 1);
    }
    for (let z = z0; z <= z1; z += spacing) {
      drawLine(vp, focal, frame, [x0, y, z], [x1, y, z], z % 100 === 0 ? "#4c566a" : "#343b47", 1);
    }
  }

  function drawContacts(vp, focal, frame) {
    const radius = 0.045 * data.height_cm;
    for (const [, start, stop, x, z] of data.contacts) {
      const now = state.frame >= start && state.frame < stop;
      const ring = [];
      for (let k = 0; k <= 16; k++) {
        const a = (k / 16) * 2 * Math.PI;
        ring.push(toCamera(frame, [x + radius * Math.cos(a), data.floor_cm, z + radius * Math.sin(a)]));
      }
      if (ring.some((c) => c[2] < NEAR)) continue;
      ctx.beginPath();
      ring.forEach((c, k) => {
        const [sx, sy] = project(vp, focal, c);
        if (k === 0) ctx.moveTo(sx, sy); else ctx.lineTo(sx, sy);
      });
      ctx.globalAlpha = now ? 0.9 : 0.35;
      ctx.strokeStyle = CONTACT;
      ctx.lineWidth = now ? 2.5 : 1;
      ctx.stroke();
      if (now) { ctx.fillStyle = CONTACT; ctx.globalAlpha = 0.35; ctx.fill(); }
      ctx.globalAlpha = 1;
    }
  }

  // Bones of the tracks drawn in one view, far to near; ``coloured`` tracks take the error colours.
  function drawSkeletons(vp, focal, frame, shown) {
    const dpr = window.devicePixelRatio || 1;
    const items = [];
    for (const { track, coloured, faint } of shown) {
      for (let i = 0; i < data.points; i++) {
        const c = toCamera(frame, point(track, state.frame, i));
        const style = coloured ? colourOf(errors[state.frame * data.points + i] / data.errors.scale_cm)
                               : (comparing ? ORIGINAL : NEUTRAL);
        if (parents[i] >= 0) {
          const seg = clipped(toCamera(frame, point(track, state.frame, parents[i])), c);
          if (seg) items.push({ depth: (seg[0][2] + seg[1][2]) / 2, seg, style, faint });
        }
        if (c[2] >= NEAR) items.push({ depth: c[2], dot: c, style, faint });
      }
    }
    items.sort((a, b) => b.depth - a.depth);
    for (const it of items) {
      const scale = Math.max(0.6, Math.min(4, (focal / it.depth) * 2.2)) * (it.faint ? 0.6 : 1) * dpr;
      ctx.globalAlpha = it.faint ? 0.7 : 1;
      if (it.seg) {
        const [a, b] = it.seg.map((c) => project(vp, focal, c));
        ctx.strokeStyle = it.style;
        ctx.lineWidth = 2.2 * scale;
        ctx.lineCap = "round";
        ctx.beginPath();
        ctx.moveTo(a[0], a[1]);
        ctx.lineTo(b[0], b[1]);
        ctx.stroke();
      } else {
        const [x, y] = project(vp, focal, it.dot);
        ctx.fillStyle = it.style;
        ctx.beginPath();
        ctx.arc(x, y, 1.6 * scale, 0, 2 * Math.PI);
        ctx.fill();
      }
    }
    ctx.globalAlpha = 1;
  }

  function drawLabel(vp, text) {
    const dpr = window.devicePixelRatio || 1;
    ctx.fillStyle = "#8f9bb3";
    ctx.font = `${12 * dpr}px system-ui, sans-serif`;
    ctx.textAlign = "center";
    ctx.fillText(text, vp.x + vp.w / 2, vp.y + vp.h - 12 * dpr);
  }

  function draw() {
    state.dirty = false;
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(canvas.clientWidth * dpr)), h = Math.max(1, Math.round(canvas.clientHeight * dpr));
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
    ctx.fillStyle = "#1d2128";
    ctx.fillRect(0, 0, w, h);
    if (!state.ready) return;
    const root = point(tracks[tracks.length - 1], state.frame, 0);
    const centre = state.follow ? [root[0], data.floor_cm + 0.5 * data.height_cm, root[2]] : cam.target;
    const frame = cameraFrame(centre);
    const sideBySide = tracks.length === 2 && !state.overlay;
    const views = sideBySide
      ? [{ x: 0, y: 0, w: w / 2, h }, { x: w / 2, y: 0, w: w / 2, h }]
      : [{ x: 0, y: 0, w, h }];
    for (const [k, vp] of views.entries()) {
      const focal = (0.5 * Math.min(vp.w, vp.h)) / Math.tan(cam.fov / 2);
      ctx.save();
      ctx.beginPath();
      ctx.rect(vp.x, vp.y, vp.w, vp.h);
      ctx.clip();
      drawGrid(vp, focal, frame);
      drawContacts(vp, focal, frame);
      let shown;
      if (tracks.length === 1) shown = [{ track: tracks[0], coloured: false, faint: false }];
      else if (sideBySide) shown = [{ track: tracks[k], coloured: k === 1, faint: false }];
      else shown = [{ track: tracks[0], coloured: false, faint: true }, { track: tracks[1], coloured: true, faint: false }];
      drawSkeletons(vp, focal, frame, shown);
      if (sideBySide) drawLabel(vp, tracks[k].label);
      else if (tracks.length === 2) drawLabel(vp, `${tracks[1].label} over ${tracks[0].label}`);
      ctx.restore();
    }
    if (sideBySide) {
      ctx.fillStyle = "#3b4252";
      ctx.fillRect(w / 2 - dpr / 2, 0, Math.max(1, dpr), h);
    }
  }

  // -- controls ---------------------------------------------------------------------------------
  function setFrame(f) {
    const n = data.frames;
    state.frame = ((Math.round(f) % n) + n) % n;
    $("scrubber").value = String(state.frame);
    const clipFrame = data.first_frame + state.frame;
    $("frame-label").textContent = `frame ${clipFrame} · ${(clipFrame * data.frame_time).toFixed(2)} s`;
    document.body.dataset.frame = String(state.frame);
    state.dirty = true;
  }

  function setPlaying(on) {
    state.playing = on;
    $("play").textContent = on ? "❚❚" : "▶";
    document.body.dataset.playing = on ? "1" : "0";
  }

  function setOverlay(on) {
    state.overlay = on;
    $("overlay").checked = on;
    state.dirty = true;
  }

  function setSpeed(s) {
    const select = $("speed");
    const options = [...select.options].map((o) => Number(o.value));
    const best = options.reduce((a, b) => (Math.abs(b - s) < Math.abs(a - s) ? b : a));
    select.value = String(best);
    state.speed = best;
  }

  function stepSpeed(direction) {
    const options = [...$("speed").options].map((o) => Number(o.value));
    const i = options.indexOf(state.speed) + direction;
    setSpeed(options[Math.min(Math.max(i, 0), options.length - 1)]);
  }

  function toggleHelp() {
    const help = $("help");
    help.style.display = help.style.display === "block" ? "none" : "block";
  }

  $("play").addEventListener("click", () => setPlaying(!state.playing));
  $("help-button").addEventListener("click", toggleHelp);
  $("prev").addEventListener("click", () => { setPlaying(false); setFrame(state.frame - 1); });
  $("next").addEventListener("click", () => { setPlaying(false); setFrame(state.frame + 1); });
  $("scrubber").addEventListener("input", (e) => { setPlaying(false); setFrame(Number(e.target.value)); });
  $("speed").addEventListener("change", (e) => setSpeed(Number(e.target.value)));
  $("overlay").addEventListener("change", (e) => setOverlay(e.target.checked));
  $("follow").addEventListener("change", (e) => { state.follow = e.target.checked; cam.pan = [0, 0, 0]; state.dirty = true; });

  // A clicked control gives the focus back, so that space and the arrows stay the viewer's.
  for (const control of document.querySelectorAll("#controls button, #controls input[type=checkbox]")) {
    control.addEventListener("click", () => control.blur());
  }

  window.addEventListener("keydown", (e) => {
    // the browser's own shortcuts (find, history, open) pass; a list keeps its keys
    if (e.ctrlKey || e.metaKey || e.altKey || e.target instanceof HTMLSelectElement) return;
    const big = e.shiftKey ? 10 : 1;
    const keys = {
      " ": () => setPlaying(!state.playing),
      ArrowRight: () => { setPlaying(false); setFrame(state.frame + big); },
      ArrowLeft: () => { setPlaying(false); setFrame(state.frame - big); },
      Home: () => setFrame(0),
      End: () => setFrame(data.frames - 1),
      "[": () => stepSpeed(-1),
      "]": () => stepSpeed(1),
      o: () => tracks.length === 2 && setOverlay(!state.overlay),
      f: () => $("follow").click(),
      w: () => comparing && (setPlaying(false), setFrame(data.errors.worst_frame)),
      "?": toggleHelp,
    };
    const action = keys[e.key];
    if (action) { e.preventDefault(); action(); }
  });

  let drag = null;
  canvas.addEventListener("pointerdown", (e) => {
    drag = { x: e.clientX, y: e.clientY, pan: e.shiftKey || e.button === 2 };
    canvas.setPointerCapture(e.pointerId);
  });
  canvas.addEventListener("pointermove", (e) => {
    if (!drag) return;
    const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    drag.x = e.clientX; drag.y = e.clientY;
    if (drag.pan) {
      const frame = cameraFrame([0, 0, 0]);
      const k = cam.dist / Math.max(canvas.clientHeight, 1);
      for (let a = 0; a < 3; a++) cam.pan[a] += k * (-dx * frame.right[a] + dy * frame.up[a]);
    } else {
      cam.yaw -= dx * 0.008;
      cam.pitch = Math.min(1.45, Math.max(-0.2, cam.pitch + dy * 0.006));
    }
    state.dirty = true;
  });
  canvas.addEventListener("pointerup", () => { drag = null; });
  canvas.addEventListener("pointercancel", () => { drag = null; });
  canvas.addEventListener("contextmenu", (e) => e.preventDefault());
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    cam.dist = Math.min(50 * size, Math.max(0.3 * size, cam.dist * Math.exp(e.deltaY * 0.001)));
    state.dirty = true;
  }, { passive: false });
  window.addEventListener("resize", () => { state.dirty = true; });

  let last = null, carried = 0;
  function tick(now) {
    if (state.playing && state.ready) {
      if (last !== null) {
        carried += ((now - last) / 1000) * state.speed / data.frame_time;
        const whole = Math.floor(carried);
        if (whole > 0) { carried -= whole; setFrame(state.frame + whole); }
      }
      last = now;
    } else {
      last = null;
      carried = 0;
    }
    if (state.dirty) draw();
    requestAnimationFrame(tick);
  }

  // -- the corner's figures and the legend (text only, never markup) ------------------------------
  function fillPanels() {
    const table = $("figures-table");
    for (const [key, value] of data.figures) {
      const row = table.insertRow();
      row.insertCell().textContent = key;
      const cell = row.insertCell();
      cell.textContent = value;
      cell.title = value;
    }
    if (comparing) {
      const worst = data.errors;
      const row = table.insertRow();
      row.insertCell().textContent = "worst";
      row.insertCell().textContent =
        `${worst.max_cm.toFixed(2)} cm at ${data.names[worst.worst_point]}, frame ${data.first_frame + worst.worst_frame} (w)`;
      $("legend").style.display = "block";
      $("legend-bar").style.background =
        `linear-gradient(to right, ${STOPS.map((c) => `rgb(${c[0]}, ${c[1]}, ${c[2]})`).join(", ")})`;
      $("legend-mid").textContent = `${+(worst.scale_cm / 2).toFixed(3)}`;
      $("legend-high").textContent = `${+worst.scale_cm.toFixed(3)} cm`;
      $("legend-original").textContent = data.motions[0].label;
    } else {
      $("overlay-label").style.display = "none";
    }
    $("scrubber").max = String(data.frames - 1);
  }

  function fail(error) {
    const message = `jaxmoc viewer: ${error.message || error}`;
    $("message").textContent = message;
    $("message").style.display = "block";
    document.body.dataset.state = "error";
    console.error(message);
  }

  async function start() {
    if (data.format !== 1) throw new Error(`page data format ${data.format}; this viewer reads format 1`);
    fillPanels();
    tracks = await Promise.all(data.motions.map(async (m) => ({ label: m.label, positions: await positionsOf(m) })));
    if (comparing) errors = errorsOf(tracks[0].positions, tracks[1].positions);
    state.ready = true;
    setFrame(0);
    setPlaying(false);
    document.body.dataset.state = "ready";
  }

  const ready = start().then(() => true, (e) => { fail(e); return false; });
  window.jaxmocViewer = {
    ready,
    get frame() { return state.frame; },
    get playing() { return state.playing; },
    get overlay() { return state.overlay; },
    get speed() { return state.speed; },
    frames: data.frames,
    comparing,
    setFrame: (f) => { setPlaying(false); setFrame(f); draw(); },
    play: () => setPlaying(true),
    pause: () => setPlaying(false),
    setOverlay: (on) => { setOverlay(on); draw(); },
    setSpeed,
  };
  requestAnimationFrame(tick);
})();
