// lfdlog headset page: applies the gateway's events once, in order (by their gap-free
// number n), draws the start zone's grid (y up, as in the paper), reconnects and
// resumes after a lost connection. Protocol: bridges/headset/PROTOCOL.md.
"use strict";

const BLUE = [40, 110, 230], RED = [220, 50, 40];
const HEAT = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
const GUIDED_PHASES = new Set(["training"]);

const state = {
  session: null, task: null, phase: "", display: "heatmap", formula: "", entropyMax: 1,
  success: null, efficacy: null, nDemos: 0, entropy: null, suggestion: null, ended: null, lastN: -1,
};
// What each render drew (read by the browser test and handy for a look in the console).
const shown = [];

function heatColour(v) {
  const x = Math.min(Math.max(Number.isFinite(v) ? v : 0, 0), 1) * (HEAT.length - 1);
  const i = Math.min(Math.floor(x), HEAT.length - 2), f = x - i;
  return HEAT[i].map((c, k) => Math.round((1 - f) * c + f * HEAT[i + 1][k]));
}
const css = (c, a = 1) => `rgba(${c[0]},${c[1]},${c[2]},${a})`;

function grid(task) {
  const g = task.start.kind === "grid" ? task.start : task.goal;
  const dx = (g.upper[0] - g.lower[0]) / g.cols, dy = (g.upper[1] - g.lower[1]) / g.rows;
  const pts = [];
  for (let r = 0; r < g.rows; r++) for (let c = 0; c < g.cols; c++)
    pts.push([g.lower[0] + (c + 0.5) * dx, g.lower[1] + (r + 0.5) * dy]);
  return { g, dx, dy, pts };
}

function apply(msg) {
  switch (msg.kind) {
    case "SessionStarted":
      Object.assign(state, { session: msg.session_id || state.session, task: msg.task, phase: msg.phase, display: msg.display, formula: msg.formula, entropyMax: msg.entropy_max });
      break;
    case "PhaseChanged": Object.assign(state, { phase: msg.phase, entropy: null, suggestion: null }); break;
    case "PolicyEvaluated": Object.assign(state, { success: msg.success, efficacy: msg.efficacy, nDemos: msg.n_demos }); break;
    case "EntropyMapComputed": Object.assign(state, { entropy: msg.entropy, entropyMax: msg.entropy_max || Math.max(...msg.entropy) || 1 }); break;
    case "GuidanceSuggested": state.suggestion = msg.suggested_index; break;
    case "DemonstrationRecorded": state.suggestion = null; break; // followed: the next one comes with the next fit
    case "SessionEnded": Object.assign(state, { ended: msg, suggestion: null }); break;
  }
}

// ---------------------------------------------------------------- drawing (2-D, y up)

function draw(canvas) {
  if (state.task) {
    // The canvas takes the workspace's shape (equal scales, at most 1100 x 640 px).
    const ws = state.task.workspace, aspect = (ws.upper[1] - ws.lower[1]) / (ws.upper[0] - ws.lower[0]);
    let w = 1100, h = Math.round(40 + 1060 * aspect);
    if (h > 640) { h = 640; w = Math.round(40 + 600 / aspect); }
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; canvas.style.width = `${w}px`; }
  }
  const ctx = canvas.getContext("2d");
  const W = canvas.width, H = canvas.height;
  ctx.fillStyle = "#ffffff"; ctx.fillRect(0, 0, W, H);
  const drawn = { n: state.lastN, phase: state.phase, outcome: "", heat: false, suggestion: null, atMs: Date.now() };
  if (!state.task) return drawn;
  const ws = state.task.workspace, pad = 20;
  const s = Math.min((W - 2 * pad) / (ws.upper[0] - ws.lower[0]), (H - 2 * pad) / (ws.upper[1] - ws.lower[1]));
  const X = (x) => pad + (x - ws.lower[0]) * s, Y = (y) => H - pad - (y - ws.lower[1]) * s;
  state.px = { s, pad, W, H }; // pixels per metre: the AR quad's real size follows from it
  ctx.strokeStyle = "#999"; ctx.lineWidth = 1;
  ctx.strokeRect(X(ws.lower[0]), Y(ws.upper[1]), (ws.upper[0] - ws.lower[0]) * s, (ws.upper[1] - ws.lower[1]) * s);
  ctx.fillStyle = "#3a3a3a";
  for (const ob of state.task.obstacles || []) {
    ctx.save(); ctx.translate(X(ob.center[0]), Y(ob.center[1]));
    if (ob.kind === "box") { ctx.rotate(-(ob.yaw || 0)); ctx.fillRect(-ob.size[0] * s / 2, -ob.size[1] * s / 2, ob.size[0] * s, ob.size[1] * s); }
    else if (ob.kind === "ball") { ctx.beginPath(); ctx.arc(0, 0, ob.radius * s, 0, 2 * Math.PI); ctx.fill(); }
    ctx.restore();
  }
  const { g, dx, dy, pts } = grid(state.task);
  const guided = GUIDED_PHASES.has(state.phase) && !state.ended;
  const heat = guided && state.display === "heatmap" && state.entropy && state.entropy.length === pts.length;
  const cw = dx * s, ch = dy * s;
  pts.forEach(([x, y], i) => {
    const ok = state.success ? state.success[i] : null;
    const cx = X(x), cy = Y(y);
    if (heat) {
      ctx.fillStyle = css(heatColour(state.entropy[i] / state.entropyMax));
      ctx.fillRect(cx - cw / 2, cy - ch / 2, cw, ch);
      if (ok !== null) { ctx.fillStyle = css(ok ? BLUE : RED); ctx.beginPath(); ctx.arc(cx, cy, Math.min(cw, ch) * 0.22, 0, 2 * Math.PI); ctx.fill(); }
    } else if (ok !== null) {
      ctx.fillStyle = css(ok ? BLUE : RED);
      ctx.fillRect(cx - cw * 0.44, cy - ch * 0.44, cw * 0.88, ch * 0.88);
    } else {
      ctx.strokeStyle = "#bbb"; ctx.strokeRect(cx - cw * 0.44, cy - ch * 0.44, cw * 0.88, ch * 0.88);
    }
  });
  const goal = state.task.start.kind === "grid" ? state.task.goal : state.task.start;
  if (goal.kind === "point") { ctx.fillStyle = "#14a03c"; ctx.beginPath(); ctx.arc(X(goal.point[0]), Y(goal.point[1]), 7, 0, 2 * Math.PI); ctx.fill(); }
  if (guided && state.display === "single" && state.suggestion !== null && pts[state.suggestion]) {
    // Black under white: shows on blue, red and every heat colour.
    const [x, y] = pts[state.suggestion], r = Math.max(cw, ch) * 0.62;
    for (const [colour, w] of [["#000", 7], ["#fff", 3]]) {
      ctx.strokeStyle = colour; ctx.lineWidth = w; ctx.beginPath(); ctx.arc(X(x), Y(y), r, 0, 2 * Math.PI); ctx.stroke();
    }
    drawn.suggestion = state.suggestion;
  }
  drawn.outcome = state.success ? state.success.map((b) => (b ? "S" : "F")).join("") : "";
  drawn.heat = !!heat;
  return drawn;
}

