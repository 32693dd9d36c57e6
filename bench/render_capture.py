#!/usr/bin/env python3
"""Render synthetic calibrated multi-view captures with ground truth.

    python3 bench/render_capture.py --character CHAR [options] --out DIR
    python3 bench/render_capture.py --verify DIR        # re-check a finished capture

The script makes its own virtual environment on first use (bench/.venv-render: numpy,
numba, pillow, pygltflib, opencv-python-headless<5 for the read-back checks) and re-runs
itself inside it. It is a stand-alone renderer: it shares no code with softcap and
imports nothing from the Rust project.

What it does
------------
A character is posed frame by frame, placed in a static textured room and seen by a
calibrated rig of pinhole cameras; the images, exact masks, calibration and the ground
truth (posed meshes, joints, every setting) are written in the capture layout below.

Characters (--character):
  * a glTF 2.0 skinned character (.glb or .gltf path): read with pygltflib, posed by
    linear blend skinning from an animation clip (--clip, index or name) sampled at
    --start + i / --fps (default start: the clip's first key time). The rest pose is the
    skin under the nodes' own (un-animated) transforms. Vertices that the glTF splits at
    UV seams are welded for the GT mesh (same rest position and skin weights). glTF
    (x, y, z) maps to world s * (x, -z, y) (front +Z -> world -y, +Y up -> world +z).
    Scale: rest-pose height -> --height (1.75 m) for humanoids; the Fox (detected by its
    b_Spine02_03 joint, or --withers) gets its withers at 0.60 m (withers = highest rest
    vertex within 5 % of the body length of the front-leg joints: 67.03 glTF units).
  * makehuman: the MakeHuman hm08 base mesh (group `body` only; helper-* and joint-*
    groups dropped), its default skeleton (.mhskel: joints are means of vertex sets) and
    skin weights (.mhw), driven by a BVH motion (--bvh). Retargeting: every mapped
    MakeHuman bone chain takes the world rotation of its BVH driver joint relative to the
    BVH rest pose, composed with a per-chain rest alignment (the smallest rotation that
    turns the MakeHuman rest chain direction onto the BVH rest segment direction, taken
    hierarchically so that no twist is introduced at hinges); unmapped bones (fingers,
    toes, face) move rigidly with their parent. Bone lengths stay MakeHuman's; the root
    translation is scaled by the leg-length ratio. Known skeletons: the DAZ/MakeHuman-style
    hierarchy of cmu_daz_rgbdacquisition (hip, abdomen, chest, rcollar, rshoulder, ...; its
    names do not match the MakeHuman ones, so they are mapped), the 31-joint CMU one of
    cmu_01_01 (Hips, LowerBack, LeftUpLeg, ...) and the same skeleton under the cgspeed
    "max" names of cmu_131 (Hips, lowerback, LeftHip, LeftCollar, ...). NB: the
    cmu_daz_rgbdacquisition files say Frame Time 0.04 (25 fps), but their gait (a step
    every ~73 frames, 0.75 cm of travel per frame) is that of 120 fps: pass --bvh-fps 120.
    GT joints are the posed heads of every MakeHuman bone (spine05 = pelvis, neck01,
    head, upperarm01.L, lowerarm01.L, wrist.L, upperleg01.L, lowerleg01.L, foot.L, ...
    as named in the .mhskel).
    Body shape: --height (overall standing height of the rest mesh), --girth (scales
    limb cross-sections about each bone's axis), --torso-girth (the same for pelvis,
    spine and chest; default = --girth). Head, hands and feet keep their size.

Placement: the x/y centre of the body's bounding box over the whole sequence is put at
the origin and its lowest point over the sequence at z = 0 (floor; see --ground for the
per-frame variant used for BVH motions). The subject faces -y;
--yaw DEG turns it on the spot about +z (counter-clockwise seen from above). BVH motions
are turned so that their mean heading over the rendered frames faces -y, and by default
(--travel remove) their mean horizontal travel over those frames is removed (walk in
place, as on a treadmill); --travel keep keeps it.

Rigs (--rig; camera centres in gt/info.json):
  trinocular  01 02 03 in a "Gamma" 2.75 m in front (y = -2.75): 01 top-left at
              (-0.175, -2.75, h + 0.175), 02 0.35 m to its right, 03 0.35 m below it,
              all looking along +y (h = mid-height of the subject). focal 404.8 px.
  tri_plus2   the Gamma at 01 (-0.2, -2.6, 1.1), 02 (0.2, -2.6, 1.1), 03 (-0.2, -2.6, 0.7),
              looking along +y, plus held-out 04 (2.5, -1.6, 1.3) and 05 (-2.1, 2.0, 1.6)
              looking at (0, 0, h). focal 401.4 px.
  ring5       five cameras on a circle of radius 3.0 m, 72 deg apart, 01 in front (-y),
              then counter-clockwise seen from above, at height h + 0.4, looking at
              (0, 0, h); capture 01 03 05, held out 02 04. focal: auto (the body fills
              --fill of the image height in the view where it is tallest).
  --holdouts side_back adds the 04/05 cameras of tri_plus2 as held-out views to any rig
  (e.g. trinocular); --holdouts none drops them.
  A rig's focal is lowered (and the change recorded) if the body would otherwise leave
  any view with a --margin px border; --focal F sets it (lowered the same way unless
  --allow-clip is given).

Rendering: z-buffer rasterisation (numba) at pixel centres, no anti-aliasing; the
character's base colour (glTF baseColorTexture x baseColorFactor, else the factor;
MakeHuman: --skin-colour) times a 3-D value-noise pattern (lattices 6, 3 and 1.5 cm,
three octaves) evaluated at each surface point's rest-pose position, so the pattern is
glued to the skin; Lambertian shading with smooth vertex normals, one directional
light (towards the light (0.3, -0.5, 0.8) normalised), ambient 0.38, diffuse 0.72,
two-sided, no shadows; a static room: floor z = 0 with a noise texture in 0.5 m tiles
and a far wall (vertical cylinder, radius 4.5 m, about z) with its own noise texture;
Gaussian image noise (sigma 2 grey levels) then JPEG quality 95. Masks are the visible body only (the floor
hides anything below z = 0). Pixel (u, v) = (column, row), integers at pixel centres,
principal point (319.5, 199.5) for 640 x 400. OpenCV camera: X_cam = Rot X_world + T.

Options
-------
  --character PATH|makehuman   glTF file, or `makehuman` (the MakeHuman base mesh)
  --clip N|NAME                glTF animation (default 0)
  --bvh PATH                   BVH motion for makehuman
  --bvh-fps F                  frame rate of the BVH (default: its Frame Time header)
  --start S                    first time in seconds (glTF: default first key; BVH: 0)
  --frames N (30)  --fps F (30)  frames rendered and their rate
  --loop                       wrap times past the end of the glTF clip (default clamp)
  --rig trinocular|tri_plus2|ring5 (tri_plus2)
  --holdouts default|none|side_back  default: the rig's own held-out views (tri_plus2:
                               04 05; ring5: 02 04; trinocular: none)
  --focal F|auto  --fill 0.76  --margin 3  --allow-clip
  --yaw DEG (0)   --travel remove|keep   --height M (1.75)  --withers M (0.60)
  --ground auto|frame|sequence  floor placement: `sequence` puts the lowest point of the
                               whole sequence on z = 0 (glTF default); `frame` lifts every
                               frame so that its own lowest point touches z = 0 (BVH default:
                               a foot is on the ground in walks and bends, and it cancels the
                               slow floor drift of the capture and the leg-proportion
                               differences of the retarget; wrong for jumps and runs)
  --girth G (1.0) --torso-girth G      --skin-colour R,G,B (0..1)
  --makehuman-dir DIR          folder with base.obj, default.mhskel, default_weights.mhw
                               (default: shared/data/body_mesh/makehuman_base_cc0)
  --seed N (0)                 texture and image-noise seed
  --width 640 --height-px 400  image size
  --out DIR                    output capture folder (created; must be empty or absent)
  --verify DIR                 read-back checks on a capture, printed as JSON: calibration
                               read with cv2.FileStorage (Rodrigues(R) = Rot, centres as in
                               info.json), every image and 0/255 mask present, GT joints
                               projected onto the masks (all joints; the 15 evaluator
                               joints of MakeHuman), distance of projected GT vertices
                               to the nearest mask pixel

Output layout (the capture layout of the practice captures in shared/data/rendered/)
------------------------------------------------------------------------------------
  DIR/intri.yml                 %YAML:1.0 FileStorage: names ("01", ...), K_xx, dist_xx (1x5 0)
  DIR/extri.yml                 names, R_xx (Rodrigues 3x1), Rot_xx (3x3), T_xx (3x1), metres
  DIR/images/<cam>/<frame>.jpg  640x400 colour, JPEG q95; <frame> = 000000, 000001, ...
  DIR/masks/<cam>/<frame>.png   8-bit, 255 = visible body, 0 = rest (exact)
  DIR/gt/meshes/<frame>.ply     posed skin mesh, world metres, binary little-endian, triangles
  DIR/gt/joints.json            {units, frame, up, joint_names, joint_parents,
                                 frames: [{frame, name, time, joints: {name: [x, y, z]}}]}
  DIR/gt/info.json              character, motion, times, scale, placement, cameras, focal,
                                camera centres, hold-outs, render settings, seed, timings
  DIR/gt/holdout/               intri.yml, extri.yml, images/<cam>/, masks/<cam>/ of the
                                held-out cameras (only those; never in DIR/intri.yml)
World: metres, +z up, floor z = 0, subject centred on the origin, facing -y.

Attribution and licences of the characters (renders are derived, changed works)
-------------------------------------------------------------------------------
  CesiumMan, RiggedFigure: CC-BY 4.0, (c) 2017 Cesium (Analytical Graphics, Inc.).
  BrainStem: CC-BY 4.0, (c) 2017 Keith Hunter / Smith Micro Software, Inc.
  Fox: mesh CC0 1.0 by PixelMannen (opengameart.org/content/fox-and-shiba); rigging and
       animation CC-BY 4.0 by @tomkranis (sketchfab); glTF conversion CC-BY 4.0 by
       @AsoboStudio and @scurest. Attribute all three.
  greenman: CC0 1.0 by @iP (from raylib's examples).
  MakeHuman hm08 base mesh, default skeleton and weights: CC0 1.0, (c) 2020/2021 Data
       Collection AB, Joel Palmius, Jonas Hauquier (makehumancommunity/makehuman assets;
       no MakeHuman code is used).
  CMU motions: from the CMU Graphics Lab Motion Capture Database (mocap.cs.cmu.edu),
       created with funding from NSF EIA-0196217; free for research and for inclusion in
       products, but not to be resold directly, even in converted form.
  Captures rendered from CC-BY models need the same attribution and a note that they
  were rendered (changed) from the original models.
"""

import argparse
import hashlib
import json
import math
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
VENV = os.path.join(HERE, ".venv-render")
PACKAGES = ["numpy", "numba", "pillow", "pygltflib", "opencv-python-headless<5"]


def ensure_venv():
    py = os.path.join(VENV, "bin", "python")
    if os.path.abspath(sys.executable).startswith(os.path.abspath(VENV)):
        return
    if not os.path.exists(py):
        subprocess.check_call([sys.executable, "-m", "venv", VENV])
        subprocess.check_call([py, "-m", "pip", "install", "-q"] + PACKAGES)
    os.execv(py, [py] + sys.argv)


