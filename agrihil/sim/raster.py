"""Rasterise the simulated field for a camera: colour, depth and primitive ids in one OpenGL
pass (moderngl on a headless EGL context; Mesa's llvmpipe when the
machine has no GPU).

Why a rasteriser and not the ray caster the LiDAR uses: colour, depth and ids come out of one
pass, per-pixel shading runs compiled (llvmpipe JITs the shaders)
instead of as a chain of numpy temporaries, and the same code uses a GPU where there is one.
The static field is uploaded once (a vertex and an index buffer sorted into 2 m tiles, the
per-triangle material table as a texture) and each pass draws only the tiles in its view;
only the leader's pose and the camera's change per frame. What it costs per frame, next to
the ray caster it replaced, is measured by ``benchmarks/bench_sim.py``.

Passes per frame:

1. sun shadow map (sunny skies): depth from an orthographic view along the sun over the
   ground in front of the camera; the main pass filters it with four hardware-filtered taps
   spread over the penumbra (soft plant shadows);
2. the colour pass: every triangle with Lambert sun + sky ambient, world-anchored procedural texture per material (soil clods, mulch foil
   wrinkles with a specular sheen, leaf veins and per-plant hue, from a seeded noise tile),
   water mirroring the sky, exposure, white balance, gamma 2 and sensor noise (shot + read:
   Gaussian values of the noise tile at a per-frame offset the caller draws from its own
   generator — so the noise is seeded and the run deterministic); then the sky (elevation
   gradient and sun halo), only where no triangle was.

Outputs (rows top to bottom, as images are stored): ``rgb`` (H, W, 3) uint8, ``z`` (H, W)
float32 optical-axis depth (0 = sky), ``prim`` (H, W) uint32: 0 = sky, else 1 + the rasteriser's triangle index
(:meth:`Rasteriser.caller_index` maps it to the caller's triangle order across the parts).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agrihil.errors import UserError

MAT_TEX_W = 4096  # per-triangle table width (rows as needed)


@dataclass(frozen=True)
class Light:
    """The sky of one frame, in linear RGB."""

    sun_dir: tuple[float, float, float]  # unit vector towards the sun, world
    sun_rgb: tuple[float, float, float]  # direct irradiance colour × strength
    sky_rgb: tuple[float, float, float]  # ambient (sky dome) colour × strength
    zenith_rgb: tuple[float, float, float]  # sky colour overhead, as seen
    horizon_rgb: tuple[float, float, float]  # sky colour at the horizon
    shadows: bool  # render the sun's shadow map
    penumbra: float  # shadow softness: filter radius per metre of blocker distance


@dataclass
class Buffers:
    rgb: np.ndarray
    z: np.ndarray
    prim: np.ndarray


_VS_MESH = """
#version 330
uniform mat4 model;      // body -> world (identity for the field)
uniform mat3 R_ow;       // world -> optical rotation
uniform vec3 c_w;        // optical centre in the world
uniform vec4 K;          // 2fx/W, 2fy/H, 2(cx+.5)/W - 1, 2(cy+.5)/H - 1
uniform vec2 nf;         // near, far
in vec3 pos;
out vec3 wpos;
out float zopt;
void main() {
    vec4 w = model * vec4(pos, 1.0);
    wpos = w.xyz;
    vec3 q = R_ow * (w.xyz - c_w);
    zopt = q.z;
    float A = (nf.y + nf.x) / (nf.y - nf.x), B = -2.0 * nf.y * nf.x / (nf.y - nf.x);
    // image row v maps to GL row v, so a read-back comes out top row first
    gl_Position = vec4(K.x * q.x + K.z * q.z, K.y * q.y + K.w * q.z, A * q.z + B, q.z);
}
"""

_VS_DEPTH = """
#version 330
uniform mat4 model;
uniform mat4 view_proj;  // world -> clip of the sun's view
in vec3 pos;
void main() { gl_Position = view_proj * (model * vec4(pos, 1.0)); }
"""

_FS_DEPTH = """
#version 330
void main() {}
"""

_COMMON = """
uniform sampler2D noise_tex;  // 512² seeded noise: r, g uniform 0..1 (world texture), b, a Gaussian
uniform vec3 sky_zenith;
uniform vec3 sky_horizon;
uniform vec3 sun_dir;
uniform vec3 gain_rgb;        // exposure × white balance
uniform float read_sigma;
uniform float shot_k;
uniform ivec2 noise_shift;    // per-frame offset into the noise (drawn from the caller's RNG)
float tex1(vec2 p) { return texture(noise_tex, p).r; }
vec3 sky_colour(vec3 d) {
    float el = clamp(d.z, 0.0, 1.0);
    vec3 s = mix(sky_horizon, sky_zenith, sqrt(el));
    float cs = max(dot(d, sun_dir), 0.0);
    float c4 = cs * cs; c4 *= c4;
    return s + sky_horizon * (0.25 * c4 * c4);
}
vec3 sensor(vec3 lin) {
    vec3 e = lin * gain_rgb;
    ivec2 px = (ivec2(gl_FragCoord.xy) + noise_shift) & 511;
    vec4 nz = texelFetch(noise_tex, px, 0);
    vec4 nz2 = texelFetch(noise_tex, (px.yx * 3 + 17) & 511, 0);
    vec3 n = vec3(nz.b, nz.a, nz2.b) * 8.0 - 4.0;  // N(0, 1) stored in 0..1
    e = max(e + n * sqrt(read_sigma * read_sigma + shot_k * e), 0.0);
    return sqrt(min(e, 1.0));  // gamma 2: the display encoding, cheap
}
"""

_VS_SKY = """
#version 330
in vec2 xy;
void main() { gl_Position = vec4(xy, 1.0, 1.0); }  // at the far plane: only where no mesh is
"""

_FS_SKY = """
#version 330
""" + _COMMON + """
uniform mat3 R_wo;       // optical -> world
uniform vec4 Kinv;       // fx, fy, cx, cy
layout(location = 0) out vec4 colour;
layout(location = 1) out uint prim;
layout(location = 2) out float zout;
void main() {
    vec2 uv = gl_FragCoord.xy - 0.5;
    vec3 d = normalize(R_wo * vec3((uv.x - Kinv.z) / Kinv.x, (uv.y - Kinv.w) / Kinv.y, 1.0));
    colour = vec4(sensor(sky_colour(d)), 1.0);
    prim = 0u;
    zout = 0.0;
}
"""

_FS_MESH = """
#version 330
""" + _COMMON + """
uniform usampler2D mat_tex;       // per triangle: material, plant hash
uniform vec3 albedo[16];          // linear albedo per material
uniform uint prim_offset;
uniform vec3 sun_rgb;
uniform vec3 sky_rgb;
uniform vec3 c_w;
uniform bool use_shadow;
uniform sampler2DShadow shadow_map;  // light depth, compared with linear filtering (2×2 PCF)
uniform mat4 light_vp;
uniform float shadow_r;           // penumbra radius, texture units
in vec3 wpos;
in float zopt;
layout(location = 0) out vec4 colour;
layout(location = 1) out uint prim;
layout(location = 2) out float zout;

