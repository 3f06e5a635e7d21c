// What a real browser draws from GLB files: Chromium (headless, SwiftShader WebGL2) + three.js.
//
// Usage: node tests/tools/browser_pose.mjs JOBS.json OUT_PREFIX SHOT_DIR
//   JOBS.json: [{"file": "a.glb", "times": [0, 0.5]}, ...]   times in seconds; null = no animation
// Writes OUT_PREFIX.json (per job: counts, GL limits, console messages, per-time array references),
// OUT_PREFIX.bin (float32 world positions, metres) and one screenshot per file in SHOT_DIR.
//
// A page served from 127.0.0.1 (this process's own server, on a free port) loads each file with
// GLTFLoader, plays its first animation to each time and renders the SkinnedMesh twice: once as a
// viewer shows it (the screenshot), and once as points into a float render target with a shader made
// of three's own chunks (morphtarget_vertex: the morph texture three packs; skinning_vertex), one
// texel per vertex (gl_VertexID): the positions the GPU computes, read back with readPixels.
// Exit code 0 when every job ran, 2 when the tool itself could not run.
import fs from "node:fs";
import http from "node:http";
import path from "node:path";
import { fileURLToPath } from "node:url";
import { chromium } from "playwright-core";

const here = path.dirname(fileURLToPath(import.meta.url));
const threeRoot = path.join(here, "node_modules", "three");

const PAGE = `<!doctype html><html><head><meta charset="utf-8">
<script type="importmap">{"imports": {"three": "/three/build/three.module.js", "three/addons/": "/three/examples/jsm/"}}</script>
</head><body style="margin:0"><canvas id="c" width="512" height="512"></canvas>
<script type="module">
import * as THREE from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
const canvas = document.getElementById("c");
const renderer = new THREE.WebGLRenderer({ canvas, antialias: false, preserveDrawingBuffer: true });
renderer.setPixelRatio(1);
const gl = renderer.getContext();
window.limits = {
  MAX_TEXTURE_SIZE: gl.getParameter(gl.MAX_TEXTURE_SIZE),
  MAX_ARRAY_TEXTURE_LAYERS: gl.getParameter(gl.MAX_ARRAY_TEXTURE_LAYERS),
  MAX_VERTEX_UNIFORM_VECTORS: gl.getParameter(gl.MAX_VERTEX_UNIFORM_VECTORS),
  RENDERER: gl.getParameter(gl.RENDERER), VERSION: gl.getParameter(gl.VERSION),
};
const readback = new THREE.ShaderMaterial({
  uniforms: { rtSize: { value: new THREE.Vector2(1, 1) } },
  depthTest: false, depthWrite: false,
  vertexShader: \`
    #include <common>
    #include <morphtarget_pars_vertex>
    #include <skinning_pars_vertex>
    uniform vec2 rtSize;
    out vec3 vWorld;
    void main() {
      #include <begin_vertex>
      #include <morphtarget_vertex>
      #include <skinbase_vertex>
      #include <skinning_vertex>
      vWorld = (modelMatrix * vec4(transformed, 1.0)).xyz;
      float id = float(gl_VertexID);
      float y = floor(id / rtSize.x);
      float x = id - y * rtSize.x;
      gl_Position = vec4((x + 0.5) / rtSize.x * 2.0 - 1.0, (y + 0.5) / rtSize.y * 2.0 - 1.0, 0.0, 1.0);
      gl_PointSize = 1.0;
    }\`,
  fragmentShader: \`
    in vec3 vWorld;
    void main() { gl_FragColor = vec4(vWorld, 1.0); }\`,
});
function b64(f32) {
  const u8 = new Uint8Array(f32.buffer, f32.byteOffset, f32.byteLength);
  let s = "";
  for (let i = 0; i < u8.length; i += 0x8000) s += String.fromCharCode.apply(null, u8.subarray(i, i + 0x8000));
  return btoa(s);
}
window.pose = async (url, times) => {
  const gltf = await new GLTFLoader().loadAsync(url);
  const scene = gltf.scene;
  let mesh = null;
  scene.traverse((o) => { if (o.isSkinnedMesh && !mesh) mesh = o; });
  const clip = gltf.animations[0];
  let mixer = null;
  if (clip && times.some((t) => t !== null)) {
    mixer = new THREE.AnimationMixer(scene);
    const action = mixer.clipAction(clip);
    action.setLoop(THREE.LoopOnce, 1);
    action.clampWhenFinished = true;
    action.play();
  }
  const g = mesh.geometry;
  const n = g.attributes.position.count;
  const W = Math.min(n, 2048), H = Math.ceil(n / W);
  const rt = new THREE.WebGLRenderTarget(W, H, { type: THREE.FloatType, format: THREE.RGBAFormat,
    minFilter: THREE.NearestFilter, magFilter: THREE.NearestFilter, depthBuffer: false });
  const camera = new THREE.PerspectiveCamera(30, 1, 0.05, 100);
  const view = new THREE.Scene();
  view.add(new THREE.HemisphereLight(0xffffff, 0x404040, 2.5));
  view.add(scene);
  const out = [];
  const material = mesh.material;
  for (const t of times) {
    if (mixer && t !== null) mixer.setTime(t);
    view.updateMatrixWorld(true);
    // 1. as a viewer draws it
    mesh.material = material;
    const box = new THREE.Box3().setFromObject(mesh, true);
    const c = box.getCenter(new THREE.Vector3()), size = box.getSize(new THREE.Vector3()).length();
    camera.position.set(c.x, c.y, c.z + 2.2 * size);
    camera.lookAt(c);
    renderer.setRenderTarget(null);
    renderer.setClearColor(0xf0f0f0, 1);
    renderer.render(view, camera);
    // 2. the positions the GPU computes: the same mesh drawn as points, one texel per vertex
    mesh.material = readback;
    readback.uniforms.rtSize.value.set(W, H);
    mesh.isMesh = false; mesh.isPoints = true;  // POINTS mode; isSkinnedMesh still binds the skeleton
    const culled = mesh.frustumCulled;
    mesh.frustumCulled = false;
    renderer.setRenderTarget(rt);
    renderer.setClearColor(0x000000, 0);
    renderer.clear();
    renderer.render(view, camera);
    const buf = new Float32Array(W * H * 4);
    renderer.readRenderTargetPixels(rt, 0, 0, W, H, buf);
    renderer.setRenderTarget(null);
    mesh.isMesh = true; mesh.isPoints = false; mesh.frustumCulled = culled;
    mesh.material = material;
    renderer.render(view, camera);  // leave the viewer's image on the canvas for the screenshot
    const xyz = new Float32Array(3 * n);
    for (let i = 0; i < n; i++) { xyz[3 * i] = buf[4 * i]; xyz[3 * i + 1] = buf[4 * i + 1]; xyz[3 * i + 2] = buf[4 * i + 2]; }
    const drawn = buf.filter((_, i) => i % 4 === 3).reduce((a, w, i) => a + (i < n && w === 1 ? 1 : 0), 0);
    out.push({ time: t, positions: b64(xyz), drawn });
  }
  const attr = g.attributes._mhr_vertex;
  const vid = attr ? Array.from({ length: attr.count }, (_, i) => attr.getX(i)) : null;
  rt.dispose();
  return { three: THREE.REVISION, vertices: n, morph_targets: g.morphAttributes.position ? g.morphAttributes.position.length : 0,
           morph_normals: !!g.morphAttributes.normal, mhr_vertex: vid, poses: out, limits: window.limits };
};
window.ready = true;
</script></body></html>`;