function legend(el) {
  const heat = GUIDED_PHASES.has(state.phase) && !state.ended && state.display === "heatmap" && state.entropy;
  let html = `<span style="color:${css(BLUE)}">&#9632;</span> success &nbsp; <span style="color:${css(RED)}">&#9632;</span> failure`;
  if (heat) {
    const stops = HEAT.map((c, i) => `${css(c)} ${(100 * i) / (HEAT.length - 1)}%`).join(",");
    html += ` &nbsp; entropy (${state.formula}) 0 <span style="display:inline-block;width:12em;height:0.8em;background:linear-gradient(90deg,${stops})"></span> ${state.entropyMax.toFixed(3)}`;
  }
  el.innerHTML = html;
}

function statusText() {
  if (!state.task) return "waiting for the session\u2026";
  const parts = [state.phase, `${state.nDemos} demos`];
  if (state.efficacy !== null) parts.push(`efficacy ${(100 * state.efficacy).toFixed(1)} %`);
  if (state.ended) parts.push(`ended: ${state.ended.reason}`);
  else if (GUIDED_PHASES.has(state.phase) && state.display === "single" && state.suggestion !== null) parts.push(`next: point ${state.suggestion}`);
  return parts.join(" \u00b7 ");
}

function render() {
  const drawn = draw(document.getElementById("view"));
  shown.push(drawn);
  legend(document.getElementById("legend"));
  document.getElementById("status").textContent = statusText();
  document.body.dataset.lastN = String(state.lastN);
  if (xr.session) xr.dirty = true;
}

// ---------------------------------------------------------------- the connection

let socket = null, retryMs = 250;

function setConn(text, cls) { const el = document.getElementById("conn"); el.textContent = text; el.className = cls; }

function connect() {
  const url = new URL("ws", location.href); url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  const ws = new WebSocket(url); socket = ws;
  ws.onopen = () => { ws.send(JSON.stringify({ type: "resume", after: state.lastN })); setConn("live", "live"); retryMs = 250; };
  ws.onmessage = (m) => {
    const msg = JSON.parse(m.data);
    if (msg.type === "hello") { state.session = msg.session_id; return; }
    if (msg.type !== "event" || msg.n <= state.lastN) return; // applied already
    if (msg.n !== state.lastN + 1) { ws.close(); return; } // a gap: resume from the last one
    apply(msg); state.lastN = msg.n;
    const li = document.createElement("li"); li.dataset.seq = msg.seq; li.dataset.timeNs = msg.time_ns; li.textContent = `seq ${msg.seq} ${msg.kind}`;
    document.getElementById("events").appendChild(li);
    render();
  };
  ws.onclose = () => {
    if (socket !== ws) return;
    setConn(state.ended ? "ended" : "reconnecting", state.ended ? "" : "lost");
    setTimeout(connect, retryMs); retryMs = Math.min(retryMs * 2, 5000);
  };
}

