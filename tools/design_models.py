#!/usr/bin/env python3
"""Designs the shipped body models (models/human.toml, models/quadruped.toml).

The models are data; this script is how they were made, so that a change of proportions
is a change of the tables below followed by a re-run:

    python3 tools/design_models.py            # rewrites models/*.toml
    python3 tools/design_models.py --shape-space depth --out DIR   # another shape space

`--shape-space` chooses the shape coefficients of each group (docs/method.md §1, the
shape map): `basic` (length and width, as files without `[shape.<group>]` tables),
`depth` (length, width and depth), `profile` (also a proximal and a distal cross-section
scale on the trunk and limbs: the shipped choice; the measurements that chose it are in
BENCHMARKS.md, "The shape space"). Without `--out` the shipped files are rewritten.

Each limb or trunk segment is described by *stations* along its bone: the wanted
half-width across (x) and half-depth (z) of the skin there. One metaball is placed per
station and column, then the semi-axes are calibrated by fixed-point iteration until
the level set F = 0.5 of the segment's summed field passes through the wanted extents
(the summed field makes a chain of metaballs fatter than any one of them, so radii cannot
be written down directly). Pure Python, no dependencies; units metres and degrees.

World frame of the rest pose: y up, z forward (the subject faces +z), x to the subject's
left. Segment frames carry the bone along local y.
"""

import argparse
import math
import os

L = 0.5
CUTOFF = 6.9

# ---------------------------------------------------------------- small linear algebra


def rx(a):
    c, s = math.cos(a), math.sin(a)
    return [[1, 0, 0], [0, c, -s], [0, s, c]]


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return [[c, 0, s], [0, 1, 0], [-s, 0, c]]


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return [[c, -s, 0], [s, c, 0], [0, 0, 1]]


def mul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def tr(a):
    return [[a[j][i] for j in range(3)] for i in range(3)]


def apply(a, v):
    return [sum(a[i][k] * v[k] for k in range(3)) for i in range(3)]


def euler_xyz_deg(r):
    """Angles (x, y, z) in degrees with R = Rz(z) Ry(y) Rx(x)."""
    y = math.asin(max(-1.0, min(1.0, -r[2][0])))
    x = math.atan2(r[2][1], r[2][2])
    z = math.atan2(r[1][0], r[0][0])
    return [round(math.degrees(v), 6) + 0.0 for v in (x, y, z)]


def from_euler_deg(e):
    x, y, z = (math.radians(v) for v in e)
    return mul(rz(z), mul(ry(y), rx(x)))


I3 = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]

# ---------------------------------------------------------------- field of one segment


def field(prims, p):
    f = 0.0
    for c, r, rot in prims:
        d = [p[i] - c[i] for i in range(3)]
        u = apply(tr(rot), d)
        q = sum((u[i] / r[i]) ** 2 for i in range(3))
        if q < CUTOFF:
            f += math.exp(-2.0 * q)
    return f


def extent(prims, origin, direction):
    """Distance from origin along direction to the level set (outermost crossing)."""
    step, t = 0.002, 0.0
    if field(prims, origin) < L:
        return 0.0
    while field(prims, [origin[i] + (t + step) * direction[i] for i in range(3)]) >= L:
        t += step
        if t > 2.0:
            return t
    lo, hi = t, t + step
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if field(prims, [origin[i] + mid * direction[i] for i in range(3)]) >= L:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


# ---------------------------------------------------------------- segment builders


def interp(profile, t):
    """profile: list of (t, value...) rows with t in [0, 1]; linear interpolation."""
    for a, b in zip(profile, profile[1:]):
        if a[0] <= t <= b[0]:
            w = 0.0 if b[0] == a[0] else (t - a[0]) / (b[0] - a[0])
            return [a[k] + w * (b[k] - a[k]) for k in range(1, len(a))]
    return list(profile[-1][1:])