if __name__ == "__main__":
    ensure_venv()

import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

try:
    import numba  # noqa: E402
    njit = numba.njit
except ImportError:  # pragma: no cover - slow fallback
    def njit(*a, **k):
        if a and callable(a[0]):
            return a[0]
        return lambda f: f

LIGHT = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
AMBIENT, DIFFUSE = 0.38, 0.72
NOISE_CELL = 0.015
NOISE_OCTAVES = [(0.06, 0.36), (0.03, 0.33), (0.015, 0.31)]  # (lattice m, weight)
WALL_RADIUS = 4.5
FLOOR_TILE = 0.5
IMAGE_NOISE_SIGMA = 2.0
JPEG_QUALITY = 95
GLTF_TO_WORLD_AXES = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # (x,y,z) -> (x,-z,y)

LICENCES = {
    "CesiumMan": "CC-BY 4.0 International, (c) 2017 Cesium (Analytical Graphics, Inc.), donated for glTF testing (Khronos glTF sample models).",
    "RiggedFigure": "CC-BY 4.0 International, (c) 2017 Cesium.",
    "BrainStem": "CC-BY 4.0 International, (c) 2017 Keith Hunter / Smith Micro Software, Inc.",
    "Fox": "Mesh CC0 1.0 (PixelMannen, https://opengameart.org/content/fox-and-shiba); rigging and animation CC-BY 4.0 (@tomkranis, https://sketchfab.com/3d-models/low-poly-fox-by-pixelmannen-animated-371dea88d7e04a76af5763f2a36866bc); glTF conversion CC-BY 4.0 (@AsoboStudio, @scurest). Attribute all three.",
    "greenman": "CC0 1.0 Universal, models by @iP (raylib examples).",
    "makehuman": "CC0 1.0 (MakeHuman hm08 base mesh, default skeleton and weights; (c) 2020/2021 Data Collection AB, Joel Palmius, Jonas Hauquier).",
    "cmu": "CMU Graphics Lab Motion Capture Database (http://mocap.cs.cmu.edu), created with funding from NSF EIA-0196217: free for research and for inclusion in products, may not be resold directly, even in converted form.",
}


def describe_path(path):
    """A path for the outputs that never names this machine: from `shared/` on if the
    file lies in a shared data folder, else the file name."""
    p = os.path.abspath(path).replace(os.sep, "/")
    k = p.find("/shared/")
    return p[k + 1:] if k >= 0 else os.path.basename(p)


def sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        h.update(f.read())
    return h.hexdigest()


# ----------------------------------------------------------------------------- maths

def normalize(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def rot_z(deg):
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def rot_axis_batch(axis, deg):
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    if axis == "X":
        m = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == "Y":
        m = [[c, z, s], [z, o, z], [-s, z, c]]
    else:
        m = [[c, -s, z], [s, c, z], [z, z, o]]
    return np.moveaxis(np.array(m), [0, 1], [-2, -1])


def min_rotation(a, b):
    """Smallest rotation matrix turning direction a onto direction b."""
    a, b = normalize(a), normalize(b)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    s = np.linalg.norm(v)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        p = np.cross(a, [1, 0, 0])
        if np.linalg.norm(p) < 1e-6:
            p = np.cross(a, [0, 1, 0])
        p = normalize(p)
        return 2 * np.outer(p, p) - np.eye(3)
    k = v / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    ang = math.atan2(s, c)
    return np.eye(3) + math.sin(ang) * K + (1 - math.cos(ang)) * K @ K


def rodrigues(R):
    """Rotation matrix -> rotation vector (as cv2.Rodrigues)."""
    R = np.asarray(R, float)
    c = (np.trace(R) - 1) / 2
    c = min(1.0, max(-1.0, c))
    ang = math.acos(c)
    if ang < 1e-12:
        return np.zeros(3)
    if ang > math.pi - 1e-6:
        # axis from the symmetric part
        M = (R + np.eye(3)) / 2
        k = np.argmax(np.diag(M))
        axis = M[:, k] / math.sqrt(M[k, k])
        return axis * ang
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w / (2 * math.sin(ang)) * ang


def quat_to_mat(q):
    """glTF quaternion [x, y, z, w] (arrays ...x4) -> rotation matrices ...x3x3."""
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def slerp(q0, q1, a):
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + a * (q1 - q0)
        return q / np.linalg.norm(q)
    th = math.acos(d)
    return (math.sin((1 - a) * th) * q0 + math.sin(a * th) * q1) / math.sin(th)


def trs(t, r, s):
    M = np.eye(4)
    M[:3, :3] = quat_to_mat(r) * np.asarray(s, float)[None, :]
    M[:3, 3] = t
    return M


def look_at(C, target):
    f = normalize(np.asarray(target, float) - C)
    x = np.cross(f, [0, 0, 1.0])
    x = x / np.linalg.norm(x)
    y = np.cross(f, x)
    Rot = np.stack([x, y, f])
    return Rot


def looking_along_y():
    return np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])


# ----------------------------------------------------------------------------- glTF

GL_TYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
GL_COUNT = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


class Gltf:
    def __init__(self, path):
        import pygltflib
        self.path = path
        self.g = pygltflib.GLTF2().load(path)
        g = self.g
        if path.lower().endswith(".glb"):
            self.bin = g.binary_blob()
        else:
            self.bin = None
        self.buffers = []
        for b in g.buffers:
            if b.uri is None:
                self.buffers.append(self.bin)
            elif b.uri.startswith("data:"):
                import base64
                self.buffers.append(base64.b64decode(b.uri.split(",", 1)[1]))
            else:
                with open(os.path.join(os.path.dirname(path), b.uri), "rb") as f:
                    self.buffers.append(f.read())

    def view_bytes(self, vi):
        bv = self.g.bufferViews[vi]
        buf = self.buffers[bv.buffer]
        off = bv.byteOffset or 0
        return buf[off:off + bv.byteLength], bv.byteStride

    def accessor(self, ai):
        a = self.g.accessors[ai]
        dt = np.dtype(GL_TYPES[a.componentType]).newbyteorder("<")
        n = GL_COUNT[a.type]
        if a.bufferView is None:
            out = np.zeros((a.count, n), dt)
        else:
            data, stride = self.view_bytes(a.bufferView)
            off = a.byteOffset or 0
            item = dt.itemsize * n
            if stride and stride != item:
                raw = np.frombuffer(data, np.uint8, count=stride * (a.count - 1) + item, offset=off)
                rows = np.lib.stride_tricks.as_strided(raw, (a.count, item), (stride, 1))
                out = np.ascontiguousarray(rows).view(dt).reshape(a.count, n)
            else:
                out = np.frombuffer(data, dt, count=a.count * n, offset=off).reshape(a.count, n)
        out = out.astype(np.float64) if a.componentType == 5126 or a.normalized else out.astype(np.int64)
        if a.normalized and a.componentType != 5126:
            scale = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}[a.componentType]
            out = np.maximum(out / scale, -1.0)
        if a.sparse is not None:
            s = a.sparse
            idt = np.dtype(GL_TYPES[s.indices.componentType]).newbyteorder("<")
            d, _ = self.view_bytes(s.indices.bufferView)
            idx = np.frombuffer(d, idt, count=s.count, offset=s.indices.byteOffset or 0).astype(np.int64)
            d, _ = self.view_bytes(s.values.bufferView)
            vals = np.frombuffer(d, dt, count=s.count * n, offset=s.values.byteOffset or 0).reshape(s.count, n)
            out = out.copy()
            out[idx] = vals
        return out

    def image(self, ti):
        import io
        tex = self.g.textures[ti]
        im = self.g.images[tex.source]
        if im.bufferView is not None:
            data, _ = self.view_bytes(im.bufferView)
        elif im.uri.startswith("data:"):
            import base64
            data = base64.b64decode(im.uri.split(",", 1)[1])
        else:
            with open(os.path.join(os.path.dirname(self.path), im.uri), "rb") as f:
                data = f.read()
        return np.asarray(Image.open(io.BytesIO(bytes(data))).convert("RGB"), np.float32) / 255.0


