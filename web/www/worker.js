// The model's thread: loads the checkpoint (kept for the next run while the
// same file is given), runs the pair and posts the outputs back, so that the
// page never freezes. Every error is the library's one-line message.
// The threaded build (web/build.sh threads) where the page is cross-origin
// isolated, which shared memory needs, and it was built; else one thread.
let pkg = null;
let threads = 1;
// The module's exports; its memory only grows, so its size after a run is
// the peak of every run so far.
const ready = load();
let model = null;
let modelKey = null;

const post = (m, transfer = []) => self.postMessage(m, transfer);

async function load() {
  const built = async () => (await fetch("pkg-threads/mcstereo_web.js", { method: "HEAD" })).ok;
  const threaded = self.crossOriginIsolated && (await built());
  pkg = await import(threaded ? "./pkg-threads/mcstereo_web.js" : "./pkg/mcstereo_web.js");
  const wasm = await pkg.default();
  if (threaded) {
    threads = navigator.hardwareConcurrency;
    await pkg.initThreadPool(threads);
  }
  return wasm;
}

function loadModel(job) {
  if (model && modelKey === job.weightsKey) return model;
  if (model) model.free();
  model = null;
  post({ type: "status", text: "loading the checkpoint…" });
  model = new pkg.Model(job.weights.bytes, job.weights.name, job.config);
  modelKey = job.weightsKey;
  return model;
}

function outputs(result, job) {
  const cloud = result.cloud(job.calib ? job.calib.bytes : undefined, job.calib ? job.calib.name : "");
  const out = {
    width: result.width(),
    height: result.height(),
    turbo: result.turbo(),
    confidence: result.confidence(),
    npy: result.npy(),
    png: result.kitti_png(),
    positions: cloud.positions(),
    colors: cloud.colors(),
    ply: cloud.ply(),
  };
  cloud.free();
  return out;
}

self.onmessage = async ({ data: job }) => {
  try {
    const wasm = await ready;
    const left = new pkg.Input(job.left.bytes, job.left.name);
    const right = new pkg.Input(job.right.bytes, job.right.name);
    const m = loadModel(job);
    post({ type: "status", text: `running on the ${m.isa()} tier…` });
    const started = performance.now();
    const result = m.run(left, right, job.iters, (i, n) => post({ type: "progress", i, n }));
    const ms = performance.now() - started;
    left.free();
    right.free();
    const out = outputs(result, job);
    result.free();
    const buffers = Object.values(out).filter((v) => v && v.buffer).map((v) => v.buffer);
    const memory = wasm.memory.buffer.byteLength;
    post({ type: "done", ms, memory, threads, iters: job.iters, isa: m.isa(), ...out }, buffers);
  } catch (e) {
    post({ type: "error", message: e instanceof Error ? e.message : String(e) });
  }
};
