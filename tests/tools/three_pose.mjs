// Pose glTF/GLB (GLTFLoader) and FBX (FBXLoader) files with three.js as a web viewer would, in plain
// Node (no browser, no WebGL).
//
// Usage: node tests/tools/three_pose.mjs JOBS.json OUT_PREFIX
//   JOBS.json: [{"file": "a.glb", "times": [0, 0.5]}, ...]   times in seconds; null = no animation
// Writes OUT_PREFIX.json (one record per job: meshes, counts, per-time array references) and
// OUT_PREFIX.bin (float64 little-endian world positions, metres; the JSON gives byte offsets).
//
// Each file is parsed with GLTFLoader from an ArrayBuffer (no fetch, no DOM). With times, the
// first animation plays through an AnimationMixer (LoopOnce, clamped at its end, as a player that
// stops on the last frame) set to each time; then the scene's world matrices are updated and each
// SkinnedMesh's vertices come from getVertexPosition (morph targets, then bone transforms, in the
// mesh's local frame) times the mesh's matrixWorld. Exit code 0 when every job ran (a file three
// could not parse is reported as {"error": ...}), 2 when the tool itself could not run.
import fs from "node:fs";
import path from "node:path";
import { fileURLToPath, pathToFileURL } from "node:url";
import * as THREE from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
import { FBXLoader } from "three/addons/loaders/FBXLoader.js";
import { MeshoptDecoder } from "three/addons/libs/meshopt_decoder.module.js";

function parseFile(file) {
  const bytes = fs.readFileSync(file);
  const buffer = bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength);
  if (file.toLowerCase().endsWith(".fbx")) {
    // FBXLoader parses synchronously and returns the scene group (animations on it)
    const group = new FBXLoader().parse(buffer, path.dirname(path.resolve(file)) + "/");
    return Promise.resolve({ scene: group, animations: group.animations });
  }
  const loader = new GLTFLoader();
  loader.setMeshoptDecoder(MeshoptDecoder); // what a web viewer sets up for EXT_meshopt_compression
  // .gltf + .bin: external buffers resolve beside the file through a file:// base URL
  const base = pathToFileURL(path.dirname(path.resolve(file))).href + "/";
  return new Promise((resolve, reject) => loader.parse(buffer, base, resolve, reject));
}

// three's FileLoader fetches external .bin buffers; in Node, serve file:// paths from disk.
const realFetch = globalThis.fetch;
globalThis.fetch = async (url, opts) => {
  const u = typeof url === "string" ? url : url.url;
  if (u.startsWith("file:")) return new Response(fs.readFileSync(fileURLToPath(u)), { status: 200 });
  return realFetch(url, opts);
};

// FileLoader reports download progress with the DOM's ProgressEvent, which Node lacks.
if (typeof globalThis.ProgressEvent === "undefined") {
  globalThis.ProgressEvent = class ProgressEvent extends Event {
    constructor(type, init = {}) {
      super(type);
      this.lengthComputable = !!init.lengthComputable;
      this.loaded = init.loaded || 0;
      this.total = init.total || 0;
    }
  };
}

class Blob64 {
  constructor() { this.chunks = []; this.size = 0; }
  put(f64) {
    const offset = this.size;
    this.chunks.push(Buffer.from(f64.buffer, f64.byteOffset, f64.byteLength));
    this.size += f64.byteLength;
    return [offset, f64.length];
  }
}

function influenceHistogram(geometry) {
  // what three skins with: skinIndex/skinWeight (JOINTS_0/WEIGHTS_0) only, 4 per vertex
  const w = geometry.attributes.skinWeight;
  const hist = [0, 0, 0, 0, 0];
  if (!w) return hist;
  for (let i = 0; i < w.count; i++) {
    let n = 0;
    for (let k = 0; k < 4; k++) if (w.getComponent(i, k) !== 0) n++;
    hist[n]++;
  }
  return hist;
}

function attributeArray(attr) {
  if (!attr) return null;
  const out = new Array(attr.count);
  for (let i = 0; i < attr.count; i++) out[i] = attr.getX(i);
  return out;
}

async function run(job, blob) {
  let gltf;
  try {
    gltf = await parseFile(job.file);
  } catch (e) {
    return { file: job.file, error: String(e && e.message ? e.message : e) };
  }
  const scene = gltf.scene;
  const meshes = [];
  scene.traverse((o) => { if (o.isSkinnedMesh || o.isMesh) meshes.push(o); });
  const clip = gltf.animations[0];
  let mixer = null;
  if (clip && job.times && job.times.some((t) => t !== null)) {
    mixer = new THREE.AnimationMixer(scene);
    const action = mixer.clipAction(clip);
    action.setLoop(THREE.LoopOnce, 1);
    action.clampWhenFinished = true;
    action.play();
  }
  const record = {
    file: job.file,
    three: THREE.REVISION,
    animations: gltf.animations.map((a) => ({ name: a.name, duration: a.duration, tracks: a.tracks.length,
      track_names: a.tracks.map((t) => t.name) })),
    meshes: meshes.map((m) => {
      const g = m.geometry;
      return {
        name: m.name,
        skinned: !!m.isSkinnedMesh,
        vertices: g.attributes.position.count,
        attributes: Object.keys(g.attributes),
        bones: m.isSkinnedMesh ? m.skeleton.bones.length : 0,
        bone_names: m.isSkinnedMesh ? m.skeleton.bones.map((b) => b.name) : [],
        morph_targets: g.morphAttributes.position ? g.morphAttributes.position.length : 0,
        morph_targets_relative: g.morphTargetsRelative,
        morph_target_names: m.morphTargetDictionary ? Object.keys(m.morphTargetDictionary) : [],
        influences_histogram: influenceHistogram(g),
        mhr_vertex: attributeArray(g.attributes._mhr_vertex),
      };
    }),
    poses: [],
  };
  const v = new THREE.Vector3();
  for (const t of job.times || [null]) {
    if (mixer && t !== null) mixer.setTime(t);
    scene.updateMatrixWorld(true);
    const pose = { time: t, meshes: [] };
    for (const m of meshes) {
      if (m.isSkinnedMesh) m.skeleton.update();
      const n = m.geometry.attributes.position.count;
      const out = new Float64Array(3 * n);
      for (let i = 0; i < n; i++) {
        m.getVertexPosition(i, v);
        v.applyMatrix4(m.matrixWorld);
        out[3 * i] = v.x; out[3 * i + 1] = v.y; out[3 * i + 2] = v.z;
      }
      pose.meshes.push({ name: m.name, positions: blob.put(out),
        morph_influences: m.morphTargetInfluences ? Array.from(m.morphTargetInfluences) : [] });
    }
    record.poses.push(pose);
  }
  return record;
}

const [jobsFile, prefix] = process.argv.slice(2);
if (!jobsFile || !prefix) {
  console.error("usage: node three_pose.mjs JOBS.json OUT_PREFIX");
  process.exit(2);
}
try {
  const jobs = JSON.parse(fs.readFileSync(jobsFile, "utf8"));
  const blob = new Blob64();
  const records = [];
  for (const job of jobs) records.push(await run(job, blob));
  fs.writeFileSync(prefix + ".bin", Buffer.concat(blob.chunks));
  fs.writeFileSync(prefix + ".json", JSON.stringify(records));
} catch (e) {
  console.error(`three_pose failed: ${e && e.stack ? e.stack : e}`);
  process.exit(2);
}