def tube(y0, y1, n, profile, columns=1, overlap=0.7, calibrate_rounds=12):
    """Metaballs along local y from y0 to y1.

    profile rows: (t, half_width_x, half_depth_z, centre_x, centre_z), t = 0 at y0.
    columns: 1, or 3 for trunk segments (left, middle, right metaballs per station).
    Returns [(centre, radii, rotation)] calibrated so that the skin at each station
    reaches the wanted half-width and half-depth.
    """
    # Thin tubes need stations closer than their width, or the chain breaks into beads.
    thinnest = min(min(row[1], row[2]) for row in profile)
    n = max(n, int(math.ceil(abs(y1 - y0) / (0.9 * thinnest))) + 1)
    spacing = abs(y1 - y0) / (n - 1)
    b = spacing / overlap
    stations = []
    for k in range(n):
        t = k / (n - 1)
        y = y0 + (y1 - y0) * t
        wx, wz, cx, cz = interp(profile, t)
        stations.append((y, wx, wz, cx, cz))
    # start: single-chain estimate rho = a * sqrt(ln(2S)/2)
    s_sum = 1 + 2 * sum(math.exp(-2 * (k * overlap) ** 2) for k in range(1, 4))
    k0 = math.sqrt(math.log(2 * s_sum) / 2)
    fx = [1.0 / k0] * n
    fz = [1.0 / k0] * n

    def build():
        prims = []
        for k, (y, wx, wz, cx, cz) in enumerate(stations):
            if columns == 1:
                prims.append(([cx, y, cz], [wx * fx[k], min(b, 1.6 * max(wx, wz)), wz * fz[k]], I3))
            else:
                side = 0.45 * wx
                for off, scale in ((-side, 0.62), (0.0, 0.62), (side, 0.62)):
                    prims.append(([cx + off, y, cz], [wx * scale * fx[k], min(b, 1.6 * wz), wz * fz[k]], I3))
        return prims

    for _ in range(calibrate_rounds):
        prims = build()
        worst = 0.0
        for k, (y, wx, wz, cx, cz) in enumerate(stations):
            o = [cx, y, cz]
            ex = 0.5 * (extent(prims, o, [1, 0, 0]) + extent(prims, o, [-1, 0, 0]))
            ez = 0.5 * (extent(prims, o, [0, 0, 1]) + extent(prims, o, [0, 0, -1]))
            if ex > 0:
                fx[k] *= (wx / ex) ** 0.8
            if ez > 0:
                fz[k] *= (wz / ez) ** 0.8
            worst = max(worst, abs(ex - wx) / wx, abs(ez - wz) / wz)
        if worst < 0.01:
            break
    return build()


def blob(centre, radii, rot_deg=(0, 0, 0)):
    """One metaball given by its wanted isolated surface half-extents."""
    k = math.sqrt(math.log(2.0) / 2.0)
    return (list(centre), [r / k for r in radii], from_euler_deg(rot_deg))


# ---------------------------------------------------------------- model assembly