float sunlit(vec3 n) {
    vec4 c = light_vp * vec4(wpos + n * 0.004, 1.0);
    vec3 p = c.xyz * 0.5 + 0.5;
    if (p.x < 0.0 || p.x > 1.0 || p.y < 0.0 || p.y > 1.0) return 1.0;  // beyond the map: lit
    p.z -= 2e-4;
    // four hardware-filtered taps on a square of the penumbra's width: a soft edge
    return 0.25 * (texture(shadow_map, p + vec3(shadow_r, 0.3 * shadow_r, 0.0))
                 + texture(shadow_map, p + vec3(-shadow_r, -0.3 * shadow_r, 0.0))
                 + texture(shadow_map, p + vec3(-0.3 * shadow_r, shadow_r, 0.0))
                 + texture(shadow_map, p + vec3(0.3 * shadow_r, -shadow_r, 0.0)));
}
void main() {
    uint pid = uint(gl_PrimitiveID) + prim_offset;
    uvec4 m = texelFetch(mat_tex, ivec2(int(pid % 4096u), int(pid / 4096u)), 0);
    uint mat = m.r;
    vec3 n = normalize(cross(dFdx(wpos), dFdy(wpos)));
    vec3 view = normalize(wpos - c_w);
    if (dot(n, view) > 0.0) n = -n;          // the side the camera sees
    vec3 a = albedo[mat];
    vec2 g = wpos.xy;
    float spec = 0.0;
    if (mat == 1u || mat == 5u) {            // soil, mound: crumbs, clods, damp patches
        a *= (0.45 + 1.1 * tex1(g * 8.0)) * (0.7 + 0.6 * tex1(g * 0.9 + 0.37));
    } else if (mat == 6u) {                  // mulch foil: wrinkles and a plastic sheen
        a *= 0.8 + 0.4 * tex1(g * vec2(1.5, 5.0));
        spec = 0.5;
    } else if (mat == 3u || mat == 4u) {     // leaves: veins and a hue per plant
        float ph = float(m.g) * (1.0 / 255.0);
        a *= vec3(0.85 + 0.3 * ph, 0.88 + 0.24 * fract(ph * 7.0), 0.8 + 0.4 * fract(ph * 13.0))
             * (0.75 + 0.5 * tex1(vec2(wpos.x + wpos.z, wpos.y - wpos.z) * 40.0));
    } else if (mat == 7u) {                  // tractor paint: a little glossy
        spec = 0.3;
    } else if (mat == 8u) {                  // cab glass reflects the sky
        spec = 0.9;
    }
    float ndl = max(dot(n, sun_dir), 0.0);
    float vis = (use_shadow && ndl > 0.0) ? sunlit(n) : 1.0;
    vec3 lin = a * (sun_rgb * (ndl * vis) + sky_rgb * (0.6 + 0.4 * n.z));
    if (mat == 2u || spec > 0.0) {           // water, foil, paint, glass: the sky mirrored, a glint
        vec3 r = reflect(view, n);
        float k = mat == 2u ? 0.6 : 0.15 * spec;
        float h = max(dot(r, sun_dir), 0.0);
        h *= h; h *= h; h *= h; h *= h; h *= h;  // ^32
        lin = (mat == 2u ? 0.35 * a : lin) + k * sky_colour(r) + vis * (mat == 2u ? 3.0 : spec) * sun_rgb * h * h;
    }
    colour = vec4(sensor(lin), 1.0);
    prim = pid + 1u;
    zout = zopt;
}
"""


def _tile_order(vertices: np.ndarray, triangles: np.ndarray, tile_m: float | None
                ) -> tuple[np.ndarray, np.ndarray]:
    """Triangle order grouping them by square tile of their centroid (x-major, so the tiles
    of one stretch of field are adjacent), and per tile (first, count, bbox min, bbox max)."""
    v = vertices[triangles]  # (T, 3, 3)
    if tile_m is None:
        order = np.arange(len(triangles))
        key = np.zeros(len(triangles), np.int64)
    else:
        cen = v.mean(1)
        i = np.floor(cen[:, 0] / tile_m).astype(np.int64)
        j = np.floor(cen[:, 1] / tile_m).astype(np.int64)
        key = (i - i.min()) * (j.max() - j.min() + 1) + (j - j.min())
        order = np.argsort(key, kind="stable")
        key = key[order]
        v = v[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    counts = np.diff(np.r_[starts, len(key)])
    lo = np.minimum.reduceat(v.min(1), starts, axis=0)
    hi = np.maximum.reduceat(v.max(1), starts, axis=0)
    return order, np.column_stack([starts, counts, lo, hi])


def _mat4(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = p
    return M


def _set(prog, name: str, value) -> None:  # noqa: ANN001 - a moderngl Program
    """Set a uniform the shader kept (the GLSL compiler drops the ones a variant never reads)."""
    if name in prog:
        prog[name].value = value


def _write(prog, name: str, data: bytes) -> None:  # noqa: ANN001
    if name in prog:
        prog[name].write(data)


def _gl(M: np.ndarray) -> bytes:
    """A numpy matrix as GLSL wants it (column-major float32)."""
    return np.ascontiguousarray(np.asarray(M, np.float32).T).tobytes()


def perspective(fx: float, fy: float, cx: float, cy: float, W: int, H: int, near: float,
                far: float) -> np.ndarray:
    """Clip ← optical (x right, y down, z forward) of a pinhole imager; image row v → GL row v."""
    A = (far + near) / (far - near)
    B = -2 * far * near / (far - near)
    return np.array([[2 * fx / W, 0, 2 * (cx + 0.5) / W - 1, 0],
                     [0, 2 * fy / H, 2 * (cy + 0.5) / H - 1, 0],
                     [0, 0, A, B],
                     [0, 0, 1, 0]])


class Rasteriser:
    """One camera's GL context, with the static field uploaded once."""

    def __init__(self, width: int, height: int, fx: float, fy: float, cx: float, cy: float,
                 albedo: np.ndarray, near: float = 0.05, far: float = 400.0,
                 shadow_size: int = 1024,
                 cull_m: float | None = 30.0,
                 noise_rng: np.random.Generator | None = None) -> None:
        import moderngl

        noise_rng = noise_rng if noise_rng is not None else np.random.default_rng(0)
        self.W, self.H = width, height
        self.K = (fx, fy, cx, cy)
        self.near, self.far = near, far
        self.cull_m = cull_m  # tiles farther than this are not drawn (a far ground hides the gap)
        try:
            self.ctx = moderngl.create_standalone_context(backend="egl")
        except Exception as exc:  # no libEGL / no Mesa driver: say what to install
            raise UserError(f"simulated camera: no headless OpenGL context ({exc}); install "
                            "libegl1 libegl-mesa0 libgl1-mesa-dri (scripts/system-deps.sh)") from exc
        ctx = self.ctx
        self.mesh_prog = ctx.program(vertex_shader=_VS_MESH, fragment_shader=_FS_MESH)
        self.depth_prog = ctx.program(vertex_shader=_VS_DEPTH, fragment_shader=_FS_DEPTH)
        self.sky_prog = ctx.program(vertex_shader=_VS_SKY, fragment_shader=_FS_SKY)
        if "albedo" in self.mesh_prog:
            _write(self.mesh_prog, "albedo", np.asarray(albedo, np.float32)[:16].tobytes())
        quad = ctx.buffer(np.array([-1, -1, 1, -1, -1, 1, 1, 1], np.float32).tobytes())
        self.sky_vao = ctx.vertex_array(self.sky_prog, [(quad, "2f", "xy")])
        self.colour = ctx.texture((width, height), 4)
        self.prim = ctx.texture((width, height), 1, dtype="u4")
        self.zbuf = ctx.texture((width, height), 1, dtype="f4")
        self.depth = ctx.depth_renderbuffer((width, height))
        self.fbo = ctx.framebuffer([self.colour, self.prim, self.zbuf], self.depth)
        self.shadow_size = shadow_size
        self.shadow = ctx.depth_texture((shadow_size, shadow_size))
        self.shadow_fbo = ctx.framebuffer(depth_attachment=self.shadow)
        self.shadow.compare_func = "<="  # a shadow sampler: linear filtering = 2×2 PCF
        self.shadow.filter = (ctx.LINEAR, ctx.LINEAR)
        self.shadow.repeat_x = self.shadow.repeat_y = False
        nz = np.empty((512, 512, 4), np.uint8)  # value noise (r, g) and N(0, 1) (b, a)
        nz[..., :2] = noise_rng.integers(0, 256, (512, 512, 2), dtype=np.uint8)
        nz[..., 2:] = np.clip((noise_rng.standard_normal((512, 512, 2)) + 4) / 8 * 255 + 0.5,
                              0, 255).astype(np.uint8)
        self.noise = ctx.texture((512, 512), 4, nz.tobytes())
        self.noise.filter = (ctx.LINEAR, ctx.LINEAR)  # smooth value noise between texels
        self.parts: list[tuple[object, object, int, int]] = []  # (vao mesh, vao depth, offset, n)
        self.tables: list[np.ndarray] = []
        self.tiles: list[np.ndarray] = []  # per part: (first, count, xmin, ymin, zmin, xmax, ymax, zmax)
        self.prim_index: list[np.ndarray] = []
        self.mat_tex = None

    # ------------------------------------------------------------------ geometry
    def add_mesh(self, vertices: np.ndarray, triangles: np.ndarray, material: np.ndarray,
                 plant: np.ndarray, tile_m: float | None = None) -> int:
        """Upload a mesh once; returns its part index (draw it with a pose per frame).

        ``tile_m``: sort the triangles into square tiles of that size, so a frame draws only
        the tiles in view (static geometry; the leader is one tile). ``prim_index`` maps the
        rasteriser's primitive ids back to the caller's triangle order."""
        offset = sum(len(t) for t in self.tables)
        if len(triangles) == 0:
            self.parts.append((None, None, offset, 0))
            self.tiles.append(np.zeros((0, 8)))
            return len(self.parts) - 1
        triangles = np.asarray(triangles)
        order, tiles = _tile_order(np.asarray(vertices, float), triangles, tile_m)
        triangles, material, plant = triangles[order], np.asarray(material)[order], np.asarray(plant)[order]
        self.prim_index.append(order + sum(len(p) for p in self.prim_index))
        self.tiles.append(tiles)
        vbo = self.ctx.buffer(np.ascontiguousarray(vertices, np.float32).tobytes())
        ibo = self.ctx.buffer(np.ascontiguousarray(triangles, np.uint32).tobytes())
        vao = self.ctx.vertex_array(self.mesh_prog, [(vbo, "3f", "pos")], index_buffer=ibo,
                                    index_element_size=4)
        dvao = self.ctx.vertex_array(self.depth_prog, [(vbo, "3f", "pos")], index_buffer=ibo,
                                     index_element_size=4)
        h = (np.asarray(plant, np.int64) * 2654435761) >> 8 & 0xFF
        table = np.zeros((len(triangles), 4), np.uint8)
        table[:, 0] = material
        table[:, 1] = np.where(np.asarray(plant) >= 0, h, 128)
        self.tables.append(table)
        self.parts.append((vao, dvao, offset, len(triangles)))
        self._upload_tables()
        return len(self.parts) - 1

    def caller_index(self) -> np.ndarray:
        """prim (0 = sky, 1 + rasteriser index) → 1 + the caller's triangle index (parts in
        the order they were added, indices continuing across parts)."""
        return np.concatenate([[0], *(p + 1 for p in self.prim_index)]).astype(np.int64)

    def _visible_runs(self, part: int, vp: np.ndarray, model: np.ndarray,
                      max_dist: float | None, eye: np.ndarray | None) -> list[tuple[int, int]]:
        """(first triangle, count) of the tiles of ``part`` whose bounding sphere meets the
        clip volume of ``vp`` (and lies within ``max_dist`` of ``eye``), adjacent ones merged."""
        t = self.tiles[part]
        if len(t) <= 1:
            return [(int(r[0]), int(r[1])) for r in t]
        cen = (t[:, 2:5] + t[:, 5:8]) / 2 @ model[:3, :3].T + model[:3, 3]
        rad = np.linalg.norm(t[:, 5:8] - t[:, 2:5], axis=1) / 2
        # the six clip planes as world-space planes (Gribb–Hartmann), normalised
        planes = np.stack([vp[3] + vp[0], vp[3] - vp[0], vp[3] + vp[1], vp[3] - vp[1],
                           vp[3] + vp[2], vp[3] - vp[2]])
        planes /= np.linalg.norm(planes[:, :3], axis=1, keepdims=True)
        dist = cen @ planes[:, :3].T + planes[:, 3]
        keep = (dist > -rad[:, None]).all(1)
        if max_dist is not None and eye is not None:
            keep &= np.linalg.norm(cen - eye, axis=1) - rad < max_dist
        idx = np.flatnonzero(keep)
        if len(idx) == 0:
            return []
        first, count = t[idx, 0].astype(np.int64), t[idx, 1].astype(np.int64)
        brk = np.flatnonzero(first[1:] != first[:-1] + count[:-1]) + 1
        starts = np.r_[0, brk]
        ends = np.r_[brk, len(idx)]
        return [(int(first[a]), int(first[b - 1] + count[b - 1] - first[a])) for a, b in zip(starts, ends)]

    def _upload_tables(self) -> None:
        t = np.concatenate(self.tables)
        rows = max(1, math.ceil(len(t) / MAT_TEX_W))
        full = np.zeros((rows * MAT_TEX_W, 4), np.uint8)
        full[:len(t)] = t
        if self.mat_tex is not None:
            self.mat_tex.release()
        self.mat_tex = self.ctx.texture((MAT_TEX_W, rows), 4, full.tobytes(), dtype="u1")
        self.mat_tex.filter = (self.ctx.NEAREST, self.ctx.NEAREST)  # type: ignore[attr-defined]

    # ------------------------------------------------------------------ per frame
    def render(self, c_w: np.ndarray, R_wo: np.ndarray, poses: list[np.ndarray | None],
               light: Light, gain_rgb: tuple[float, float, float], read_sigma: float,
               shot_k: float, noise_shift: tuple[int, int],
               shadow_box: tuple[np.ndarray, float] | None = None) -> Buffers:
        """One frame from the optical centre ``c_w`` with rotation ``R_wo`` (world ← optical);
        ``poses[i]`` is the 4×4 world ← body pose of part i (None: skip it; part 0 is
        always drawn); ``noise_shift`` moves this frame's sensor noise over the noise tile."""
        import moderngl

        ctx = self.ctx
        ctx.enable(moderngl.DEPTH_TEST)
        R_ow = R_wo.T
        models = [np.eye(4) if i >= len(poses) or poses[i] is None else poses[i]
                  for i in range(len(self.parts))]
        drawn = [i for i, (_, _, _, n) in enumerate(self.parts)
                 if n and (i == 0 or (i < len(poses) and poses[i] is not None))]
        mp = self.mesh_prog
        use_shadow = light.shadows and shadow_box is not None
        if use_shadow:
            assert shadow_box is not None
            light_vp, texel = self._light_view(light, *shadow_box)
            self._depth_pass(self.shadow_fbo, light_vp, drawn, models)
            _write(mp, "light_vp", _gl(light_vp))
            _set(mp, "shadow_r", max(1.0 / self.shadow_size, light.penumbra * 0.3 * texel))
            self.shadow.use(location=1)
            _set(mp, "shadow_map", 1)
        _set(mp, "use_shadow", use_shadow)
        self.fbo.use()
        ctx.viewport = (0, 0, self.W, self.H)
        self.fbo.clear(depth=1.0)
        fx, fy, cx, cy = self.K
        for prog in (self.sky_prog, mp):
            _set(prog, "sky_zenith", light.zenith_rgb)
            _set(prog, "sky_horizon", light.horizon_rgb)
            _set(prog, "sun_dir", light.sun_dir)
            _set(prog, "gain_rgb", gain_rgb)
            _set(prog, "read_sigma", read_sigma)
            _set(prog, "shot_k", shot_k)
            _set(prog, "noise_shift", noise_shift)
            _set(prog, "noise_tex", 4)
        _write(self.sky_prog, "R_wo", _gl(R_wo))
        _set(self.sky_prog, "Kinv", (fx, fy, cx, cy))
        _write(mp, "R_ow", _gl(R_ow))
        _set(mp, "c_w", tuple(float(v) for v in c_w))
        _set(mp, "K", (2 * fx / self.W, 2 * fy / self.H, 2 * (cx + 0.5) / self.W - 1,
                       2 * (cy + 0.5) / self.H - 1))
        _set(mp, "nf", (self.near, self.far))
        _set(mp, "sun_rgb", light.sun_rgb)
        _set(mp, "sky_rgb", light.sky_rgb)
        assert self.mat_tex is not None
        self.mat_tex.use(location=0)
        self.noise.use(location=4)
        _set(mp, "mat_tex", 0)
        main_vp = perspective(fx, fy, cx, cy, self.W, self.H, self.near, self.far) @ _mat4(R_ow, -R_ow @ c_w)
        for i in drawn:
            vao, _, off, _ = self.parts[i]
            _write(mp, "model", _gl(models[i]))
            for first, count in self._visible_runs(i, main_vp, models[i], self.cull_m, c_w):
                _set(mp, "prim_offset", off + first)
                vao.render(moderngl.TRIANGLES, vertices=3 * count, first=3 * first)
        # the sky last, at the far plane: only the pixels no triangle covered are shaded
        ctx.depth_func = "<="
        self.sky_vao.render(moderngl.TRIANGLE_STRIP)
        ctx.depth_func = "<"
        W, H = self.W, self.H
        rgb = np.frombuffer(self.colour.read(), np.uint8).reshape(H, W, 4)[..., :3]
        prim = np.frombuffer(self.prim.read(), np.uint32).reshape(H, W)
        z = np.frombuffer(self.zbuf.read(), np.float32).reshape(H, W)
        return Buffers(np.ascontiguousarray(rgb), z, prim)

    def _depth_pass(self, fbo, vp: np.ndarray, drawn: list[int], models: list[np.ndarray]) -> None:
        import moderngl

        fbo.use()
        w, h = fbo.size
        self.ctx.viewport = (0, 0, w, h)
        fbo.clear(depth=1.0)
        _write(self.depth_prog, "view_proj", _gl(vp))
        for i in drawn:
            _, dvao, _, _ = self.parts[i]
            _write(self.depth_prog, "model", _gl(models[i]))
            for first, count in self._visible_runs(i, vp, models[i], None, None):
                dvao.render(moderngl.TRIANGLES, vertices=3 * count, first=3 * first)

    def _light_view(self, light: Light, centre: np.ndarray, half: float
                    ) -> tuple[np.ndarray, float]:
        """Orthographic clip ← world along the sun over a square of ``2·half`` around
        ``centre``, and texture units per metre."""
        s = np.asarray(light.sun_dir, float)
        up = np.array([0.0, 0.0, 1.0]) if abs(s[2]) < 0.99 else np.array([1.0, 0.0, 0.0])
        x = np.cross(up, s)
        x /= np.linalg.norm(x)
        y = np.cross(s, x)
        depth = 40.0
        R = np.stack([x, y, s])  # light ← world rows; looking down -s
        eye = centre + s * depth / 2
        V = _mat4(R, -R @ eye)
        O = np.diag([1 / half, 1 / half, 2 / depth, 1.0])  # z: -depth..0 -> [-1, 1] reversed
        O[2, 3] = 1.0
        O[2, 2] = 2 / depth  # light z is -dist along -s: near surfaces have larger z
        flip = np.diag([1.0, 1.0, -1.0, 1.0])
        return flip @ O @ V, 1 / (2 * half)

    def release(self) -> None:
        self.ctx.release()