// ---------------------------------------------------------------- WebXR (immersive-ar)
// The flat canvas becomes a texture on a quad at the workspace's real size (metres),
// laid on the surface the hit test finds; a tap places it. Not testable headless.

const xr = { session: null, dirty: true };

async function offerAR() {
  if (!navigator.xr || !(await navigator.xr.isSessionSupported("immersive-ar").catch(() => false))) return;
  const b = document.getElementById("enter-ar"); b.hidden = false; b.onclick = enterAR;
}

function glProgram(gl) {
  const vs = `attribute vec3 p; attribute vec2 uv; uniform mat4 P, V, M; varying vec2 t;
    void main() { t = uv; gl_Position = P * V * M * vec4(p, 1.0); }`;
  const fs = `precision mediump float; uniform sampler2D tex; uniform float a; varying vec2 t;
    void main() { vec4 c = texture2D(tex, t); gl_FragColor = vec4(c.rgb, c.a * a); }`;
  const prog = gl.createProgram();
  for (const [type, src] of [[gl.VERTEX_SHADER, vs], [gl.FRAGMENT_SHADER, fs]]) {
    const sh = gl.createShader(type); gl.shaderSource(sh, src); gl.compileShader(sh); gl.attachShader(prog, sh);
  }
  gl.linkProgram(prog); return prog;
}

async function enterAR() {
  const session = await navigator.xr.requestSession("immersive-ar", { requiredFeatures: ["hit-test"], optionalFeatures: ["dom-overlay"], domOverlay: { root: document.body } });
  xr.session = session;
  const glCanvas = document.createElement("canvas");
  const gl = glCanvas.getContext("webgl", { xrCompatible: true });
  await gl.makeXRCompatible();
  session.updateRenderState({ baseLayer: new XRWebGLLayer(session, gl) });
  const local = await session.requestReferenceSpace("local");
  const viewer = await session.requestReferenceSpace("viewer");
  const hitSource = await session.requestHitTestSource({ space: viewer });
  const prog = glProgram(gl); gl.useProgram(prog);
  // The whole canvas as a quad at its real size (m), in the surface's x-z plane with the
  // paper's y away from the teacher (-z); the workspace's lower corner at the placed point.
  const { s, pad, W, H } = state.px, x0 = -pad / s, z0 = pad / s, w = W / s, h = H / s;
  const verts = new Float32Array([x0, 0, z0, 0, 0, x0 + w, 0, z0, 1, 0, x0 + w, 0, z0 - h, 1, 1, x0, 0, z0 - h, 0, 1]);
  const buf = gl.createBuffer(); gl.bindBuffer(gl.ARRAY_BUFFER, buf); gl.bufferData(gl.ARRAY_BUFFER, verts, gl.STATIC_DRAW);
  for (const [name, size, off] of [["p", 3, 0], ["uv", 2, 12]]) {
    const loc = gl.getAttribLocation(prog, name); gl.enableVertexAttribArray(loc); gl.vertexAttribPointer(loc, size, gl.FLOAT, false, 20, off);
  }
  const tex = gl.createTexture(); gl.bindTexture(gl.TEXTURE_2D, tex);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.LINEAR); gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE); gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
  gl.pixelStorei(gl.UNPACK_FLIP_Y_WEBGL, true);
  let reticle = null, placed = null;
  const key = `lfdlog-placement-${state.session}`;
  session.addEventListener("select", () => { if (reticle) { placed = reticle; xr.dirty = true; } });
  session.addEventListener("end", () => { xr.session = null; });
  const U = (n) => gl.getUniformLocation(prog, n);
  session.requestAnimationFrame(function frame(t, f) {
    session.requestAnimationFrame(frame);
    const hits = f.getHitTestResults(hitSource);
    if (hits.length) reticle = hits[0].getPose(local).transform.matrix;
    const pose = f.getViewerPose(local); if (!pose) return;
    const layer = session.renderState.baseLayer;
    gl.bindFramebuffer(gl.FRAMEBUFFER, layer.framebuffer); gl.clearColor(0, 0, 0, 0); gl.clear(gl.COLOR_BUFFER_BIT);
    const model = placed || reticle; if (!model) return;
    if (xr.dirty) { gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA, gl.RGBA, gl.UNSIGNED_BYTE, document.getElementById("view")); xr.dirty = false; }
    gl.enable(gl.BLEND); gl.blendFunc(gl.SRC_ALPHA, gl.ONE_MINUS_SRC_ALPHA);
    for (const view of pose.views) {
      const vp = layer.getViewport(view); gl.viewport(vp.x, vp.y, vp.width, vp.height);
      gl.uniformMatrix4fv(U("P"), false, view.projectionMatrix); gl.uniformMatrix4fv(U("V"), false, view.transform.inverse.matrix);
      gl.uniformMatrix4fv(U("M"), false, model); gl.uniform1f(U("a"), placed ? 0.85 : 0.4);
      gl.drawArrays(gl.TRIANGLE_FAN, 0, 4);
    }
    if (placed) localStorage.setItem(key, JSON.stringify(Array.from(placed)));
  });
}

window.lfdHeadset = { state, shown, dropSocket: () => socket && socket.close() };
render();
connect();
offerAR();