class Body:
    def __init__(self, name, description):
        self.name = name
        self.description = description
        self.joints = []  # dicts
        self.world = {}  # name -> (position, orientation)
        self.presets = {}
        self.poses = {}  # name -> {angle name: degrees}
        self.shape = {}  # group -> {coefficient: (lower, upper, prior sd)}
        self.measures = []  # (name, segment, at, segments the plane cuts)

    def joint(self, name, parent, position, orientation, dofs, limits, shape, prims):
        """position / orientation: the joint frame in the world at rest."""
        if parent is None:
            offset = list(position)
            rest = orientation
        else:
            pp, pr = self.world[parent]
            offset = apply(tr(pr), [position[i] - pp[i] for i in range(3)])
            rest = mul(tr(pr), orientation)
        self.world[name] = (list(position), orientation)
        self.joints.append(
            dict(name=name, parent=parent, offset=offset, rotation=euler_xyz_deg(rest),
                 dofs=dofs, limits=limits, shape=shape, prims=prims)
        )

    def mirror_of(self, left, right_name, parent, limits_mirror=True):
        """Adds the right-side copy of a left-side joint (mirror x -> -x)."""
        j = next(j for j in self.joints if j["name"] == left)
        lp, lr = self.world[left]
        m = [[-1, 0, 0], [0, 1, 0], [0, 0, 1]]
        position = [-lp[0], lp[1], lp[2]]
        orientation = mul(m, mul(lr, m))
        limits = []
        for axis, (lo, hi) in zip(j["dofs"], j["limits"]):
            limits.append((-hi, -lo) if axis in "yz" and limits_mirror else (lo, hi))
        prims = []
        for c, r, rot in j["prims"]:
            prims.append(([-c[0], c[1], c[2]], r, mul(m, mul(rot, m))))
        self.joint(right_name, parent, position, orientation, j["dofs"], limits, j["shape"], prims)

    def write(self, path):
        out = [f'# {self.name}: generated by tools/design_models.py; edit the tables there.',
               f'name = "{self.name}"', f'description = "{self.description}"', '']
        n_prims = sum(len(j["prims"]) for j in self.joints)
        out.insert(1, f'# {len(self.joints)} joints, {n_prims} metaballs. Units: metres, degrees.')
        for j in self.joints:
            out.append('[[joint]]')
            out.append(f'name = "{j["name"]}"')
            if j["parent"]:
                out.append(f'parent = "{j["parent"]}"')
            out.append('offset = [%s]' % ', '.join(f'{v:.5f}' for v in j["offset"]))
            if any(abs(v) > 1e-9 for v in j["rotation"]):
                out.append('rotation = [%s]' % ', '.join(f'{v:.4f}' for v in j["rotation"]))
            out.append(f'dofs = "{j["dofs"]}"')
            if j["limits"] and j["limits"][0] is not None:
                out.append('limits = [%s]' % ', '.join(f'[{lo:g}, {hi:g}]' for lo, hi in j["limits"]))
            out.append(f'shape = "{j["shape"]}"')
            out.append('primitives = [')
            for c, r, rot in j["prims"]:
                e = euler_xyz_deg(rot)
                line = '  { centre = [%s], radii = [%s]' % (
                    ', '.join(f'{v:.5f}' for v in c), ', '.join(f'{v:.5f}' for v in r))
                if any(abs(v) > 1e-9 for v in e):
                    line += ', rotation = [%s]' % ', '.join(f'{v:.3f}' for v in e)
                out.append(line + ' },')
            out.append(']')
            out.append('')
        out.append('[presets]')
        for name, params in self.presets.items():
            out.append(f'{name} = [')
            for i in range(0, len(params), 6):
                out.append('  ' + ', '.join(f'"{p}"' for p in params[i:i + 6]) + ',')
            out.append(']')
        for name, angles in self.poses.items():
            out.append('')
            out.append(f'[poses.{name}]')
            for param, value in angles.items():
                out.append(f'"{param}" = {value:g}')
        if self.shape:
            out.insert(out.index('[presets]'), '')
        for group, coefficients in self.shape.items():
            block = [f'[shape.{group}]']
            for name, (lo, hi, sd) in coefficients.items():
                block.append(f'{name} = {{ bounds = [{lo:g}, {hi:g}], prior = {sd:g} }}')
            block.append('')
            i = out.index('[presets]')
            out[i:i] = block
        for name, segment, at, cut in self.measures:
            out.append('')
            out.append('[[measure]]')
            out.append(f'name = "{name}"')
            out.append(f'segment = "{segment}"')
            out.append(f'at = {at:g}')
            out.append('with = [%s]' % ', '.join(f'"{s}"' for s in cut))
        with open(path, 'w') as f:
            f.write('\n'.join(out) + '\n')
        print(f'{path}: {len(self.joints)} joints, {n_prims} metaballs')


def deg(d):
    return math.radians(d)


# ---------------------------------------------------------------- the human