class GltfCharacter:
    """A skinned glTF character: rest mesh, welded GT topology, posing by LBS."""

    def __init__(self, path, clip, loop):
        self.gl = Gltf(path)
        g = self.gl.g
        self.path = path
        self.name = os.path.splitext(os.path.basename(path))[0]
        n = len(g.nodes)
        self.parent = [-1] * n
        for i, nd in enumerate(g.nodes):
            for c in nd.children or []:
                self.parent[c] = i
        self.order = []
        seen = set()

        def visit(i):
            if i in seen:
                return
            if self.parent[i] >= 0:
                visit(self.parent[i])
            seen.add(i)
            self.order.append(i)
        for i in range(n):
            visit(i)
        self.default = []
        for nd in g.nodes:
            if nd.matrix is not None:
                M = np.array(nd.matrix, float).reshape(4, 4).T
                self.default.append(("m", M))
            else:
                self.default.append(("trs", np.array(nd.translation or [0, 0, 0], float),
                                     np.array(nd.rotation or [0, 0, 0, 1], float),
                                     np.array(nd.scale or [1, 1, 1], float)))
        # animation
        self.loop = loop
        self.clip_index, self.clip_name, self.channels = None, None, []
        self.clip_start = self.clip_end = 0.0
        if g.animations:
            if isinstance(clip, str) and not clip.lstrip("-").isdigit():
                names = [a.name for a in g.animations]
                if clip not in names:
                    raise SystemExit(f"{path}: no animation named {clip!r} (have {names})")
                ci = names.index(clip)
            else:
                ci = int(clip)
            an = g.animations[ci]
            self.clip_index = ci
            self.clip_name = an.name or f"animation_{ci}"
            t0, t1 = 1e30, -1e30
            for ch in an.channels:
                if ch.target.path not in ("translation", "rotation", "scale") or ch.target.node is None:
                    continue
                smp = an.samplers[ch.sampler]
                times = self.gl.accessor(smp.input)[:, 0]
                vals = self.gl.accessor(smp.output)
                self.channels.append((ch.target.node, ch.target.path, smp.interpolation or "LINEAR", times, vals))
                t0, t1 = min(t0, times[0]), max(t1, times[-1])
            self.clip_start, self.clip_end = float(t0), float(t1)
        self._load_mesh()

    # -- mesh
    def _load_mesh(self):
        g = self.gl.g
        nodes = [i for i, nd in enumerate(g.nodes) if nd.mesh is not None]
        pos, uv, jnt, wgt, tris, tmat, owner = [], [], [], [], [], [], []
        self.materials = []   # (factor rgb, texture array or None)
        mat_index = {}
        self.skin = None
        base = 0
        for ni in nodes:
            nd = g.nodes[ni]
            if nd.skin is not None:
                if self.skin is None:
                    self.skin = nd.skin
                elif self.skin != nd.skin:
                    raise SystemExit("several skins are not supported")
            for pr in g.meshes[nd.mesh].primitives:
                if (pr.mode if pr.mode is not None else 4) != 4:
                    continue
                P = self.gl.accessor(pr.attributes.POSITION)
                m = len(P)
                pos.append(P)
                uv.append(self.gl.accessor(pr.attributes.TEXCOORD_0) if pr.attributes.TEXCOORD_0 is not None else np.zeros((m, 2)))
                if nd.skin is not None and pr.attributes.JOINTS_0 is not None:
                    jnt.append(self.gl.accessor(pr.attributes.JOINTS_0))
                    wgt.append(self.gl.accessor(pr.attributes.WEIGHTS_0))
                    owner.append(np.full(m, -1))
                else:
                    jnt.append(np.zeros((m, 4), np.int64))
                    wgt.append(np.zeros((m, 4)))
                    owner.append(np.full(m, ni))
                idx = self.gl.accessor(pr.indices)[:, 0] if pr.indices is not None else np.arange(m)
                tris.append(idx.reshape(-1, 3) + base)
                key = pr.material if pr.material is not None else -1
                if key not in mat_index:
                    mat_index[key] = len(self.materials)
                    factor, tex = np.array([1.0, 1.0, 1.0]), None
                    if key >= 0:
                        pbr = g.materials[key].pbrMetallicRoughness
                        if pbr is not None:
                            if pbr.baseColorFactor is not None:
                                factor = np.array(pbr.baseColorFactor[:3], float)
                            if pbr.baseColorTexture is not None:
                                tex = self.gl.image(pbr.baseColorTexture.index)
                    else:
                        factor = np.array([0.8, 0.8, 0.8])
                    self.materials.append((factor, tex))
                tmat.append(np.full(len(idx) // 3, mat_index[key]))
                base += m
        self.raw_pos = np.concatenate(pos)
        self.raw_uv = np.concatenate(uv)
        J = np.concatenate(jnt)
        W = np.concatenate(wgt)
        s = W.sum(1, keepdims=True)
        W = np.where(s > 0, W / np.where(s > 0, s, 1), W)
        self.raw_joints, self.raw_weights = J, W
        self.raw_owner = np.concatenate(owner)
        self.raw_tris = np.concatenate(tris).astype(np.int64)
        self.tri_mat = np.concatenate(tmat).astype(np.int64)
        skin = g.skins[self.skin]
        self.joint_nodes = list(skin.joints)
        if skin.inverseBindMatrices is not None:
            self.ibm = self.gl.accessor(skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
        else:
            self.ibm = np.tile(np.eye(4), (len(self.joint_nodes), 1, 1))
        self.joint_names = []
        for k, ni in enumerate(self.joint_nodes):
            nm = g.nodes[ni].name
            self.joint_names.append(nm if nm else f"joint_{k}")
        jset = {ni: k for k, ni in enumerate(self.joint_nodes)}
        self.joint_parents = []
        for ni in self.joint_nodes:
            p = self.parent[ni]
            while p >= 0 and p not in jset:
                p = self.parent[p]
            self.joint_parents.append(jset.get(p, -1))
        # weld: same rest position and same skinning
        Wr = np.round(W, 6)
        order = np.argsort(-Wr, axis=1, kind="stable")
        Js = np.take_along_axis(np.where(Wr > 0, J, -1), order, 1)
        Ws = np.take_along_axis(Wr, order, 1)
        key = np.concatenate([np.round(self.raw_pos, 6), Js.astype(float), Ws, self.raw_owner[:, None].astype(float)], 1)
        _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
        # keep first-appearance order
        order_first = np.argsort(first)
        remap = np.empty_like(order_first)
        remap[order_first] = np.arange(len(order_first))
        self.weld = remap[inv.reshape(-1)]
        self.weld_src = first[order_first]
        gt_tris = self.weld[self.raw_tris]
        ok = (gt_tris[:, 0] != gt_tris[:, 1]) & (gt_tris[:, 1] != gt_tris[:, 2]) & (gt_tris[:, 0] != gt_tris[:, 2])
        self.gt_tris = gt_tris[ok]
        self.excluded = []

    # -- animation
    def local_at(self, t):
        L = {}
        over = {}
        if t is not None:
            for node, path, interp, times, vals in self.channels:
                if interp == "CUBICSPLINE":
                    v3 = vals.reshape(len(times), 3, -1)
                    tt = float(np.clip(t, times[0], times[-1]))
                    k = int(np.clip(np.searchsorted(times, tt, side="right") - 1, 0, len(times) - 1))
                    if k >= len(times) - 1:
                        v = v3[-1, 1]
                    else:
                        dt = times[k + 1] - times[k]
                        s = (tt - times[k]) / dt
                        p0, m0 = v3[k, 1], v3[k, 2] * dt
                        p1, m1 = v3[k + 1, 1], v3[k + 1, 0] * dt
                        v = ((2 * s**3 - 3 * s**2 + 1) * p0 + (s**3 - 2 * s**2 + s) * m0
                             + (-2 * s**3 + 3 * s**2) * p1 + (s**3 - s**2) * m1)
                    if path == "rotation":
                        v = v / np.linalg.norm(v)
                else:
                    if t <= times[0]:
                        v = vals[0]
                    elif t >= times[-1]:
                        v = vals[-1]
                    else:
                        k = int(np.searchsorted(times, t, side="right") - 1)
                        if interp == "STEP":
                            v = vals[k]
                        else:
                            a = (t - times[k]) / (times[k + 1] - times[k])
                            if path == "rotation":
                                v = slerp(vals[k], vals[k + 1], a)
                            else:
                                v = (1 - a) * vals[k] + a * vals[k + 1]
                over[(node, path)] = np.asarray(v, float)
        for i, d in enumerate(self.default):
            if d[0] == "m" and not any((i, p) in over for p in ("translation", "rotation", "scale")):
                L[i] = d[1]
            else:
                if d[0] == "m":
                    raise SystemExit("animated node with a matrix transform")
                t_, r_, s_ = d[1], d[2], d[3]
                t_ = over.get((i, "translation"), t_)
                r_ = over.get((i, "rotation"), r_)
                s_ = over.get((i, "scale"), s_)
                L[i] = trs(t_, r_, s_)
        return L

    def globals_at(self, t):
        L = self.local_at(t)
        G = {}
        for i in self.order:
            p = self.parent[i]
            G[i] = L[i] if p < 0 else G[p] @ L[i]
        return G

    def clip_time(self, t):
        if self.loop and self.clip_end > self.clip_start:
            span = self.clip_end - self.clip_start
            return self.clip_start + ((t - self.clip_start) % span)
        return t

    def pose_gltf(self, t):
        """Welded skin vertices and joint origins in glTF scene units (Y up) at time t
        (None = rest pose under the default node transforms)."""
        G = self.globals_at(None if t is None else self.clip_time(t))
        Jm = np.stack([G[ni] @ self.ibm[k] for k, ni in enumerate(self.joint_nodes)])
        src = self.weld_src
        P = np.concatenate([self.raw_pos[src], np.ones((len(src), 1))], 1)
        M = np.einsum("nk,nkab->nab", self.raw_weights[src], Jm[self.raw_joints[src]])
        owner = self.raw_owner[src]
        rigid = owner >= 0
        if rigid.any():
            M[rigid] = np.stack([G[o] for o in owner[rigid]])
        V = np.einsum("nab,nb->na", M, P)[:, :3]
        joints = np.stack([G[ni][:3, 3] for ni in self.joint_nodes])
        return V, joints


# ----------------------------------------------------------------------------- BVH

def parse_bvh(path):
    with open(path) as f:
        toks = f.read().split()
    i = 0
    names, parents, offsets, channels, ends = [], [], [], [], {}
    stack = []
    while True:
        t = toks[i]
        if t == "HIERARCHY":
            i += 1
        elif t in ("ROOT", "JOINT"):
            names.append(toks[i + 1])
            parents.append(stack[-1] if stack else -1)
            i += 2
        elif t == "End":
            j = i + 2
            assert toks[j] == "{" and toks[j + 1] == "OFFSET"
            ends[len(names) - 1 if not stack else stack[-1]] = [float(x) for x in toks[j + 2:j + 5]]
            assert toks[j + 5] == "}"
            i = j + 6
        elif t == "{":
            stack.append(len(names) - 1)
            i += 1
        elif t == "}":
            stack.pop()
            i += 1
        elif t == "OFFSET":
            offsets.append([float(x) for x in toks[i + 1:i + 4]])
            i += 4
        elif t == "CHANNELS":
            n = int(toks[i + 1])
            channels.append(toks[i + 2:i + 2 + n])
            i += 2 + n
        elif t == "MOTION":
            nf = int(toks[i + 2])
            ft = float(toks[i + 5])
            i += 6
            break
        else:
            raise SystemExit(f"{path}: unexpected token {t!r}")
    data = np.array(toks[i:], float)
    nch = sum(len(c) for c in channels)
    data = data[: nf * nch].reshape(nf, nch)
    return dict(names=names, parents=parents, offsets=np.array(offsets), channels=channels,
                data=data, frame_time=ft, ends=ends)


def bvh_fk(b, frames):
    """Global rotations (F, J, 3, 3) and positions (F, J, 3) at the given (fractional)
    frame indices; rotations are interpolated per channel-angle linearly between the two
    neighbouring frames (small steps at mocap rates)."""
    data = b["data"]
    f0 = np.clip(np.floor(frames).astype(int), 0, len(data) - 1)
    f1 = np.clip(f0 + 1, 0, len(data) - 1)
    a = (np.asarray(frames) - f0)[:, None]
    d0, d1 = data[f0], data[f1]
    # unwrap angle jumps before blending
    diff = d1 - d0
    diff = (diff + 180.0) % 360.0 - 180.0
    d = d0 + a * diff
    pos_d = d0 + a * (d1 - d0)
    F, J = len(frames), len(b["names"])
    Gr = np.zeros((F, J, 3, 3))
    Gp = np.zeros((F, J, 3))
    col = 0
    for j in range(J):
        R = np.tile(np.eye(3), (F, 1, 1))
        t = np.zeros((F, 3))
        for ch in b["channels"][j]:
            if ch.endswith("position"):
                t[:, "XYZ".index(ch[0])] = pos_d[:, col]
            else:
                R = R @ rot_axis_batch(ch[0], d[:, col])
            col += 1
        p = b["parents"][j]
        off = b["offsets"][j]
        if p < 0:
            Gr[:, j] = R
            Gp[:, j] = off + t
        else:
            Gr[:, j] = Gr[:, p] @ R
            Gp[:, j] = Gp[:, p] + np.einsum("fab,fb->fa", Gr[:, p], off[None, :] + t)
    return Gr, Gp


def bvh_rest(b):
    J = len(b["names"])
    P = np.zeros((J, 3))
    for j in range(J):
        p = b["parents"][j]
        P[j] = b["offsets"][j] + (P[p] if p >= 0 else 0)
    return P


# MakeHuman bone chains: (MakeHuman bones, BVH driver joint, MakeHuman segment
# (joint name, joint name) or None to inherit the parent's rest alignment, BVH segment).
def _sided(spec, sides):
    out = []
    for bones, drv, mseg, bseg in spec:
        if "{S}" in " ".join(bones) or "{s}" in drv or "{S}" in drv:
            for S, s, Side in sides:
                f = lambda x: x.format(S=S, s=s, Side=Side) if x else x
                out.append(([f(x) for x in bones], f(drv),
                            tuple(f(x) for x in mseg) if mseg else None,
                            tuple(f(x) for x in bseg) if bseg else None))
        else:
            out.append((bones, drv, mseg, bseg))
    return out


# Rest alignment is taken once per group (the whole spine, the whole neck, each arm and
# leg segment, each foot); the bones after a group's first entry inherit it, so the bone
# layouts of the two skeletons (MakeHuman's backward-leaning neck03, its sternal clavicle
# heads) do not tilt the head or drop the shoulders.
DAZ_MAP = _sided([
    (["root", "spine05", "spine04", "spine03"], "hip", ("spine05.head", "neck01.head"), ("hip", "neck")),
    (["spine02"], "abdomen", None, None),
    (["spine01"], "chest", None, None),
    (["neck01", "neck02"], "neck", ("neck01.head", "head.head"), ("neck", "head")),
    (["neck03"], "neck1", None, None),
    (["head"], "head", None, None),
    (["clavicle.{S}", "shoulder01.{S}"], "{s}collar", None, None),
    (["upperarm01.{S}", "upperarm02.{S}"], "{s}shoulder", ("upperarm01.{S}.head", "upperarm02.{S}.tail"), ("{s}shoulder", "{s}elbow")),
    (["lowerarm01.{S}", "lowerarm02.{S}"], "{s}elbow", ("lowerarm01.{S}.head", "lowerarm02.{S}.tail"), ("{s}elbow", "{s}hand")),
    (["wrist.{S}"], "{s}hand", None, None),
    (["pelvis.{S}"], "hip", None, None),
    (["upperleg01.{S}", "upperleg02.{S}"], "{s}hip", ("upperleg01.{S}.head", "upperleg02.{S}.tail"), ("{s}hip", "{s}knee")),
    (["lowerleg01.{S}", "lowerleg02.{S}"], "{s}knee", ("lowerleg01.{S}.head", "lowerleg02.{S}.tail"), ("{s}knee", "{s}foot")),
    (["foot.{S}"], "{s}foot", ("foot.{S}.head", "toe3-1.{S}.head"), ("{s}foot", "toe3-1.{s}")),
], [("L", "l", "Left"), ("R", "r", "Right")])

CMU_MAP = _sided([
    (["root", "spine05"], "Hips", ("spine05.head", "neck01.head"), ("Hips", "Neck")),
    (["spine04", "spine03"], "LowerBack", None, None),
    (["spine02"], "Spine", None, None),
    (["spine01"], "Spine1", None, None),
    (["neck01", "neck02"], "Neck", ("neck01.head", "head.head"), ("Neck", "Head")),
    (["neck03"], "Neck1", None, None),
    (["head"], "Head", None, None),
    (["clavicle.{S}", "shoulder01.{S}"], "{Side}Shoulder", None, None),
    (["upperarm01.{S}", "upperarm02.{S}"], "{Side}Arm", ("upperarm01.{S}.head", "upperarm02.{S}.tail"), ("{Side}Arm", "{Side}ForeArm")),
    (["lowerarm01.{S}", "lowerarm02.{S}"], "{Side}ForeArm", ("lowerarm01.{S}.head", "lowerarm02.{S}.tail"), ("{Side}ForeArm", "{Side}Hand")),
    (["wrist.{S}"], "{Side}Hand", None, None),
    (["pelvis.{S}"], "{S}HipJoint", None, None),
    (["upperleg01.{S}", "upperleg02.{S}"], "{Side}UpLeg", ("upperleg01.{S}.head", "upperleg02.{S}.tail"), ("{Side}UpLeg", "{Side}Leg")),
    (["lowerleg01.{S}", "lowerleg02.{S}"], "{Side}Leg", ("lowerleg01.{S}.head", "lowerleg02.{S}.tail"), ("{Side}Leg", "{Side}Foot")),
    (["foot.{S}"], "{Side}Foot", ("foot.{S}.head", "toe3-1.{S}.head"), ("{Side}Foot", "{Side}ToeBase")),
], [("L", "l", "Left"), ("R", "r", "Right")])

# the cgspeed "3dsMax-friendly" naming of the same 31-joint CMU skeleton (bvh11 131_*)
CMU_MAX_MAP = _sided([
    (["root", "spine05"], "Hips", ("spine05.head", "neck01.head"), ("Hips", "lowerneck")),
    (["spine04", "spine03"], "lowerback", None, None),
    (["spine02"], "Chest", None, None),
    (["spine01"], "Chest2", None, None),
    (["neck01", "neck02"], "lowerneck", ("neck01.head", "head.head"), ("lowerneck", "Head")),
    (["neck03"], "Neck", None, None),
    (["head"], "Head", None, None),
    (["clavicle.{S}", "shoulder01.{S}"], "{Side}Collar", None, None),
    (["upperarm01.{S}", "upperarm02.{S}"], "{Side}Shoulder", ("upperarm01.{S}.head", "upperarm02.{S}.tail"), ("{Side}Shoulder", "{Side}Elbow")),
    (["lowerarm01.{S}", "lowerarm02.{S}"], "{Side}Elbow", ("lowerarm01.{S}.head", "lowerarm02.{S}.tail"), ("{Side}Elbow", "{Side}Wrist")),
    (["wrist.{S}"], "{Side}Wrist", None, None),
    (["pelvis.{S}"], "{S}HipJoint", None, None),
    (["upperleg01.{S}", "upperleg02.{S}"], "{Side}Hip", ("upperleg01.{S}.head", "upperleg02.{S}.tail"), ("{Side}Hip", "{Side}Knee")),
    (["lowerleg01.{S}", "lowerleg02.{S}"], "{Side}Knee", ("lowerleg01.{S}.head", "lowerleg02.{S}.tail"), ("{Side}Knee", "{Side}Ankle")),
    (["foot.{S}"], "{Side}Ankle", ("foot.{S}.head", "toe3-1.{S}.head"), ("{Side}Ankle", "{Side}Toe")),
], [("L", "l", "Left"), ("R", "r", "Right")])

SKELETON_MAPS = {"daz": (DAZ_MAP, ("hip", "abdomen", "rcollar", "lhip")),
                 "cmu": (CMU_MAP, ("Hips", "LowerBack", "LeftUpLeg", "RightArm")),
                 "cmu_max": (CMU_MAX_MAP, ("Hips", "lowerback", "LeftHip", "LeftCollar"))}


# ----------------------------------------------------------------------------- MakeHuman

class MakeHuman:
    def __init__(self, folder, height, girth, torso_girth):
        self.folder = folder
        obj = os.path.join(folder, "base.obj")
        V, faces, group = [], [], None
        with open(obj) as f:
            for line in f:
                if line.startswith("v "):
                    V.append([float(x) for x in line.split()[1:4]])
                elif line.startswith("g "):
                    group = line.split(None, 1)[1].strip()
                elif line.startswith("f ") and group == "body":
                    faces.append([int(x.split("/")[0]) - 1 for x in line.split()[1:]])
        V = np.array(V)
        with open(os.path.join(folder, "default.mhskel")) as f:
            sk = json.load(f)
        with open(os.path.join(folder, "default_weights.mhw")) as f:
            wt = json.load(f)["weights"]
        self.bone_names = list(sk["bones"].keys())
        bones = sk["bones"]
        # topological order
        order, seen = [], set()

        def visit(b):
            if b in seen:
                return
            p = bones[b]["parent"]
            if p:
                visit(p)
            seen.add(b)
            order.append(b)
        for b in self.bone_names:
            visit(b)
        self.order = order
        self.parent = {b: bones[b]["parent"] for b in self.bone_names}
        jpos = {k: V[np.array(v)].mean(0) for k, v in sk["joints"].items()}
        self.head_raw = {b: jpos[bones[b]["head"]] for b in self.bone_names}
        self.tail_raw = {b: jpos[bones[b]["tail"]] for b in self.bone_names}
        tris = []
        for fc in faces:
            for k in range(1, len(fc) - 1):
                tris.append([fc[0], fc[k], fc[k + 1]])
        tris = np.array(tris)
        used = np.unique(tris)
        remap = -np.ones(len(V), np.int64)
        remap[used] = np.arange(len(used))
        self.tris = remap[tris]
        Vb = V[used]
        # weights (only bones that have any on the body)
        wbones = []
        rows, cols, vals = [], [], []
        for b, lst in wt.items():
            arr = np.array(lst, float)
            if len(arr) == 0:
                continue
            vi = remap[arr[:, 0].astype(int)]
            ok = vi >= 0
            if not ok.any():
                continue
            wbones.append(b)
            rows.append(vi[ok])
            cols.append(np.full(ok.sum(), len(wbones) - 1))
            vals.append(arr[ok, 1])
        rows, cols, vals = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
        Wd = np.zeros((len(Vb), len(wbones)))
        np.add.at(Wd, (rows, cols), vals)
        s = Wd.sum(1, keepdims=True)
        if (s[:, 0] <= 0).any():
            raise SystemExit(f"{(s[:, 0] <= 0).sum()} body vertices have no skin weight")
        self.W = Wd / s
        self.wbones = wbones
        # girth: scale cross-sections about each weighted bone's axis
        self.girth, self.torso_girth = girth, torso_girth
        if girth != 1.0 or torso_girth != 1.0:
            Vg = np.zeros_like(Vb)
            for k, b in enumerate(wbones):
                g = self.bone_girth(b)
                h, t = self.head_raw[b], self.tail_raw[b]
                ax = t - h
                L = np.linalg.norm(ax)
                d = Vb - h
                if L < 1e-9:
                    q = h + g * d
                else:
                    ax = ax / L
                    along = d @ ax
                    q = h + along[:, None] * ax + g * (d - along[:, None] * ax)
                Vg += self.W[:, k:k + 1] * q
            Vb = Vg
        # scale to height, axes to world (x, -z, y): MakeHuman faces +z -> world -y
        raw_height = Vb[:, 1].max() - Vb[:, 1].min()
        self.raw_height = raw_height
        self.scale = height / raw_height
        A = GLTF_TO_WORLD_AXES * self.scale
        self.to_world = A
        self.rest = Vb @ A.T
        self.head = {b: A @ self.head_raw[b] for b in self.bone_names}
        self.tail = {b: A @ self.tail_raw[b] for b in self.bone_names}

    def bone_girth(self, b):
        g, tg = self.girth, self.torso_girth
        if b in ("root",) or b.startswith(("spine", "pelvis", "breast", "clavicle")):
            return tg
        if b.startswith(("upperarm", "upperleg", "shoulder01", "lowerleg", "lowerarm")):
            return g
        if b.startswith("neck"):
            return 1 + 0.5 * (g - 1)
        return 1.0

    def joint_pos(self, name):
        b, end = name.rsplit(".", 1)
        return self.head[b] if end == "head" else self.tail[b]

    def skin(self, R, heads):
        """LBS: R bone -> 3x3 world rotation, heads bone -> posed head position."""
        P = np.zeros_like(self.rest)
        for k, b in enumerate(self.wbones):
            w = self.W[:, k]
            nz = w > 0
            t = heads[b] - R[b] @ self.head[b]
            P[nz] += w[nz, None] * (self.rest[nz] @ R[b].T + t)
        return P


class MakeHumanCharacter:
    def __init__(self, args):
        folder = args.makehuman_dir
        self.mh = MakeHuman(folder, args.height, args.girth, args.torso_girth if args.torso_girth else args.girth)
        self.bvh_path = args.bvh
        if not args.bvh:
            raise SystemExit("--character makehuman needs --bvh")
        self.b = parse_bvh(args.bvh)
        self.bvh_fps = args.bvh_fps if args.bvh_fps else 1.0 / self.b["frame_time"]
        names = self.b["names"]
        self.kind = None
        for kind, (mp, need) in SKELETON_MAPS.items():
            if all(n in names for n in need):
                self.kind, self.map = kind, mp
                break
        if self.kind is None:
            raise SystemExit(f"{args.bvh}: unknown skeleton (first joints {names[:8]})")
        self.jidx = {n: i for i, n in enumerate(names)}
        for bones, drv, mseg, bseg in self.map:
            for x in [drv] + (list(bseg) if bseg else []):
                if x not in self.jidx:
                    raise SystemExit(f"{args.bvh}: joint {x} missing for the {self.kind} map")
        self.name = "makehuman"
        self._rest_alignment()

    def _rest_alignment(self):
        mh, b = self.mh, self.b
        restP = bvh_rest(b)
        # BVH -> world axes (Y up -> Z up, BVH +z -> world -y), then turn the rest pose
        # to face -y as MakeHuman does.
        C = GLTF_TO_WORLD_AXES
        P = restP @ C.T
        j = self.jidx
        lj = {"daz": ("lhip", "rhip"), "cmu": ("LeftUpLeg", "RightUpLeg"), "cmu_max": ("LeftHip", "RightHip")}[self.kind]
        left = P[j[lj[0]]] - P[j[lj[1]]]
        left[2] = 0
        fwd = np.cross(left, [0, 0, 1.0])   # forward = left x up
        ang = math.degrees(math.atan2(fwd[1], fwd[0]))
        self.H0 = rot_z(-90.0 - ang) @ C          # BVH -> world, rest facing -y
        P = restP @ self.H0.T
        self.bvh_rest_world = P
        # BVH leg length (thigh + shin) and MakeHuman's
        bl = 0.0
        for bones, drv, mseg, bseg in self.map:
            if bones[0].startswith(("upperleg01.L", "lowerleg01.L")):
                bl += np.linalg.norm(P[j[bseg[1]]] - P[j[bseg[0]]])
        ml = np.linalg.norm(mh.head["lowerleg01.L"] - mh.head["upperleg01.L"]) + \
            np.linalg.norm(mh.head["foot.L"] - mh.head["lowerleg01.L"])
        self.k = ml / bl
        # per bone: driver and rest alignment A (hierarchical minimal rotations)
        self.driver, self.A = {}, {}
        chain_of = {}
        for ci, (bones, drv, mseg, bseg) in enumerate(self.map):
            for bn in bones:
                chain_of[bn] = ci
        chainA = {}
        for bn in mh.order:
            p = mh.parent[bn]
            Ap = self.A.get(p, np.eye(3)) if p else np.eye(3)
            if bn in chain_of:
                ci = chain_of[bn]
                bones, drv, mseg, bseg = self.map[ci]
                self.driver[bn] = drv
                if ci not in chainA:
                    if mseg is None:
                        chainA[ci] = Ap
                    else:
                        m = mh.joint_pos(mseg[1]) - mh.joint_pos(mseg[0])
                        d = P[j[bseg[1]]] - P[j[bseg[0]]]
                        chainA[ci] = min_rotation(Ap @ m, d) @ Ap
                self.A[bn] = chainA[ci]
            else:
                self.driver[bn] = self.driver.get(p) if p else None
                self.A[bn] = Ap
        self.unmapped_root = [bn for bn in mh.order if self.driver[bn] is None]

    def times_to_frames(self, times):
        return np.asarray(times) * self.bvh_fps

    def prepare(self, times, args):
        """Poses the whole sequence: returns list of (vertices, joints) in world metres,
        before the final centring (which the caller does)."""
        mh, j = self.mh, self.jidx
        frames = self.times_to_frames(times)
        if frames.max() > len(self.b["data"]) - 1:
            raise SystemExit(f"BVH has {len(self.b['data'])} frames at {self.bvh_fps} fps; asked up to frame {frames.max():.1f}")
        Gr, Gp = bvh_fk(self.b, frames)
        H = self.H0
        Q = np.einsum("ab,fjbc,dc->fjad", H, Gr, H)      # world rotations
        Pw = np.einsum("ab,fjb->fja", H, Gp)
        root = j[self.map[0][1]]
        hip = Pw[:, root] * self.k
        # heading: mean facing over the frames
        fwd = np.einsum("fab,b->fa", Q[:, root], [0, -1.0, 0])
        angs = np.arctan2(fwd[:, 1], fwd[:, 0])
        mean = math.degrees(math.atan2(np.sin(angs).mean(), np.cos(angs).mean()))
        Y = rot_z(-90.0 - mean + args.yaw)
        self.heading_correction_deg = -90.0 - mean
        self.travel = None
        if args.travel == "remove" and len(times) > 1:
            tt = np.asarray(times) - np.mean(times)
            for c in (0, 1):
                slope = np.polyfit(tt, hip[:, c], 1)[0]
                hip[:, c] -= slope * tt
            self.travel = "removed"
        out = []
        root_bone = "root"
        for f in range(len(times)):
            R = {}
            heads = {}
            for bn in mh.order:
                d = self.driver[bn]
                Rq = Q[f, j[d]] if d is not None else np.eye(3)
                R[bn] = Rq @ self.A[bn]
                p = mh.parent[bn]
                if not p:
                    heads[bn] = hip[f] + (mh.head[bn] - mh.head[root_bone]) if bn != root_bone else hip[f]
                else:
                    heads[bn] = heads[p] + R[p] @ (mh.head[bn] - mh.head[p])
            V = mh.skin(R, heads)
            J = np.stack([heads[bn] for bn in mh.bone_names])
            out.append((V @ Y.T, J @ Y.T))
        return out


# ----------------------------------------------------------------------------- noise

M32 = np.uint64(0xFFFFFFFF)


def hash_u01(ix, iy, iz, seed):
    h = (ix.astype(np.int64).view(np.uint64) * np.uint64(0x8DA6B343)
         ^ iy.astype(np.int64).view(np.uint64) * np.uint64(0xD8163841)
         ^ iz.astype(np.int64).view(np.uint64) * np.uint64(0xCB1AB31F)
         ^ np.uint64((seed * 0x165667B1 + 0x27D4EB2F) & 0xFFFFFFFF)) & M32
    h ^= h >> np.uint64(15)
    h = (h * np.uint64(0x2C1B3C6D)) & M32
    h ^= h >> np.uint64(12)
    h = (h * np.uint64(0x297A2D39)) & M32
    h ^= h >> np.uint64(15)
    return h.astype(np.float64) / 4294967296.0


def value_noise3(p, cell, seed):
    q = p / cell
    i = np.floor(q)
    f = q - i
    u = f * f * (3 - 2 * f)
    i = i.astype(np.int64)
    out = np.zeros(len(p))
    for dx in (0, 1):
        wx = u[:, 0] if dx else 1 - u[:, 0]
        for dy in (0, 1):
            wy = u[:, 1] if dy else 1 - u[:, 1]
            for dz in (0, 1):
                wz = u[:, 2] if dz else 1 - u[:, 2]
                out += wx * wy * wz * hash_u01(i[:, 0] + dx, i[:, 1] + dy, i[:, 2] + dz, seed)
    return out


def skin_pattern(p_rest, seed):
    """Multiplicative high-frequency pattern (about 0.4 .. 1.6) glued to the rest pose."""
    n = np.zeros(len(p_rest))
    for k, (cell, w) in enumerate(NOISE_OCTAVES):
        n += w * value_noise3(p_rest, cell, seed * 7 + k + 1)
    return np.clip(1.0 + 2.3 * (n - 0.5), 0.4, 1.6)


# ----------------------------------------------------------------------------- room

def room_background(Rot, C, K, W, H, seed):
    """Colour (H, W, 3) in 0..1 (shaded, no noise) and z-depth (H, W) of floor + wall."""
    us, vs = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    xn = (us - K[0, 2]) / K[0, 0]
    yn = (vs - K[1, 2]) / K[1, 1]
    dc = np.stack([xn, yn, np.ones_like(xn)], -1).reshape(-1, 3)
    d = dc @ Rot            # world direction scaled so that its camera z is 1
    t_floor = np.where(d[:, 2] < -1e-9, -C[2] / np.where(d[:, 2] < -1e-9, d[:, 2], -1), np.inf)
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    bq = 2 * (C[0] * d[:, 0] + C[1] * d[:, 1])
    cq = C[0] ** 2 + C[1] ** 2 - WALL_RADIUS ** 2
    disc = np.maximum(bq * bq - 4 * a * cq, 0)
    t_wall = (-bq + np.sqrt(disc)) / (2 * np.maximum(a, 1e-12))
    t_wall = np.where(a > 1e-12, t_wall, np.inf)
    floor = t_floor < t_wall
    t = np.where(floor, t_floor, t_wall)
    X = C + d * t[:, None]
    col = np.zeros((len(t), 3))
    # floor: 0.5 m tiles, each its own grey-brown, times fine 2-D noise
    fi = np.nonzero(floor)[0]
    if len(fi):
        P = X[fi]
        tx = np.floor(P[:, 0] / FLOOR_TILE).astype(np.int64)
        ty = np.floor(P[:, 1] / FLOOR_TILE).astype(np.int64)
        z0 = np.zeros_like(tx)
        base = 0.42 + 0.30 * hash_u01(tx, ty, z0, seed + 101)
        tint = 0.06 * (hash_u01(tx, ty, z0 + 7, seed + 102) - 0.5)
        P3 = np.stack([P[:, 0], P[:, 1], np.zeros(len(P))], 1)
        n = (0.45 * value_noise3(P3, 0.12, seed + 103) + 0.35 * value_noise3(P3, 0.05, seed + 104)
             + 0.20 * value_noise3(P3, 0.025, seed + 105))
        m = np.clip(1 + 1.8 * (n - 0.5), 0.45, 1.55)
        # thin darker joints between tiles
        fx = P[:, 0] / FLOOR_TILE - np.floor(P[:, 0] / FLOOR_TILE)
        fy = P[:, 1] / FLOOR_TILE - np.floor(P[:, 1] / FLOOR_TILE)
        edge = np.minimum(np.minimum(fx, 1 - fx), np.minimum(fy, 1 - fy)) * FLOOR_TILE < 0.006
        g = base * m * np.where(edge, 0.6, 1.0)
        col[fi] = np.stack([g * (1.0 + tint), g * 0.97, g * (0.90 - tint)], 1)
        shade = AMBIENT + DIFFUSE * max(0.0, LIGHT[2])
        col[fi] *= shade
    wi = np.nonzero(~floor)[0]
    if len(wi):
        P = X[wi]
        Pw = P  # 3-D noise on the wall surface itself: no seam around the cylinder
        n = (0.40 * value_noise3(Pw, 0.30, seed + 201) + 0.35 * value_noise3(Pw, 0.10, seed + 202)
             + 0.25 * value_noise3(Pw, 0.045, seed + 203))
        m = np.clip(1 + 2.0 * (n - 0.5), 0.4, 1.6)
        band = 0.9 + 0.1 * np.cos(P[:, 2] * 2.5)
        g = 0.62 * m * band
        col[wi] = np.stack([g * 0.86, g * 0.92, g * 0.80], 1)
        nrm = -np.stack([P[:, 0], P[:, 1], np.zeros(len(P))], 1) / WALL_RADIUS
        shade = AMBIENT + DIFFUSE * np.maximum(0.0, nrm @ LIGHT)
        col[wi] *= shade[:, None]
    return np.clip(col, 0, 1).reshape(H, W, 3), t.reshape(H, W)


# ----------------------------------------------------------------------------- raster

@njit(cache=True)
def rasterize(px, py, pz, tris, zbuf, tid, b0, b1):
    H, W = zbuf.shape
    for t in range(tris.shape[0]):
        i0, i1, i2 = tris[t, 0], tris[t, 1], tris[t, 2]
        z0, z1, z2 = pz[i0], pz[i1], pz[i2]
        if z0 < 0.02 or z1 < 0.02 or z2 < 0.02:
            continue
        x0, y0, x1, y1, x2, y2 = px[i0], py[i0], px[i1], py[i1], px[i2], py[i2]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if area == 0.0:
            continue
        xmin = max(int(math.ceil(min(x0, min(x1, x2)))), 0)
        xmax = min(int(math.floor(max(x0, max(x1, x2)))), W - 1)
        ymin = max(int(math.ceil(min(y0, min(y1, y2)))), 0)
        ymax = min(int(math.floor(max(y0, max(y1, y2)))), H - 1)
        if xmin > xmax or ymin > ymax:
            continue
        inv = 1.0 / area
        for y in range(ymin, ymax + 1):
            fy = float(y)
            for x in range(xmin, xmax + 1):
                fx = float(x)
                w0 = ((x2 - x1) * (fy - y1) - (y2 - y1) * (fx - x1)) * inv
                w1 = ((x0 - x2) * (fy - y2) - (y0 - y2) * (fx - x2)) * inv
                w2 = 1.0 - w0 - w1
                if w0 < 0.0 or w1 < 0.0 or w2 < 0.0:
                    continue
                iz = w0 / z0 + w1 / z1 + w2 / z2
                z = 1.0 / iz
                if z < zbuf[y, x]:
                    zbuf[y, x] = z
                    tid[y, x] = t
                    b0[y, x] = w0 / z0 * z
                    b1[y, x] = w1 / z1 * z
    return 0


def vertex_normals(V, tris):
    fn = np.cross(V[tris[:, 1]] - V[tris[:, 0]], V[tris[:, 2]] - V[tris[:, 0]])
    n = np.zeros_like(V)
    for k in range(3):
        np.add.at(n, tris[:, k], fn)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.maximum(ln, 1e-20)


def sample_texture(tex, uv):
    h, w, _ = tex.shape
    x = (uv[:, 0] % 1.0) * w - 0.5
    y = (uv[:, 1] % 1.0) * h - 0.5
    x0 = np.floor(x).astype(int)
    y0 = np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0m, x1m = x0 % w, (x0 + 1) % w
    y0m, y1m = y0 % h, (y0 + 1) % h
    return ((1 - fx) * (1 - fy) * tex[y0m, x0m] + fx * (1 - fy) * tex[y0m, x1m]
            + (1 - fx) * fy * tex[y1m, x0m] + fx * fy * tex[y1m, x1m])


class Camera:
    def __init__(self, name, C, Rot, f, W, H):
        self.name, self.C, self.Rot = name, np.asarray(C, float), np.asarray(Rot, float)
        self.f = f
        self.K = np.array([[f, 0, (W - 1) / 2.0], [0, f, (H - 1) / 2.0], [0, 0, 1.0]])
        self.T = -self.Rot @ self.C
        self.W, self.H = W, H

    def project(self, X):
        Xc = X @ self.Rot.T + self.T
        return self.K[0, 0] * Xc[:, 0] / Xc[:, 2] + self.K[0, 2], self.K[1, 1] * Xc[:, 1] / Xc[:, 2] + self.K[1, 2], Xc[:, 2]


def render_view(cam, bg_col, bg_depth, V, tris, rest, uv, tri_mat, materials, pattern_seed, normals):
    px, py, pz = cam.project(V)
    H, W = bg_depth.shape
    zbuf = bg_depth.copy()
    tid = np.full((H, W), -1, np.int64)
    b0 = np.zeros((H, W))
    b1 = np.zeros((H, W))
    rasterize(px, py, pz, tris, zbuf, tid, b0, b1)
    mask = tid >= 0
    img = bg_col.copy()
    if mask.any():
        t = tid[mask]
        w0, w1 = b0[mask], b1[mask]
        w2 = 1 - w0 - w1
        T = tris[t]
        bw = np.stack([w0, w1, w2], 1)

        def interp(A):
            return (bw[:, 0:1] * A[T[:, 0]] + bw[:, 1:2] * A[T[:, 1]] + bw[:, 2:3] * A[T[:, 2]])
        pr = interp(rest)
        n = interp(normals)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)
        X = interp(V)
        view = X - cam.C
        flip = np.einsum("ij,ij->i", n, view) > 0
        n[flip] *= -1
        shade = AMBIENT + DIFFUSE * np.maximum(0.0, n @ LIGHT)
        base = np.zeros((len(t), 3))
        mi = tri_mat[t]
        for k, (factor, tex) in enumerate(materials):
            sel = mi == k
            if not sel.any():
                continue
            if tex is not None:
                base[sel] = sample_texture(tex, interp_sel(uv, T[sel], bw[sel])) * factor
            else:
                base[sel] = factor
        col = base * skin_pattern(pr, pattern_seed)[:, None] * shade[:, None]
        img[mask] = np.clip(col, 0, 1)
    return img, mask


def interp_sel(A, T, bw):
    return bw[:, 0:1] * A[T[:, 0]] + bw[:, 1:2] * A[T[:, 1]] + bw[:, 2:3] * A[T[:, 2]]


# ----------------------------------------------------------------------------- writers

def fmt_num(x):
    x = float(x)
    if x == 0:
        return "0."
    if x == int(x) and abs(x) < 1e15:
        return f"{int(x)}."
    s = f"{x:.17g}"
    if "e" in s:
        mant, ex = s.split("e")
        if "." not in mant:
            mant += "."
        s = f"{mant}e{ex}"
    elif "." not in s:
        s += "."
    return s


def yml_matrix(key, M):
    M = np.atleast_2d(np.asarray(M, float))
    rows, cols = M.shape
    items = [fmt_num(v) for v in M.reshape(-1)]
    lines = []
    line = "   data: [ "
    for k, it in enumerate(items):
        piece = it + (", " if k < len(items) - 1 else "")
        if len(line) + len(piece.rstrip()) > 73 and line.strip() not in ("data: [",):
            lines.append(line.rstrip())
            line = "       "
        line += piece
    lines.append(line.rstrip() + " ]")
    return f"{key}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n" + "\n".join(lines) + "\n"


def write_calibration(folder, cams):
    os.makedirs(folder, exist_ok=True)
    names = "names:\n" + "".join(f'   - "{c.name}"\n' for c in cams)
    intri = "%YAML:1.0\n---\n" + names
    extri = "%YAML:1.0\n---\n" + names
    for c in cams:
        intri += yml_matrix(f"K_{c.name}", c.K) + yml_matrix(f"dist_{c.name}", np.zeros((1, 5)))
        extri += (yml_matrix(f"R_{c.name}", rodrigues(c.Rot).reshape(3, 1))
                  + yml_matrix(f"Rot_{c.name}", c.Rot) + yml_matrix(f"T_{c.name}", c.T.reshape(3, 1)))
    with open(os.path.join(folder, "intri.yml"), "w") as f:
        f.write(intri)
    with open(os.path.join(folder, "extri.yml"), "w") as f:
        f.write(extri)


def write_ply(path, V, F):
    V = np.asarray(V, "<f4")
    F = np.asarray(F, "<i4")
    head = ("ply\nformat binary_little_endian 1.0\ncomment ground truth posed skin, world frame, metres\n"
            f"element vertex {len(V)}\nproperty float x\nproperty float y\nproperty float z\n"
            f"element face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n")
    rec = np.zeros(len(F), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    rec["n"] = 3
    rec["i"] = F
    with open(path, "wb") as f:
        f.write(head.encode("ascii"))
        f.write(V.tobytes())
        f.write(rec.tobytes())


def read_ply(path):
    with open(path, "rb") as f:
        data = f.read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    head = data[:end].decode("ascii")
    nv = int(head.split("element vertex ")[1].split()[0])
    nf = int(head.split("element face ")[1].split()[0])
    V = np.frombuffer(data, "<f4", nv * 3, end).reshape(nv, 3).astype(float)
    rec = np.frombuffer(data, dtype=[("n", "u1"), ("i", "<i4", (3,))], count=nf, offset=end + 12 * nv)
    return V, rec["i"].astype(np.int64)


# ----------------------------------------------------------------------------- rigs

RIG_FOCAL = {"trinocular": 404.8, "tri_plus2": 401.4, "ring5": "auto"}


def make_rig(rig, holdouts, mid):
    """[(name, centre, Rot, held_out)]"""
    out = []
    par = looking_along_y()
    if rig == "trinocular":
        b = 0.35
        out += [("01", np.array([-b / 2, -2.75, mid + b / 2]), par, False),
                ("02", np.array([b / 2, -2.75, mid + b / 2]), par, False),
                ("03", np.array([-b / 2, -2.75, mid - b / 2]), par, False)]
    elif rig == "tri_plus2":
        out += [("01", np.array([-0.2, -2.6, 1.1]), par, False),
                ("02", np.array([0.2, -2.6, 1.1]), par, False),
                ("03", np.array([-0.2, -2.6, 0.7]), par, False)]
    elif rig == "ring5":
        for k in range(5):
            a = math.radians(-90.0 + 72.0 * k)
            C = np.array([3.0 * math.cos(a), 3.0 * math.sin(a), mid + 0.4])
            out.append((f"{k + 1:02d}", C, look_at(C, [0, 0, mid]), k in (1, 3)))
    else:
        raise SystemExit(f"unknown rig {rig}")
    side_back = [np.array([2.5, -1.6, 1.3]), np.array([-2.1, 2.0, 1.6])]
    if rig == "tri_plus2" and holdouts in ("default", "side_back"):
        holdouts = "side_back"
    elif holdouts == "default":
        return out                      # the rig's own hold-outs (ring5: 02 04; trinocular: none)
    out = [c for c in out if not c[3]]
    if holdouts == "side_back":
        n = len(out)
        for k, C in enumerate(side_back):
            out.append((f"{n + k + 1:02d}", C, look_at(C, [0, 0, mid]), True))
    return out


def choose_focal(args, rig_cams, frames_V, W, H):
    """Returns (focal, note)."""
    xs, ys = [], []
    heights = []
    allv = np.concatenate([V for V in frames_V])
    for name, C, Rot, held in rig_cams:
        Xc = (allv - C) @ Rot.T
        if (Xc[:, 2] <= 0.05).any():
            raise SystemExit(f"camera {name}: the body comes behind the camera")
        xn, yn = Xc[:, 0] / Xc[:, 2], Xc[:, 1] / Xc[:, 2]
        xs.append(np.abs(xn).max())
        ys.append(np.abs(yn).max())
        hh = 0.0
        for V in frames_V:
            Xf = (V - C) @ Rot.T
            y = Xf[:, 1] / Xf[:, 2]
            hh = max(hh, y.max() - y.min())
        heights.append(hh)
    m = args.margin
    f_fit = min(min(((W - 1) / 2.0 - m) / x for x in xs), min(((H - 1) / 2.0 - m) / y for y in ys))
    req = args.focal if args.focal is not None else RIG_FOCAL[args.rig]
    if req == "auto":
        f = args.fill * H / max(heights)
        note = f"auto: tallest view {args.fill:.2f} of the image height"
        if f > f_fit:
            f = f_fit
            note += f"; lowered to {f:.1f} px so that the body keeps a {m} px border in every view"
        return math.floor(f * 10) / 10.0, note
    f = float(req)
    if f > f_fit and not args.allow_clip:
        note = f"rig focal {f} px lowered to {math.floor(f_fit * 10) / 10.0} px so that the body keeps a {m} px border in every view"
        return math.floor(f_fit * 10) / 10.0, note
    return f, "rig focal" if args.focal is None else "--focal"


# ----------------------------------------------------------------------------- main

def build_gltf(args, times):
    ch = GltfCharacter(args.character, args.clip, args.loop)
    rest_v, rest_j = ch.pose_gltf(None)
    names = ch.joint_names
    note = ""
    quad = [k for k, n in enumerate(names) if "upperarm" in n.lower()]
    if args.withers is not None or ("b_Spine02_03" in names and quad):
        # quadruped: withers = highest rest vertex within 5 % of the body length (front to
        # back) of the front-leg (upper arm) joints, above the lowest rest point
        target = args.withers if args.withers is not None else 0.60
        zf = rest_j[quad, 2].mean()
        length = rest_v[:, 2].max() - rest_v[:, 2].min()
        near = np.abs(rest_v[:, 2] - zf) <= 0.05 * length
        withers = rest_v[near, 1].max() - rest_v[:, 1].min()
        scale = target / withers
        note = (f"withers {withers:.5g} glTF units -> {target} m (highest rest vertex within 5 % of the body "
                f"length of the front-leg joints, above the lowest rest point)")
    else:
        h = rest_v[:, 1].max() - rest_v[:, 1].min()
        scale = args.height / h
        note = f"rest-pose height {h:.5g} glTF units -> {args.height} m"
    A = rot_z(args.yaw) @ GLTF_TO_WORLD_AXES * scale
    seq = []
    for t in times:
        V, J = ch.pose_gltf(t)
        seq.append((V @ A.T, J @ A.T))
    rest_world = rest_v @ (GLTF_TO_WORLD_AXES * scale).T
    # render mesh: the unwelded glTF vertices (own UVs), positions from the welded ones
    info_char = {
        "path": describe_path(args.character), "file": os.path.basename(args.character),
        "sha256": sha256(args.character), "licence": LICENCES.get(ch.name, "see the model's SOURCE.md"),
        "excluded_nodes": ch.excluded,
    }
    info_anim = {"index": ch.clip_index, "name": ch.clip_name, "clip_start": ch.clip_start,
                 "clip_end": ch.clip_end, "looped": bool(args.loop)}
    return dict(seq=seq, rest=rest_world, gt_tris=ch.gt_tris, render_index=ch.weld,
                render_tris=ch.raw_tris, uv=ch.raw_uv, tri_mat=ch.tri_mat, materials=ch.materials,
                joint_names=names, joint_parents=ch.joint_parents, scale=scale, scale_source=note,
                A=A, char=info_char, anim=info_anim, name=ch.name)


def build_makehuman(args, times):
    mc = MakeHumanCharacter(args)
    mh = mc.mh
    seq = mc.prepare(times, args)
    colour = np.array([float(x) for x in args.skin_colour.split(",")])
    folder = args.makehuman_dir
    info_char = {
        "kind": "makehuman",
        "mesh": describe_path(os.path.join(folder, "base.obj")),
        "skeleton": describe_path(os.path.join(folder, "default.mhskel")),
        "weights": describe_path(os.path.join(folder, "default_weights.mhw")),
        "sha256": {n: sha256(os.path.join(folder, n)) for n in ("base.obj", "default.mhskel", "default_weights.mhw")},
        "groups": "body only (helper-* and joint-* groups dropped)",
        "licence": LICENCES["makehuman"],
        "base_colour": colour.tolist(),
        "body_shape": {"height_m": args.height, "girth": args.girth,
                       "torso_girth": args.torso_girth if args.torso_girth else args.girth,
                       "raw_height_dm": mh.raw_height,
                       "girth_note": "cross-sections scaled about each weighted bone's axis before skinning (limbs: girth; root, spine, pelvis, breast, clavicle: torso_girth; neck: half; head, hands, feet: 1)"},
    }
    info_anim = {
        "bvh": describe_path(args.bvh), "sha256": sha256(args.bvh), "licence": LICENCES["cmu"],
        "skeleton": mc.kind, "bvh_frames": int(len(mc.b["data"])),
        "bvh_header_frame_time": mc.b["frame_time"], "bvh_fps_used": mc.bvh_fps,
        "bvh_frames_sampled": [float(x) for x in mc.times_to_frames(times)],
        "leg_length_ratio": mc.k, "heading_correction_deg": mc.heading_correction_deg,
        "root_travel": mc.travel or "kept",
        "retarget": "per chain: BVH driver joint world rotation relative to its rest, times the hierarchical minimal rest alignment of the MakeHuman chain direction onto the BVH rest segment; unmapped bones rigid with their parent",
        "map": [{"makehuman": bones, "bvh_driver": drv, "makehuman_segment": list(ms) if ms else None,
                 "bvh_segment": list(bs) if bs else None} for bones, drv, ms, bs in mc.map],
    }
    parents = [mh.bone_names.index(mh.parent[b]) if mh.parent[b] else -1 for b in mh.bone_names]
    A = rot_z(0) @ mh.to_world
    return dict(seq=seq, rest=mh.rest, gt_tris=mh.tris, render_index=np.arange(len(mh.rest)),
                render_tris=mh.tris, uv=np.zeros((len(mh.rest), 2)), tri_mat=np.zeros(len(mh.tris), np.int64),
                materials=[(colour, None)], joint_names=mh.bone_names, joint_parents=parents,
                scale=mh.scale, scale_source=f"rest mesh height {mh.raw_height:.4g} dm-units -> {args.height} m",
                A=A, char=info_char, anim=info_anim, name="makehuman")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--character")
    ap.add_argument("--clip", default="0")
    ap.add_argument("--bvh")
    ap.add_argument("--bvh-fps", type=float)
    ap.add_argument("--start", type=float)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--loop", action="store_true")
    ap.add_argument("--rig", default="tri_plus2", choices=["trinocular", "tri_plus2", "ring5"])
    ap.add_argument("--holdouts", default="default", choices=["default", "none", "side_back"])
    ap.add_argument("--focal")
    ap.add_argument("--fill", type=float, default=0.76)
    ap.add_argument("--margin", type=float, default=3.0)
    ap.add_argument("--allow-clip", action="store_true")
    ap.add_argument("--yaw", type=float, default=0.0)
    ap.add_argument("--travel", default="remove", choices=["remove", "keep"])
    ap.add_argument("--ground", default="auto", choices=["auto", "frame", "sequence"])
    ap.add_argument("--height", type=float, default=1.75)
    ap.add_argument("--withers", type=float)
    ap.add_argument("--girth", type=float, default=1.0)
    ap.add_argument("--torso-girth", type=float)
    ap.add_argument("--skin-colour", default="0.86,0.66,0.53")
    ap.add_argument("--makehuman-dir")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height-px", type=int, default=400)
    ap.add_argument("--out")
    ap.add_argument("--verify")
    args = ap.parse_args(argv)
    if args.verify:
        return verify(args.verify)
    if not args.character or not args.out:
        ap.error("--character and --out are needed (or --verify DIR)")
    if args.focal is not None and args.focal != "auto":
        args.focal = float(args.focal)
    t_start = time.time()
    W, H = args.width, args.height_px
    out = args.out
    if os.path.exists(out) and os.listdir(out):
        raise SystemExit(f"{out} exists and is not empty")
    is_mh = args.character.lower() == "makehuman"
    if is_mh:
        if not args.makehuman_dir:
            args.makehuman_dir = os.path.join(ROOT, "..", "shared", "data", "body_mesh", "makehuman_base_cc0")
        if not os.path.isdir(args.makehuman_dir):
            raise SystemExit(f"{args.makehuman_dir}: no MakeHuman folder here (use --makehuman-dir)")
        start = args.start if args.start is not None else 0.0
    else:
        start = None
    if is_mh:
        times = [start + i / args.fps for i in range(args.frames)]
        ch = build_makehuman(args, times)
    else:
        probe = GltfCharacter(args.character, args.clip, args.loop)
        start = args.start if args.start is not None else probe.clip_start
        times = [start + i / args.fps for i in range(args.frames)]
        ch = build_gltf(args, times)
    seq = ch["seq"]
    ground = args.ground if args.ground != "auto" else ("frame" if is_mh else "sequence")
    lift = []
    if ground == "frame":
        # each frame's lowest point on the floor (a foot is on the ground in walks and
        # bends; this also cancels the slow floor drift of the motion capture)
        for k, (v, j) in enumerate(seq):
            dz = -v[:, 2].min()
            lift.append(dz)
            seq[k] = (v + [0, 0, dz], j + [0, 0, dz])
    allV = np.concatenate([v for v, _ in seq])
    lo, hi = allV.min(0), allV.max(0)
    offset = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    seq = [(v + offset, j + offset) for v, j in seq]
    lowest = [float(v[:, 2].min()) for v, _ in seq]
    bbox = [(lo + offset).tolist(), (hi + offset).tolist()]
    mid = float((hi[2] - lo[2]) / 2)
    rig_cams = make_rig(args.rig, args.holdouts, mid)
    focal, focal_note = choose_focal(args, rig_cams, [v for v, _ in seq], W, H)
    cams = [Camera(n, C, R, focal, W, H) for n, C, R, held in rig_cams]
    held = {n for n, C, R, h in rig_cams if h}
    capture_cams = [c for c in cams if c.name not in held]
    holdout_cams = [c for c in cams if c.name in held]
    frame_names = [f"{i:06d}" for i in range(len(times))]
    os.makedirs(out, exist_ok=True)
    write_calibration(out, capture_cams)
    if holdout_cams:
        write_calibration(os.path.join(out, "gt", "holdout"), holdout_cams)
    os.makedirs(os.path.join(out, "gt", "meshes"), exist_ok=True)
    # GT meshes and joints
    jframes = []
    for i, (V, J) in enumerate(seq):
        write_ply(os.path.join(out, "gt", "meshes", f"{frame_names[i]}.ply"), V, ch["gt_tris"])
        jframes.append({"frame": i, "name": frame_names[i], "time": times[i],
                        "joints": {n: [round(float(x), 6) for x in J[k]] for k, n in enumerate(ch["joint_names"])}})
    with open(os.path.join(out, "gt", "joints.json"), "w") as f:
        json.dump({"units": "m", "frame": "world", "up": "z", "joint_names": ch["joint_names"],
                   "joint_parents": ch["joint_parents"], "frames": jframes}, f)
    # render
    t_r = time.time()
    rest = ch["rest"][:, :]
    ridx = ch["render_index"]
    rest_r = rest[ridx]
    tris_r = np.ascontiguousarray(ch["render_tris"], np.int64)
    rng = np.random.default_rng(args.seed)
    mask_px = {c.name: [] for c in cams}
    touches = set()
    for c in cams:
        base = os.path.join(out, "gt", "holdout") if c.name in held else out
        os.makedirs(os.path.join(base, "images", c.name), exist_ok=True)
        os.makedirs(os.path.join(base, "masks", c.name), exist_ok=True)
    bgs = {c.name: room_background(c.Rot, c.C, c.K, W, H, args.seed) for c in cams}
    for i, (V, J) in enumerate(seq):
        nrm = vertex_normals(V, ch["gt_tris"])
        Vr, Nr = V[ridx], nrm[ridx]
        for c in cams:
            bg_col, bg_depth = bgs[c.name]
            img, mask = render_view(c, bg_col, bg_depth, Vr, tris_r, rest_r, ch["uv"], ch["tri_mat"],
                                    ch["materials"], args.seed, Nr)
            noisy = img * 255.0 + rng.normal(0.0, IMAGE_NOISE_SIGMA, img.shape)
            im8 = np.clip(np.round(noisy), 0, 255).astype(np.uint8)
            base = os.path.join(out, "gt", "holdout") if c.name in held else out
            Image.fromarray(im8).save(os.path.join(base, "images", c.name, f"{frame_names[i]}.jpg"), quality=JPEG_QUALITY)
            Image.fromarray((mask * 255).astype(np.uint8)).save(os.path.join(base, "masks", c.name, f"{frame_names[i]}.png"))
            mask_px[c.name].append(int(mask.sum()))
            if mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any():
                touches.add(c.name)
    t_done = time.time()
    info = {
        "character": ch["char"],
        "animation": ch["anim"],
        "frames": len(times), "frame_names": frame_names, "times": times, "fps": args.fps,
        "scale": ch["scale"], "scale_source": ch["scale_source"],
        "yaw_deg": args.yaw,
    }
    M = np.eye(4)
    M[:3, :3] = ch["A"]
    M[:3, 3] = offset
    if is_mh:
        info["makehuman_rest_to_world_note"] = "rest mesh (MakeHuman units) -> world: s*(x,-z,y); posed frames then turned by the heading correction and --yaw and shifted by placement_offset"
        info["makehuman_to_world_rest"] = M.tolist()
    else:
        info["gltf_to_world"] = M.tolist()
    info["placement_offset"] = offset.tolist()
    info["ground"] = {"mode": ground, "lowest_point_per_frame_m": [round(x, 5) for x in lowest],
                      "per_frame_lift_m": [round(float(x), 5) for x in lift] if lift else None,
                      "note": ("each frame lifted so that its lowest point touches z = 0, then the sequence centred"
                               if ground == "frame" else "the lowest point over the sequence touches z = 0")}
    info.update({
        "world": {"units": "m", "up": "z", "description": "+z up, floor z=0, subject centred at the origin, facing -y"},
        "room": {"floor": 0.0, "wall_radius": WALL_RADIUS, "floor_tile_m": FLOOR_TILE,
                 "description": "floor plane z=0 (noise texture in 0.5 m tiles); far wall = vertical cylinder of this radius about the z axis through the origin (own noise texture); static"},
        "image_size": [W, H], "image_format": "jpg",
        "rig": args.rig, "holdouts_option": args.holdouts,
        "focal_px": focal, "focal_note": focal_note,
        "principal_point": [(W - 1) / 2.0, (H - 1) / 2.0],
        "cameras": [c.name for c in capture_cams], "holdout_cameras": [c.name for c in holdout_cams],
        "camera_centres": {c.name: [round(float(x), 6) for x in c.C] for c in cams},
        "look_at": [0.0, 0.0, round(mid, 6)], "subject_mid_height": round(mid, 6),
        "subject_bbox_world": bbox,
        "mask_touches_border": sorted(touches),
        "mask_pixels_mean": {n: float(np.mean(v)) for n, v in mask_px.items()},
        "render": {"seed": args.seed, "noise_cell_m": NOISE_CELL,
                   "noise_octaves": [{"lattice_m": c_, "weight": w_} for c_, w_ in NOISE_OCTAVES],
                   "noise_space": "rest-pose surface position, world metres",
                   "image_noise_sigma": IMAGE_NOISE_SIGMA, "jpeg_quality": JPEG_QUALITY,
                   "light_dir_world": LIGHT.tolist(), "ambient": AMBIENT, "diffuse": DIFFUSE,
                   "shading": "Lambertian, two-sided, smooth vertex normals, no shadows, no anti-aliasing",
                   "seconds": round(time.time() - t_start, 2), "seconds_rendering": round(t_done - t_r, 2),
                   "workers": 1},
        "gt_mesh": {"vertices": int(len(seq[0][0])), "faces": int(len(ch["gt_tris"])),
                    "note": ("glTF vertices welded where rest position and skinning coincide (UV seams)"
                             if not is_mh else "MakeHuman body group, quads split into triangles")},
        "options": sanitized_options(args),
        "tool": "bench/render_capture.py, an independent Python renderer (not part of softcap)",
    })
    with open(os.path.join(out, "gt", "info.json"), "w") as f:
        json.dump(info, f, indent=1)
    print(f"{out}: {len(times)} frames, cameras {info['cameras']} held out {info['holdout_cameras']}, "
          f"focal {focal} px ({focal_note}), {info['render']['seconds']} s", flush=True)
    return 0


def sanitized_options(args):
    d = {}
    for k, v in vars(args).items():
        if k in ("verify",):
            continue
        if isinstance(v, str) and (os.sep in v) and k in ("character", "bvh", "makehuman_dir", "out"):
            v = describe_path(v) if k != "out" else os.path.basename(os.path.normpath(v))
        d[k] = v
    return d


# ----------------------------------------------------------------------------- verify

def verify(folder):
    """Read-back checks: calibration with cv2.FileStorage, Rodrigues(R) = Rot, images and
    masks present, GT joints inside the masks, GT vertices within reach of the masks."""
    import cv2
    res = {}
    info = json.load(open(os.path.join(folder, "gt", "info.json")))
    joints = json.load(open(os.path.join(folder, "gt", "joints.json")))
    sets = [(folder, info["cameras"])]
    if info["holdout_cameras"]:
        sets.append((os.path.join(folder, "gt", "holdout"), info["holdout_cameras"]))
    cams = {}
    for base, names in sets:
        with open(os.path.join(base, "intri.yml")) as f:
            first = f.readline().strip()
        assert first == "%YAML:1.0", first
        fi = cv2.FileStorage(os.path.join(base, "intri.yml"), cv2.FILE_STORAGE_READ)
        fe = cv2.FileStorage(os.path.join(base, "extri.yml"), cv2.FILE_STORAGE_READ)
        nn = fi.getNode("names")
        got = [nn.at(k).string() for k in range(nn.size())]
        assert got == names, (got, names)
        for n in names:
            K = fi.getNode(f"K_{n}").mat()
            dist = fi.getNode(f"dist_{n}").mat()
            R = fe.getNode(f"R_{n}").mat()
            Rot = fe.getNode(f"Rot_{n}").mat()
            T = fe.getNode(f"T_{n}").mat()
            assert dist.shape == (1, 5) and not dist.any()
            Rr, _ = cv2.Rodrigues(R)
            err = np.abs(Rr - Rot).max()
            assert err < 1e-9, err
            assert np.abs(Rot @ Rot.T - np.eye(3)).max() < 1e-9
            C = -Rot.T @ T[:, 0]
            assert np.abs(C - np.array(info["camera_centres"][n])).max() < 1e-5
            cams[n] = (base, K, R, T, Rot)
    res["calibration"] = "reads back with cv2.FileStorage; Rodrigues(R) = Rot; centres match info.json"
    eval_names = [n for n in ("spine05", "neck01", "head", "upperarm01.L", "lowerarm01.L", "wrist.L", "upperleg01.L",
                              "lowerleg01.L", "foot.L", "upperarm01.R", "lowerarm01.R", "wrist.R", "upperleg01.R",
                              "lowerleg01.R", "foot.R") if n in joints["joint_names"]]
    inside_all = [0, 0]
    inside_eval = [0, 0]
    per_joint_miss = {}
    all_miss = {}
    worst_vertex = 0.0
    dist_all = []
    for fr in joints["frames"]:
        name = fr["name"]
        V, F = read_ply(os.path.join(folder, "gt", "meshes", f"{name}.ply"))
        J = np.array([fr["joints"][n] for n in joints["joint_names"]])
        for n, (base, K, R, T, Rot) in cams.items():
            img = cv2.imread(os.path.join(base, "images", n, f"{name}.jpg"))
            assert img is not None and img.shape == (info["image_size"][1], info["image_size"][0], 3)
            m = cv2.imread(os.path.join(base, "masks", n, f"{name}.png"), cv2.IMREAD_UNCHANGED)
            assert m is not None and m.dtype == np.uint8 and m.ndim == 2
            assert set(np.unique(m).tolist()) <= {0, 255}
            pj, _ = cv2.projectPoints(J, R, T, K, None)
            pj = pj[:, 0]
            ui = np.round(pj[:, 0]).astype(int)
            vi = np.round(pj[:, 1]).astype(int)
            ok = (ui >= 0) & (ui < m.shape[1]) & (vi >= 0) & (vi < m.shape[0])
            hit = np.zeros(len(J), bool)
            hit[ok] = m[vi[ok], ui[ok]] > 0
            # joints above the floor only (a joint below z=0 cannot be seen)
            above = J[:, 2] > 0.0
            inside_all[0] += int((hit & above).sum())
            inside_all[1] += int(above.sum())
            for k in np.nonzero(above & ~hit)[0]:
                jn = joints["joint_names"][k]
                all_miss[jn] = all_miss.get(jn, 0) + 1
            for k, jn in enumerate(joints["joint_names"]):
                if jn in eval_names and above[k]:
                    inside_eval[1] += 1
                    inside_eval[0] += int(hit[k])
                    if not hit[k]:
                        per_joint_miss[jn] = per_joint_miss.get(jn, 0) + 1
            # vertices: distance to the nearest mask pixel (pixels), visible or not
            pv, _ = cv2.projectPoints(V[V[:, 2] > 0.0], R, T, K, None)
            pv = pv[:, 0]
            dt = cv2.distanceTransform((m == 0).astype(np.uint8), cv2.DIST_L2, 5)
            ui = np.clip(np.round(pv[:, 0]).astype(int), 0, m.shape[1] - 1)
            vi = np.clip(np.round(pv[:, 1]).astype(int), 0, m.shape[0] - 1)
            out_img = (pv[:, 0] < -0.5) | (pv[:, 0] > m.shape[1] - 0.5) | (pv[:, 1] < -0.5) | (pv[:, 1] > m.shape[0] - 0.5)
            d = dt[vi, ui]
            d[out_img] = 0.0  # outside the image: not judged
            dist_all.append(d)
            worst_vertex = max(worst_vertex, float(d.max()))
    dist_all = np.concatenate(dist_all)
    res["joints_in_mask_all"] = f"{inside_all[0]}/{inside_all[1]} ({100.0 * inside_all[0] / max(inside_all[1], 1):.1f} %)"
    if eval_names:
        res["joints_in_mask_evaluator_15"] = f"{inside_eval[0]}/{inside_eval[1]} ({100.0 * inside_eval[0] / max(inside_eval[1], 1):.2f} %)"
        res["evaluator_joint_misses"] = per_joint_miss
    res["joint_misses_by_name"] = dict(sorted(all_miss.items(), key=lambda kv: -kv[1]))
    res["vertex_to_mask_px"] = {"max": round(worst_vertex, 2), "p99.9": round(float(np.quantile(dist_all, 0.999)), 2),
                                "over_2px_percent": round(100.0 * float((dist_all > 2.0).mean()), 4)}
    res["holdout_cameras"] = info["holdout_cameras"]
    res["frames"] = len(joints["frames"])
    res["mask_touches_border"] = info["mask_touches_border"]
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