function serve(files) {
  const server = http.createServer((req, res) => {
    const url = decodeURIComponent(req.url.split("?")[0]);
    let file = null;
    let type = "application/octet-stream";
    if (url === "/" || url === "/index.html") {
      res.writeHead(200, { "content-type": "text/html" });
      return res.end(PAGE);
    }
    if (url.startsWith("/three/")) {
      file = path.join(threeRoot, path.normalize(url.slice("/three/".length)));
      if (!file.startsWith(threeRoot)) file = null;
      type = "text/javascript";
    } else if (url.startsWith("/file/")) {
      file = files[Number(url.slice("/file/".length).split("/")[0])] || null;
      type = "model/gltf-binary";
    }
    if (!file || !fs.existsSync(file)) {
      res.writeHead(404);
      return res.end();
    }
    res.writeHead(200, { "content-type": type });
    fs.createReadStream(file).pipe(res);
  });
  return new Promise((resolve) => server.listen(0, "127.0.0.1", () => resolve(server)));
}

const [jobsFile, prefix, shotDir] = process.argv.slice(2);
if (!jobsFile || !prefix || !shotDir) {
  console.error("usage: node browser_pose.mjs JOBS.json OUT_PREFIX SHOT_DIR");
  process.exit(2);
}
let browser = null;
let server = null;
try {
  const jobs = JSON.parse(fs.readFileSync(jobsFile, "utf8"));
  server = await serve(jobs.map((j) => j.file));
  const userDir = fs.mkdtempSync(path.join(path.dirname(prefix), "chromium-profile-"));
  browser = await chromium.launchPersistentContext(userDir, {
    executablePath: process.env.MHR_CHROMIUM || "/usr/bin/chromium",
    headless: true,
    args: ["--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
           "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
           "--disable-default-apps", "--disable-extensions"],
    viewport: { width: 512, height: 512 },
  });
  const page = await browser.newPage();
  const messages = [];
  page.on("console", (m) => messages.push(`${m.type()}: ${m.text()}`));
  page.on("pageerror", (e) => messages.push(`pageerror: ${e.message}`));
  const { port } = server.address();
  await page.goto(`http://127.0.0.1:${port}/`);
  await page.waitForFunction(() => window.ready === true, null, { timeout: 120000 });
  const chunks = [];
  let size = 0;
  const records = [];
  for (let i = 0; i < jobs.length; i++) {
    const before = messages.length;
    let rec;
    try {
      rec = await page.evaluate(([url, times]) => window.pose(url, times), [`/file/${i}/x.glb`, jobs[i].times]);
    } catch (e) {
      records.push({ file: jobs[i].file, error: String(e && e.message ? e.message : e), console: messages.slice(before) });
      continue;
    }
    for (const p of rec.poses) {
      const bytes = Buffer.from(p.positions, "base64");
      p.positions = [size, bytes.length / 4];
      chunks.push(bytes);
      size += bytes.length;
    }
    const shot = path.join(shotDir, path.basename(jobs[i].file).replace(/\.[^.]+$/, "") + ".png");
    await page.locator("#c").screenshot({ path: shot });
    records.push({ file: jobs[i].file, ...rec, screenshot: shot, console: messages.slice(before) });
  }
  const agent = await page.evaluate(() => navigator.userAgent);
  const version = (agent.match(/Chrome\/([\d.]+)/) || [null, "?"])[1];
  records.forEach((r) => (r.browser = `Chromium ${version}`));
  fs.writeFileSync(prefix + ".bin", Buffer.concat(chunks));
  fs.writeFileSync(prefix + ".json", JSON.stringify(records));
} catch (e) {
  console.error(`browser_pose failed: ${e && e.stack ? e.stack : e}`);
  process.exitCode = 2;
} finally {
  if (browser) await browser.close();
  if (server) server.close();
}