def human():
    b = Body("human", "Adult human, 1.75 m, rest pose standing with arms slightly abducted; "
             "torso in pelvis/abdomen/chest, arms and legs split upper/lower, head, hands, feet.")
    hip_y = 0.95
    # Trunk: profile rows (t, half-width, half-depth, centre x, centre z)
    b.joint("pelvis", None, [0, hip_y, 0], I3, "yxz", [None] * 3, "pelvis",
            tube(-0.12, 0.10, 6, [(0, 0.165, 0.105, 0, -0.005), (0.45, 0.175, 0.11, 0, -0.01),
                                  (1, 0.15, 0.10, 0, 0.0)], columns=3))
    b.joint("abdomen", "pelvis", [0, hip_y + 0.10, 0], I3, "xzy", [(-25, 50), (-30, 30), (-35, 35)], "abdomen",
            tube(0.0, 0.18, 5, [(0, 0.15, 0.10, 0, 0.0), (1, 0.15, 0.105, 0, 0.0)], columns=3))
    chest_y = hip_y + 0.28
    b.joint("chest", "abdomen", [0, chest_y, 0], I3, "xzy", [(-20, 35), (-20, 20), (-30, 30)], "chest",
            tube(0.0, 0.24, 7, [(0, 0.155, 0.105, 0, 0.0), (0.55, 0.175, 0.115, 0, 0.005),
                                (0.85, 0.17, 0.105, 0, -0.005), (1, 0.12, 0.075, 0, -0.01)], columns=3))
    neck_y = chest_y + 0.245
    b.joint("neck", "chest", [0, neck_y, -0.005], I3, "xzy", [(-40, 50), (-35, 35), (-60, 60)], "neck",
            tube(-0.01, 0.09, 4, [(0, 0.06, 0.06, 0, 0.0), (1, 0.052, 0.055, 0, 0.005)]))
    head_y = neck_y + 0.085
    b.joint("head", "neck", [0, head_y, 0.0], I3, "xz", [(-35, 35), (-25, 25)], "head",
            [blob([0, 0.095, 0.005], [0.075, 0.095, 0.095]),
             blob([0, 0.13, 0.0], [0.072, 0.06, 0.085]),
             blob([0, 0.05, 0.035], [0.06, 0.05, 0.065]),
             blob([0, 0.015, 0.06], [0.045, 0.03, 0.04]),
             blob([0, 0.07, 0.09], [0.012, 0.02, 0.02]),
             blob([0.07, 0.085, 0.0], [0.012, 0.025, 0.015]),
             blob([-0.07, 0.085, 0.0], [0.012, 0.025, 0.015])])

    # Left arm; the right one is its mirror image.
    sh_y = chest_y + 0.205
    b.joint("l_clavicle", "chest", [0.02, sh_y, -0.01], rz(deg(90)), "yz", [(-25, 25), (-15, 30)], "clavicle",
            tube(-0.02, -0.15, 3, [(0, 0.05, 0.05, 0, 0), (1, 0.055, 0.055, 0.01, 0)]))
    abd = deg(12)
    arm = rz(abd)
    sh = [0.19, sh_y - 0.01, -0.015]
    # upper arm: profile in its own frame (bone along -y)
    b.joint("l_upper_arm", "l_clavicle", sh, arm, "zxy", [(-30, 170), (-170, 60), (-90, 90)], "upper_arm",
            tube(0.0, -0.28, 9, [(0, 0.058, 0.06, 0, 0), (0.25, 0.052, 0.056, 0, 0), (0.6, 0.045, 0.048, 0, 0),
                                 (1, 0.04, 0.042, 0, 0)]))
    el = [sh[0] + 0.295 * math.sin(abd), sh[1] - 0.295 * math.cos(abd), sh[2]]
    b.joint("l_forearm", "l_upper_arm", el, arm, "xy", [(-150, 0), (-80, 80)], "forearm",
            tube(0.0, -0.25, 9, [(0, 0.042, 0.042, 0, 0), (0.25, 0.041, 0.038, 0, 0), (1, 0.028, 0.022, 0, 0)]))
    wr = [el[0] + 0.255 * math.sin(abd), el[1] - 0.255 * math.cos(abd), el[2]]
    b.joint("l_hand", "l_forearm", wr, arm, "xz", [(-70, 80), (-20, 30)], "hand",
            tube(-0.01, -0.17, 6, [(0, 0.018, 0.038, 0, 0), (0.45, 0.016, 0.045, 0, 0.005),
                                   (1, 0.011, 0.032, 0, 0.005)]))
    b.mirror_of("l_clavicle", "r_clavicle", "chest")
    b.mirror_of("l_upper_arm", "r_upper_arm", "r_clavicle")
    b.mirror_of("l_forearm", "r_forearm", "r_upper_arm")
    b.mirror_of("l_hand", "r_hand", "r_forearm")

    # Left leg.
    hp = [0.09, hip_y - 0.075, 0.0]
    b.joint("l_thigh", "pelvis", hp, I3, "xzy", [(-120, 30), (-25, 50), (-40, 40)], "thigh",
            tube(-0.03, -0.40, 10, [(0, 0.085, 0.09, -0.005, 0.005), (0.3, 0.08, 0.08, 0, 0.005),
                                    (1, 0.055, 0.055, 0, 0)]))
    kn = [hp[0], hp[1] - 0.42, 0.0]
    b.joint("l_shin", "l_thigh", kn, I3, "x", [(-5, 150)], "shin",
            tube(0.0, -0.36, 10, [(0, 0.052, 0.055, 0, 0), (0.3, 0.05, 0.055, 0, -0.01),
                                  (1, 0.033, 0.035, 0, -0.005)]))
    an = [kn[0], kn[1] - 0.375, 0.0]
    b.joint("l_foot", "l_shin", an, rx(deg(-90)), "xy", [(-45, 30), (-25, 25)], "foot",
            tube(0.04, -0.17, 6, [(0, 0.033, 0.04, 0, -0.035), (0.45, 0.045, 0.033, 0.005, -0.045),
                                  (1, 0.04, 0.018, 0.01, -0.062)]))
    b.mirror_of("l_thigh", "r_thigh", "pelvis")
    b.mirror_of("l_shin", "r_shin", "r_thigh")
    b.mirror_of("l_foot", "r_foot", "r_shin")

    upper = ["pelvis.tx", "pelvis.ty", "pelvis.tz", "pelvis.y", "pelvis.x", "pelvis.z",
             "chest.x", "chest.z", "chest.y", "neck.x", "neck.z", "neck.y", "head.x"]
    for side in "lr":
        upper += [f"{side}_clavicle.y", f"{side}_clavicle.z", f"{side}_upper_arm.z", f"{side}_upper_arm.x",
                  f"{side}_upper_arm.y", f"{side}_forearm.x", f"{side}_forearm.y"]
    b.presets["upper_body"] = upper
    # Start poses for automatic initialization (with the rest pose): a walking stride
    # either way, and arms held out from the body.
    stride = {"l_thigh.x": -25, "l_shin.x": 15, "r_thigh.x": 15, "r_shin.x": 30,
              "l_upper_arm.x": 20, "r_upper_arm.x": -25, "l_forearm.x": -15, "r_forearm.x": -25}
    b.poses["stride_left"] = stride
    b.poses["stride_right"] = {{"l": "r", "r": "l"}[k[0]] + k[1:]: v for k, v in stride.items()}
    b.poses["arms_out"] = {"l_upper_arm.z": 70, "r_upper_arm.z": -70, "l_forearm.x": -30,
                           "r_forearm.x": -30}
    b.shape = human_shape_space(SHAPE_SPACE)
    # Body measurement levels (softcap model measure): a plane across the segment's bone
    # at a fraction of it, cutting the skin of the listed segments; limbs on the left.
    b.measures = [
        ("neck", "neck", 0.5, ["neck"]),
        ("chest", "chest", 0.55, ["chest"]),
        ("waist", "abdomen", 0.4, ["abdomen"]),
        ("hips", "pelvis", 0.0, ["pelvis", "l_thigh", "r_thigh"]),
        ("mid-thigh", "l_thigh", 0.5, ["l_thigh"]),
        ("calf", "l_shin", 0.3, ["l_shin"]),
        ("upper arm", "l_upper_arm", 0.5, ["l_upper_arm"]),
        ("forearm", "l_forearm", 0.25, ["l_forearm"]),
    ]
    return b


