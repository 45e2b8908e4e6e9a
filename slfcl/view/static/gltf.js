// gltf.js — the few parts of glTF 2.0 binary (.glb) the viewer reads: per mesh primitive its
// float attributes and its triangle indices, with the node transforms applied to positions,
// normals and dp/du (slfcl/view/gltf.py writes world space, so these are identities there).
"use strict";

const GLB_MAGIC = 0x46546c67, CHUNK_JSON = 0x4e4f534a, CHUNK_BIN = 0x004e4942;
const COMPONENTS = {SCALAR: 1, VEC2: 2, VEC3: 3, VEC4: 4};
const ARRAYS = {5126: Float32Array, 5125: Uint32Array, 5123: Uint16Array, 5121: Uint8Array};

function parseGLB(buffer, name) {
  const dv = new DataView(buffer);
  if (buffer.byteLength < 20 || dv.getUint32(0, true) !== GLB_MAGIC)
    throw new Error(`${name}: not a glTF binary file (.glb)`);
  if (dv.getUint32(4, true) !== 2) throw new Error(`${name}: glTF version ${dv.getUint32(4, true)}, the viewer reads 2`);
  let off = 12, json = null, bin = null;
  while (off + 8 <= buffer.byteLength) {
    const len = dv.getUint32(off, true), type = dv.getUint32(off + 4, true);
    if (off + 8 + len > buffer.byteLength) throw new Error(`${name}: chunk at byte ${off} runs past the file's end`);
    if (type === CHUNK_JSON) json = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, off + 8, len)));
    else if (type === CHUNK_BIN) bin = buffer.slice(off + 8, off + 8 + len);
    off += 8 + ((len + 3) & ~3);
  }
  if (!json) throw new Error(`${name}: no JSON chunk`);
  return {json, bin};
}

function accessorArray(g, index, name) {
  const acc = g.json.accessors[index];
  const view = g.json.bufferViews[acc.bufferView];
  const Type = ARRAYS[acc.componentType];
  const n = COMPONENTS[acc.type];
  if (!Type || !n) throw new Error(`${name}: accessor ${index} of an unsupported type`);
  const start = (view.byteOffset || 0) + (acc.byteOffset || 0);
  const stride = view.byteStride || n * Type.BYTES_PER_ELEMENT;
  const out = new Type(acc.count * n);
  const src = new DataView(g.bin);
  for (let i = 0; i < acc.count; ++i)
    for (let c = 0; c < n; ++c) {
      const o = start + i * stride + c * Type.BYTES_PER_ELEMENT;
      out[i * n + c] = Type === Float32Array ? src.getFloat32(o, true) : Type === Uint32Array ? src.getUint32(o, true)
        : Type === Uint16Array ? src.getUint16(o, true) : src.getUint8(o);
    }
  return out;
}

function nodeMatrix(node) {
  if (node.matrix) return Float64Array.from(node.matrix);
  const m = new Float64Array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]);
  if (node.rotation || node.scale) {
    const [x, y, z, w] = node.rotation || [0, 0, 0, 1], [sx, sy, sz] = node.scale || [1, 1, 1];
    const r = [1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w),
               2 * (x * y - z * w), 1 - 2 * (x * x + z * z), 2 * (y * z + x * w),
               2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)];
    for (let c = 0; c < 3; ++c) for (let k = 0; k < 3; ++k) m[c * 4 + k] = r[c * 3 + k] * [sx, sy, sz][c];
  }
  if (node.translation) { m[12] = node.translation[0]; m[13] = node.translation[1]; m[14] = node.translation[2]; }
  return m;
}

function mulMat(a, b) {          // column-major 4x4: a * b
  const o = new Float64Array(16);
  for (let c = 0; c < 4; ++c) for (let r = 0; r < 4; ++r) {
    let s = 0;
    for (let k = 0; k < 4; ++k) s += a[k * 4 + r] * b[c * 4 + k];
    o[c * 4 + r] = s;
  }
  return o;
}

function transform(arr, m, point) {
  const isId = m.every((x, i) => x === (i % 5 === 0 ? 1 : 0));
  if (isId) return arr;
  const out = new Float32Array(arr.length);
  for (let i = 0; i < arr.length; i += 3) {
    const x = arr[i], y = arr[i + 1], z = arr[i + 2];
    for (let r = 0; r < 3; ++r) out[i + r] = m[r] * x + m[4 + r] * y + m[8 + r] * z + (point ? m[12 + r] : 0);
  }
  return out;
}

// [{name, position, normal, dpdu, uv (the capture's: v flipped back), indices}] of every primitive.
function glbMeshes(buffer, name) {
  const g = parseGLB(buffer, name);
  const out = [];
  const visit = (ni, parent) => {
    const node = g.json.nodes[ni];
    const m = mulMat(parent, nodeMatrix(node));
    if (node.mesh !== undefined) {
      const mesh = g.json.meshes[node.mesh];
      const label = (mesh.extras && mesh.extras.slfcl_object) || mesh.name || node.name || `mesh ${node.mesh}`;
      for (const prim of mesh.primitives) {
        if ((prim.mode ?? 4) !== 4) continue;           // triangles only
        const at = prim.attributes;
        if (at.POSITION === undefined) throw new Error(`${name}: mesh ${label} has no positions`);
        const position = transform(accessorArray(g, at.POSITION, name), m, true);
        const count = position.length / 3;
        const uv = at.TEXCOORD_0 === undefined ? null : accessorArray(g, at.TEXCOORD_0, name);
        if (uv) for (let i = 1; i < uv.length; i += 2) uv[i] = 1 - uv[i];
        const normal = at.NORMAL === undefined ? null : transform(accessorArray(g, at.NORMAL, name), m, false);
        const dpdu = at._DPDU === undefined ? null : transform(accessorArray(g, at._DPDU, name), m, false);
        let indices = prim.indices === undefined ? null : accessorArray(g, prim.indices, name);
        if (!indices) indices = Uint32Array.from({length: count}, (_, i) => i);
        out.push({name: label, position, normal, dpdu, uv, indices: Uint32Array.from(indices), count});
      }
    }
    for (const c of node.children || []) visit(c, m);
  };
  const scene = g.json.scenes ? g.json.scenes[g.json.scene || 0] : {nodes: g.json.nodes.map((_, i) => i)};
  for (const ni of scene.nodes) visit(ni, new Float64Array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]));
  return out;
}
