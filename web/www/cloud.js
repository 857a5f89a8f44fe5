// The point cloud in plain WebGL: points centred on their median, seen from
// the camera's side; drag turns it, the wheel zooms.

const VERTEX = `
attribute vec3 position;
attribute vec3 color;
uniform mat4 view;
varying vec3 tint;
void main() {
  gl_Position = view * vec4(position, 1.0);
  gl_PointSize = 2.0;
  tint = color;
}`;
const FRAGMENT = `
precision mediump float;
varying vec3 tint;
void main() { gl_FragColor = vec4(tint, 1.0); }`;

let state = null;

function compile(gl, type, source) {
  const shader = gl.createShader(type);
  gl.shaderSource(shader, source);
  gl.compileShader(shader);
  if (!gl.getShaderParameter(shader, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(shader));
  return shader;
}

function program(gl) {
  const p = gl.createProgram();
  gl.attachShader(p, compile(gl, gl.VERTEX_SHADER, VERTEX));
  gl.attachShader(p, compile(gl, gl.FRAGMENT_SHADER, FRAGMENT));
  gl.linkProgram(p);
  if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(p));
  return p;
}

const median = (values) => Float32Array.from(values).sort()[values.length >> 1] || 0;

// Camera frame (x right, y down, z forward) to the screen's (y up, z toward
// the viewer), centred on the median point and scaled to about unit size.
function normalise(positions) {
  const n = positions.length / 3;
  const axis = (k) => positions.filter((_, i) => i % 3 === k);
  const centre = [0, 1, 2].map((k) => median(axis(k)));
  const spread = Math.max(...[0, 1, 2].map((k) => median(axis(k).map((v) => Math.abs(v - centre[k]))))) || 1;
  const out = new Float32Array(positions.length);
  for (let i = 0; i < n; i++) {
    out[3 * i] = (positions[3 * i] - centre[0]) / (3 * spread);
    out[3 * i + 1] = -(positions[3 * i + 1] - centre[1]) / (3 * spread);
    out[3 * i + 2] = -(positions[3 * i + 2] - centre[2]) / (3 * spread);
  }
  return out;
}

// Rotation about y by yaw, then about x by pitch, scaled by zoom; an
// orthographic view with depth in -1..1.
function viewMatrix(yaw, pitch, zoom, aspect) {
  const [cy, sy, cp, sp] = [Math.cos(yaw), Math.sin(yaw), Math.cos(pitch), Math.sin(pitch)];
  const s = zoom;
  // Column-major, as WebGL takes it.
  return new Float32Array([
    (s * cy) / aspect, s * sy * sp, -s * sy * cp * 0.5, 0,
    0, s * cp, s * sp * 0.5, 0,
    (s * sy) / aspect, -s * cy * sp, s * cy * cp * 0.5, 0,
    0, 0, 0, 1,
  ]);
}

function draw() {
  const { gl, p, count, yaw, pitch, zoom, canvas } = state;
  gl.viewport(0, 0, canvas.width, canvas.height);
  gl.clearColor(0.1, 0.1, 0.12, 1);
  gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
  gl.uniformMatrix4fv(gl.getUniformLocation(p, "view"), false, viewMatrix(yaw, pitch, zoom, canvas.width / canvas.height));
  gl.drawArrays(gl.POINTS, 0, count);
}

function buffer(gl, p, name, data, size, type, normalized) {
  const b = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, b);
  gl.bufferData(gl.ARRAY_BUFFER, data, gl.STATIC_DRAW);
  const at = gl.getAttribLocation(p, name);
  gl.enableVertexAttribArray(at);
  gl.vertexAttribPointer(at, size, type, normalized, 0, 0);
}

function listen(canvas) {
  let last = null;
  canvas.addEventListener("pointerdown", (e) => { last = [e.clientX, e.clientY]; canvas.setPointerCapture(e.pointerId); });
  canvas.addEventListener("pointerup", () => { last = null; });
  canvas.addEventListener("pointermove", (e) => {
    if (!last || !state) return;
    state.yaw += (e.clientX - last[0]) * 0.01;
    state.pitch += (e.clientY - last[1]) * 0.01;
    last = [e.clientX, e.clientY];
    draw();
  });
  canvas.addEventListener("wheel", (e) => {
    if (!state) return;
    e.preventDefault();
    state.zoom *= Math.exp(-e.deltaY * 0.001);
    draw();
  }, { passive: false });
}

/// Shows `positions` (x, y, z per point) in `colors` (r, g, b bytes) on `canvas`.
export function showCloud(canvas, positions, colors) {
  if (!state) {
    const gl = canvas.getContext("webgl");
    if (!gl) return;
    state = { gl, p: program(gl), canvas, yaw: 0, pitch: 0, zoom: 1 };
    gl.useProgram(state.p);
    gl.enable(gl.DEPTH_TEST);
    listen(canvas);
  }
  const { gl, p } = state;
  buffer(gl, p, "position", normalise(positions), 3, gl.FLOAT, false);
  buffer(gl, p, "color", colors, 3, gl.UNSIGNED_BYTE, true);
  state.count = positions.length / 3;
  draw();
}