# Bounds and prior standard deviations of the human's shape coefficients (unitless, 1 =
# the tables above). Sizes from 0.4 to 3 times the model's, for children, tall adults
# and cartoon characters; proportions held by the priors, which the fit applies around the body's
# measured size (the initialization's shape).
SIZE = {"length": (0.4, 3.0, 0.08), "width": (0.4, 3.0, 0.15), "depth": (0.4, 3.0, 0.15)}
PROFILE = {"proximal": (0.6, 1.6, 0.12), "distal": (0.6, 1.6, 0.12)}
HUMAN_GROUPS = ["pelvis", "abdomen", "chest", "neck", "head", "clavicle", "upper_arm", "forearm",
                "hand", "thigh", "shin", "foot"]
# Groups whose cross-section changes along the bone in people (the trunk's waist, the
# limbs' taper); the head, hands, feet and clavicles keep a fixed profile.
HUMAN_PROFILED = ["pelvis", "abdomen", "chest", "neck", "upper_arm", "forearm", "thigh", "shin"]
SHAPE_SPACE = "profile"


def human_shape_space(space):
    if space == "basic":
        return {}
    out = {}
    for g in HUMAN_GROUPS:
        c = dict(SIZE)
        if space == "profile" and g in HUMAN_PROFILED:
            c.update(PROFILE)
        out[g] = c
    return out


