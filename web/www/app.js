// The page: gathers the files (pickers, drag and drop, the bundled pair),
// hands them to the worker, which runs the model, and shows what it sends back.
import { showCloud } from "./cloud.js";

const $ = (id) => document.getElementById(id);
// What a run takes; each is a File (or a Blob with a name).
const inputs = { left: null, right: null, weights: null, config: null, calib: null };
let worker = null;

const isImage = (f) => /\.(png|jpe?g|bmp|tiff?|p[bgpn]m)$/i.test(f.name);
const isWeights = (f) => /\.(pth|safetensors)$/i.test(f.name);
const isLeftName = (f) => /(^|[^a-z])(im0|left)/i.test(f.name);

function take(files) {
  const images = [];
  for (const f of files) {
    if (isWeights(f)) inputs.weights = f;
    else if (/\.json$/i.test(f.name)) inputs.config = f;
    else if (/\.txt$/i.test(f.name)) inputs.calib = f;
    else if (isImage(f)) images.push(f);
  }
  // Two images: the one named left/im0 is the left one, else the first given.
  if (images.length === 2 && isLeftName(images[1]) && !isLeftName(images[0])) images.reverse();
  if (images.length >= 1) inputs.left = images[0];
  if (images.length >= 2) inputs.right = images[1];
  showChosen();
}

function showChosen() {
  const name = (f) => (f ? f.name : "—");
  $("chosen").textContent = `left: ${name(inputs.left)}, right: ${name(inputs.right)}, ` +
    `checkpoint: ${name(inputs.weights)}${inputs.config ? " + " + inputs.config.name : ""}, ` +
    `calibration: ${name(inputs.calib)}`;
}

function showError(message) {
  $("error").textContent = message;
  $("status").textContent = "";
}

async function bytes(file) {
  return file ? { name: file.name, bytes: new Uint8Array(await file.arrayBuffer()) } : null;
}

function startWorker() {
  worker = new Worker("worker.js", { type: "module" });
  worker.onmessage = (e) => onMessage(e.data);
  worker.onerror = (e) => { showError(`the worker failed: ${e.message}`); setRunning(false); };
}

function setRunning(running) {
  $("run").disabled = running;
  $("stop").disabled = !running;
}

async function run() {
  showError("");
  const missing = ["left", "right", "weights"].filter((k) => !inputs[k]);
  if (missing.length) return showError(`missing: ${missing.join(", ")}`);
  if (!worker) startWorker();
  setRunning(true);
  $("progress").value = 0;
  $("status").textContent = "reading the files…";
  const w = inputs.weights;
  worker.postMessage({
    left: await bytes(inputs.left),
    right: await bytes(inputs.right),
    weights: await bytes(w),
    weightsKey: `${w.name}:${w.size}:${w.lastModified}:${inputs.config ? inputs.config.size : ""}`,
    config: inputs.config ? await inputs.config.text() : null,
    calib: await bytes(inputs.calib),
    iters: Number($("iters").value),
  });
}

function stop() {
  // The model runs without yielding, so stopping ends the worker; the next
  // run starts a fresh one and loads the checkpoint again.
  worker.terminate();
  worker = null;
  setRunning(false);
  $("status").textContent = "stopped";
}

function onMessage(m) {
  if (m.type === "status") $("status").textContent = m.text;
  if (m.type === "progress") {
    $("progress").max = m.n;
    $("progress").value = m.i;
    $("status").textContent = `iteration ${m.i} of ${m.n}`;
  }
  if (m.type === "error") { showError(m.message); setRunning(false); }
  if (m.type === "done") { show(m); setRunning(false); }
}

function paint(canvas, rgba, width, height) {
  canvas.width = width;
  canvas.height = height;
  canvas.getContext("2d").putImageData(new ImageData(new Uint8ClampedArray(rgba), width, height), 0, 0);
}

function link(id, data, type) {
  const a = $(id);
  if (a.href) URL.revokeObjectURL(a.href);
  a.href = URL.createObjectURL(new Blob([data], { type }));
}

function show(m) {
  paint($("disparity"), m.turbo, m.width, m.height);
  paint($("confidence"), m.confidence, m.width, m.height);
  link("npy", m.npy, "application/octet-stream");
  link("png", m.png, "image/png");
  link("ply", m.ply, "application/octet-stream");
  $("downloads").hidden = false;
  showCloud($("cloud"), m.positions, m.colors);
  $("status").textContent = `done: ${m.width}x${m.height}, ${m.iters} iterations in ` +
    `${(m.ms / 1000).toFixed(2)} s on the ${m.isa} tier, ${m.threads} thread(s); ` +
    `memory of the module ${(m.memory / 2 ** 20).toFixed(0)} MiB`;
}

for (const id of ["left", "right", "weights", "calib"]) {
  $(id).addEventListener("change", (e) => {
    const files = [...e.target.files];
    // A picker's new choice replaces its old one, an empty one clears it.
    if (id === "weights") {
      inputs.weights = null;
      inputs.config = null;
      take(files);
    } else inputs[id] = files[0] || null;
    showChosen();
  });
}
const drop = $("drop");
drop.addEventListener("dragover", (e) => { e.preventDefault(); drop.classList.add("over"); });
drop.addEventListener("dragleave", () => drop.classList.remove("over"));
drop.addEventListener("drop", (e) => {
  e.preventDefault();
  drop.classList.remove("over");
  take([...e.dataTransfer.files]);
});
$("sample").addEventListener("click", async () => {
  const load = async (name) => new File([await (await fetch(`samples/${name}`)).blob()], name);
  inputs.left = await load("im0.png");
  inputs.right = await load("im1.png");
  showChosen();
});
$("run").addEventListener("click", run);
$("stop").addEventListener("click", stop);
showChosen();