# ---------------------------------------------------------------- the quadruped


def quadruped():
    b = Body("quadruped", "Medium dog, 0.55 m at the withers, 0.85 m nose to rump; spine in pelvis/"
             "lumbar/thorax, neck, head, two-piece tail, four legs with upper, lower and paw segments.")
    fwd = rx(deg(90))     # local +y along world +z (forward), local z down
    back = rx(deg(-90))   # local +y along world -z
    body_y = 0.52
    b.joint("pelvis", None, [0, body_y, -0.22], fwd, "yxz", [None] * 3, "pelvis",
            tube(-0.06, 0.10, 4, [(0, 0.075, 0.085, 0, 0.0), (1, 0.085, 0.10, 0, 0.01)]))
    b.joint("lumbar", "pelvis", [0, body_y, -0.10], fwd, "xzy", [(-25, 25), (-25, 25), (-15, 15)], "lumbar",
            tube(0.0, 0.18, 4, [(0, 0.085, 0.10, 0, 0.01), (1, 0.095, 0.115, 0, 0.025)]))
    b.joint("thorax", "lumbar", [0, body_y, 0.08], fwd, "xzy", [(-20, 20), (-20, 20), (-15, 15)], "thorax",
            tube(0.0, 0.24, 5, [(0, 0.10, 0.125, 0, 0.03), (0.6, 0.105, 0.135, 0, 0.04),
                                (1, 0.085, 0.11, 0, 0.02)]))
    neck_dir = mul(fwd, rx(deg(-45)))  # neck rises forward at 45 degrees
    b.joint("neck", "thorax", [0, body_y + 0.03, 0.30], neck_dir, "xzy", [(-40, 40), (-40, 40), (-30, 30)],
            "neck", tube(0.0, 0.20, 5, [(0, 0.07, 0.08, 0, 0.0), (1, 0.05, 0.055, 0, 0.0)]))
    head_pos = [0, body_y + 0.03 + 0.20 * math.sin(deg(45)), 0.30 + 0.20 * math.cos(deg(45))]
    b.joint("head", "neck", head_pos, fwd, "xz", [(-40, 40), (-30, 30)], "head",
            [blob([0, 0.02, -0.01], [0.065, 0.07, 0.065]),
             blob([0, 0.10, 0.03], [0.035, 0.06, 0.035]),
             blob([0, 0.15, 0.035], [0.025, 0.03, 0.025]),
             blob([0.04, -0.01, -0.08], [0.02, 0.015, 0.04], (0, 0, 0)),
             blob([-0.04, -0.01, -0.08], [0.02, 0.015, 0.04], (0, 0, 0))])
    b.joint("tail", "pelvis", [0, body_y + 0.02, -0.29], mul(back, rx(deg(30))), "xz", [(-60, 60), (-60, 60)],
            "tail", tube(0.0, 0.18, 4, [(0, 0.028, 0.03, 0, 0), (1, 0.022, 0.022, 0, 0)]))
    t2 = [0, body_y + 0.02 + 0.16 * math.sin(deg(30)), -0.29 - 0.16 * math.cos(deg(30))]
    b.joint("tail_tip", "tail", t2, mul(back, rx(deg(20))), "xz", [(-60, 60), (-60, 60)], "tail_tip",
            tube(0.0, 0.16, 4, [(0, 0.022, 0.022, 0, 0), (1, 0.012, 0.012, 0, 0)]))

    def leg(prefix, parent, top, upper_len, lower_len, lims, groups, thick):
        b.joint(f"l_{prefix}_upper", parent, top, I3, "xzy", lims[0], groups[0],
                tube(0.0, -upper_len, 5, [(0, thick, thick * 1.3, 0, 0), (1, thick * 0.6, thick * 0.7, 0, 0)]))
        mid = [top[0], top[1] - upper_len, top[2]]
        b.joint(f"l_{prefix}_lower", f"l_{prefix}_upper", mid, I3, "x", lims[1], groups[1],
                tube(0.0, -lower_len, 5, [(0, thick * 0.55, thick * 0.6, 0, 0),
                                          (1, thick * 0.38, thick * 0.4, 0, 0)]))
        foot = [mid[0], mid[1] - lower_len, mid[2]]
        b.joint(f"l_{prefix}_paw", f"l_{prefix}_lower", foot, I3, "x", lims[2], groups[2],
                tube(0.0, -(foot[1] - 0.02), 3, [(0, thick * 0.38, thick * 0.4, 0, 0.005),
                                                 (1, thick * 0.42, thick * 0.55, 0, 0.02)]))
        b.mirror_of(f"l_{prefix}_upper", f"r_{prefix}_upper", parent)
        b.mirror_of(f"l_{prefix}_lower", f"r_{prefix}_lower", f"r_{prefix}_upper")
        b.mirror_of(f"l_{prefix}_paw", f"r_{prefix}_paw", f"r_{prefix}_lower")

    leg("hind", "pelvis", [0.065, body_y - 0.04, -0.22], 0.22, 0.19,
        [[(-60, 60), (-20, 30), (-20, 20)], [(-100, 10)], [(-60, 60)]], ["hind_upper", "hind_lower", "hind_paw"],
        0.05)
    leg("fore", "thorax", [0.07, body_y - 0.05, 0.24], 0.20, 0.18,
        [[(-60, 60), (-20, 30), (-20, 20)], [(-10, 100)], [(-60, 60)]], ["fore_upper", "fore_lower", "fore_paw"],
        0.045)
    return b


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--shape-space", choices=["basic", "depth", "profile"], default=SHAPE_SPACE)
    parser.add_argument("--out", help="folder for the model files (default: the repository's models/)")
    args = parser.parse_args()
    SHAPE_SPACE = args.shape_space
    here = args.out or os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "models")
    os.makedirs(here, exist_ok=True)
    human().write(os.path.join(here, "human.toml"))
    quadruped().write(os.path.join(here, "quadruped.toml"))
