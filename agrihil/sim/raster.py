"""Rasterise the simulated field for a camera: colour, depth and primitive ids from one
OpenGL frame (moderngl on a headless EGL context; Mesa's llvmpipe when the machine has no
GPU).

Why a rasteriser and not the ray caster the LiDAR uses: colour, depth and ids come out of one
pass, per-pixel shading runs compiled (llvmpipe JITs the shaders)
instead of as a chain of numpy temporaries, and the same code uses a GPU where there is one.
The static field is uploaded once (three vertices of its own per triangle, sorted into 2 m
tiles, each carrying its triangle's material and plant hue; the per-triangle face normals as a
texture) and each pass draws only the tiles in its view; only the leader's pose (and so its
few hundred normals) and the camera's change per frame. What it costs per frame, next to
the ray caster it replaced, is measured by ``benchmarks/bench_sim.py``.

Passes per frame:

1. sun shadow map (sunny skies): depth from an orthographic view along the sun over the
   ground in front of the camera (cleared only where this frame's or the last frame's
   casters can have written); shading filters it with four hardware-filtered taps
   spread over the penumbra (soft plant shadows), in the rectangles of the image whose taps
   can reach a caster (elsewhere every tap reads "lit": the shader runs without them);
2. geometry: every visible triangle writes only its primitive id (with its surface in the
   top bits) and optical depth (a trivial fragment shader, so overdraw and the partly covered
   pixel blocks of small leaf triangles cost little);
3. shading, over the geometry buffers (deferred), at every ``shade_step``-th pixel of each
   axis (default 2: a quarter of the pixels): Lambert sun + sky ambient,
   world-anchored procedural texture per material (soil clods, mulch foil wrinkles with a
   specular sheen, leaf veins and per-plant hue: seeded value noise from an integer hash,
   computed in the shader — on llvmpipe a filtered texture fetch per pixel costs more than
   the arithmetic), water mirroring
   the sky, the sky itself (elevation gradient and sun halo) where no triangle was (at the
   top of each column strip where only sky shows, a program that computes the sky alone),
   exposure,
   white balance, gamma 2, and each sample's surface key (material, plant). The shader is
   branch-free (per-material constants in uniform
   arrays): llvmpipe executes both sides of a branch that differs within a pixel block, so
   material branches cost every pixel all of them;
4. finish, every pixel (at step 2 one fragment per 2×2 pixels, which share their four
   samples): the shaded samples upsampled along the full-resolution surface ids
   (a pixel mixes only the samples of its own surface: edges stay as sharp as the ids), the
   texture's sub-pixel grain (a fresh draw per pixel, as an aliasing camera sees it) and
   sensor noise (shot + read: Gaussian values of a noise tile at a per-frame offset the
   caller draws from its own generator — so the noise is seeded and the run deterministic).
   Depth, ids and so every truth image stay full resolution and exact.

A frame is drawn in two halves (:meth:`Rasteriser.draw_geometry` → :meth:`read_geometry`,
:meth:`draw_colour` → :meth:`read_colour`; :meth:`render` does all four), each queued and
flushed, so a caller's CPU work on depth and ids runs while llvmpipe's threads shade.

Where a frame's time goes (640×400 maize, CPU time): ``benchmarks/bench_sim.py`` and the
note of issue 14.

Outputs (rows top to bottom, as images are stored): ``rgb`` (H, W, 3) uint8, ``z`` (H, W)
float32 optical-axis depth (0 = sky), ``prim`` (H, W) uint32: 0 = sky, else 1 + the rasteriser's triangle index
(:meth:`Rasteriser.caller_index` maps it to the caller's triangle order across the parts),
``material`` (H, W) uint8: the material each pixel's triangle was added with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agrihil.errors import UserError

MAT_TEX_W = 4096  # per-triangle table width (rows as needed)
ID_BITS = 20  # prim's bits for the triangle (the rest: its surface, see _GLSL_KEY)
Rect = tuple[int, int, int, int]  # x0, y0, x1, y1: pixels x0 <= x < x1, y0 <= y < y1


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
    material: np.ndarray  # (H, W) uint8: each pixel's triangle's material (0 = sky)


_VS_MESH = """
#version 330
uniform mat4 model;      // body -> world (identity for the field)
uniform mat3 R_ow;       // world -> optical rotation
uniform vec3 c_w;        // optical centre in the world
uniform vec4 K;          // 2fx/W, 2fy/H, 2(cx+.5)/W - 1, 2(cy+.5)/H - 1
uniform vec2 nf;         // near, far
in vec3 pos;
in uint surf;            // the triangle's material and plant hue, as prim's top 12 bits
flat out uint vsurf;
out float zopt;
void main() {
    vec4 w = model * vec4(pos, 1.0);
    vsurf = surf;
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

_VS_QUAD = """
#version 330
in vec2 xy;
void main() { gl_Position = vec4(xy, 0.0, 1.0); }
"""

# pass 2 (geometry): only what shading needs, so the heavy shader runs once per pixel later;
# two outputs (the face normal comes from a per-triangle table in pass 3, at its quarter of the
# pixels: a third full-resolution target cost more)
_FS_GEOM = """
#version 330
uniform uint prim_offset;
flat in uint vsurf;
in float zopt;
layout(location = 0) out uint prim;
layout(location = 1) out float zout;
void main() {
    prim = (uint(gl_PrimitiveID) + prim_offset + 1u) | vsurf;
    zout = zopt;
}
"""

# the geometry pass's prim: bits 0..19 one plus the triangle, 20..27 the plant's hue, 28..31
# the material (0 everywhere = sky), so the later passes read a pixel's surface with the id, not
# through a second, dependent fetch of a per-triangle table. The surface a pixel shows, as the
# upsampling compares it, is the top 8 bits (material, 4 bits of the hue; 0 = sky):
# neighbouring pixels of one leaf share it, a leaf and the soil behind it do not
_GLSL_KEY = """
uint material_of(uint p1) { return p1 >> 28; }
uint hue_of(uint p1) { return (p1 >> 20) & 255u; }
uint triangle_of(uint p1) { return max(p1 & 0xFFFFFu, 1u) - 1u; }  // sky: 0
float surface_key(uint p1) { return float(p1 >> 24); }
vec3 plant_hue(uint mat, uint h) {  // crop and weed leaves: a hue per plant
    float ph = float(h) * (1.0 / 255.0);
    vec3 hue = vec3(0.85 + 0.3 * ph, 0.88 + 0.24 * fract(ph * 7.0), 0.8 + 0.4 * fract(ph * 13.0));
    return (mat == 3u || mat == 4u) ? hue : vec3(1.0);
}
"""

# pass 3 (shading): one full-screen pass over the geometry buffers. llvmpipe runs both sides
# of a branch whose condition differs within a pixel block, so the shading is branch-free:
# every material is the same arithmetic with its own constants (uniform arrays), the world
# texture computed (hashed value noise), one sensor-noise fetch per pixel, the sky mixed in by a select.
_FS_SHADE = """
#version 330
uniform uint noise_seed;          // the world texture's seed
uniform sampler2D normal_tab;     // per triangle: its face normal in the world, this frame
uniform usampler2D prim_tex;      // the geometry pass's buffers
uniform sampler2D z_tex;
uniform vec3 albedo[16];          // linear albedo per material
uniform vec4 tex_u[16];           // world texture coordinates per material: dot((wpos, 1), .)
uniform vec4 tex_v[16];
uniform vec4 tex_amp[16];         // a *= (x + y·fine) · (z + w·coarse)
uniform vec4 surface[16];         // lit weight, unlit weight, sky reflection, sun glint
uniform vec3 sky_zenith;
uniform vec3 sky_horizon;
uniform vec3 sun_dir;
uniform vec3 sun_rgb;
uniform vec3 sky_rgb;
uniform vec3 gain_rgb;            // exposure × white balance
uniform vec3 c_w;
uniform mat3 R_wo;                // optical -> world
uniform vec4 Kinv;                // fx, fy, cx, cy
KEY_GLSL
#ifdef SHADOWS
uniform sampler2DShadow shadow_map;  // light depth, compared with linear filtering (2×2 PCF)
uniform mat4 light_vp;
uniform float shadow_r;           // penumbra radius, texture units
#endif
layout(location = 0) out uint colour;  // rgb and key as 4 bytes: pass 4 gathers 4 at once

// world texture: seeded value noise from an integer hash — g coarse (smooth patches a quarter
// of a texture unit across: soil clods of ~3 cm), 0..1; r the fine grain (512 values per
// texture unit, far below a pixel) at its mean: pass 4 draws it per pixel
float hash01(ivec2 q) {
    uint h = (uint(q.x) * 0x8da6b343u) ^ (uint(q.y) * 0xd8163841u) ^ noise_seed;
    h ^= h >> 16; h *= 0x7feb352du; h ^= h >> 15; h *= 0x846ca68bu; h ^= h >> 16;
    return float(h >> 8) * (1.0 / 16777216.0);
}
vec4 world_noise(vec2 uv) {
    vec2 c = uv * 4.0;
    vec2 i = floor(c), f = c - i;
    f = f * f * (3.0 - 2.0 * f);
    ivec2 q = ivec2(i);
    float coarse = mix(mix(hash01(q), hash01(q + ivec2(1, 0)), f.x),
                       mix(hash01(q + ivec2(0, 1)), hash01(q + ivec2(1, 1)), f.x), f.y);
    return vec4(0.5, clamp(coarse * 1.3 - 0.15, 0.0, 1.0), 0.0, 0.0);
}
vec3 sky_colour(vec3 d) {
    float el = clamp(d.z, 0.0, 1.0);
    vec3 s = mix(sky_horizon, sky_zenith, sqrt(el));
    float cs = max(dot(d, sun_dir), 0.0);
    float c4 = cs * cs; c4 *= c4;
    return s + sky_horizon * (0.25 * c4 * c4);
}
float sunlit(vec3 wpos, vec3 n) {
#ifdef SHADOWS
    vec4 c = light_vp * vec4(wpos + n * 0.004, 1.0);
    vec3 p = c.xyz * 0.5 + 0.5;
    p.z -= 2e-4;
    // four hardware-filtered taps on a square of the penumbra's width: a soft edge
    float v = 0.25 * (texture(shadow_map, p + vec3(shadow_r, 0.3 * shadow_r, 0.0))
                    + texture(shadow_map, p + vec3(-shadow_r, -0.3 * shadow_r, 0.0))
                    + texture(shadow_map, p + vec3(-0.3 * shadow_r, shadow_r, 0.0))
                    + texture(shadow_map, p + vec3(0.3 * shadow_r, -shadow_r, 0.0)));
    bool inside = all(greaterThanEqual(p.xy, vec2(0.0))) && all(lessThanEqual(p.xy, vec2(1.0)));
    return inside ? v : 1.0;          // beyond the map: lit
#else
    return 1.0;
#endif
}
void main() {
    ivec2 px = ivec2(gl_FragCoord.xy) * STEP;  // the full-resolution pixel shaded here
    vec2 uv = vec2(px);
    vec3 d = R_wo * vec3((uv.x - Kinv.z) / Kinv.x, (uv.y - Kinv.w) / Kinv.y, 1.0);
    vec3 view = normalize(d);
#ifdef SKY_ONLY
    // rows where every sample is sky: its colour alone, as below (where n = 0, so r = view)
    uvec3 cs = uvec3(sqrt(min(sky_colour(view) * gain_rgb, 1.0)) * 255.0 + 0.5);
    colour = cs.r | (cs.g << 8) | (cs.b << 16);
    return;
#endif
    uint p1 = texelFetch(prim_tex, px, 0).r;
    bool sky = p1 == 0u;
    uint pid = triangle_of(p1);
    vec3 wpos = c_w + d * texelFetch(z_tex, px, 0).r;  // z along the optical axis
    uint mat = material_of(p1);
    vec3 n = sky ? vec3(0.0) : texelFetch(normal_tab, ivec2(int(pid % 4096u), int(pid / 4096u)), 0).xyz;
    n = dot(n, view) > 0.0 ? -n : n;  // the side the camera sees
    vec4 w1 = vec4(wpos, 1.0);
    vec4 t = world_noise(vec2(dot(w1, tex_u[mat]), dot(w1, tex_v[mat])));
    vec4 k = tex_amp[mat];
    vec3 a = albedo[mat] * ((k.x + k.y * t.r) * (k.z + k.w * t.g));
    // leaves: a hue per plant
    a *= plant_hue(mat, hue_of(p1));
    float ndl = max(dot(n, sun_dir), 0.0);
    float vis = sunlit(wpos, n);
    vec4 f = surface[mat];
    vec3 r = reflect(view, n);        // sky pixels: n = 0, r = the view ray
    vec3 s = sky_colour(r);
    float h = max(dot(r, sun_dir), 0.0);
    h *= h; h *= h; h *= h; h *= h; h *= h; h *= h;  // ^64: the sun's glint
    vec3 lin = a * (f.x * (sun_rgb * (ndl * vis) + sky_rgb * (0.6 + 0.4 * n.z)) + f.y)
               + f.z * s + (f.w * vis * h) * sun_rgb;
    lin = sky ? s : lin;
    // gamma 2 (the display encoding: 8 bits lose nothing the image keeps) and the surface
    // key the upsampling matches on
    uvec3 c = uvec3(sqrt(min(lin * gain_rgb, 1.0)) * 255.0 + 0.5);
    colour = c.r | (c.g << 8) | (c.b << 16) | (uint(surface_key(p1)) << 24);
}
"""

# pass 4 (finish, full resolution): the shaded colour upsampled — a pixel takes the mean of
# the samples of its bilinear neighbourhood (1, 2 or 4 at step 2, all of one weight) that
# show its own surface (the key), so plant edges stay as sharp as the full-resolution ids;
# only a pixel none of them shares (a surface thinner than the step, e.g. a far stalk one
# pixel wide) takes the mean of all — then the sensor: shot + read noise per pixel on the
# exposed value, gamma 2. Shading in 8 bits of gamma-2 colour: llvmpipe fetches RGBA8 at
# half the cost of RGBA32F (the pass: 16 vs 27 ms at 640x400, measured), and gamma 2 is the
# image's own encoding.
#
# At step 2 one fragment finishes the 2×2 pixels around its shaded sample (its two outputs:
# the pixels' bytes in two rows of the image): the four samples they share are fetched once,
# not once per pixel (on llvmpipe each fetch of a full-screen pass costs ~3 ms at 640x400:
# 7 per pixel before, 3 now).
_FS_FINISH = """
#version 330
uniform usampler2D shaded;        // pass 3: gamma-2 rgb, surface key, a byte each
uniform usampler2D prim_tex;
uniform usampler2D gauss_tex;     // 512² pixels of seeded N(0, 1) noise, r g b, a byte each as
                                  // (n + 4) / 8, and a U(0, 1): 32 bits a pixel (step 2: 2×2 a texel)
uniform float grain[16];          // per material: the fine texture's contrast (tex_amp y / mean)
uniform vec3 albedo[16];          // linear albedo per material
uniform float albedo_mean[16];    // its mean over r g b (one lookup where a vec3 costs three)
uniform vec3 open_light;          // exposed irradiance of an unshadowed surface facing half up
uniform float read_sigma;
uniform float shot_k;
uniform ivec2 noise_shift;        // per-frame offset into the noise (drawn from the caller's RNG)
KEY_GLSL
vec4 bytes(uint v) { return vec4(uvec4(v, v >> 8, v >> 16, v >> 24) & 255u) * (1.0 / 255.0); }
// pixel of surface p1 and noise u from the samples c around it at bilinear weights w (keys ks)
vec3 finish(vec4 u, uint p1, vec4 w, vec4 c00, vec4 c10, vec4 c01, vec4 c11, vec4 ks) {
    uint mat = material_of(p1);
    vec4 ws = w * vec4(equal(ks, vec4(surface_key(p1))));
    bool none = dot(ws, vec4(1.0)) == 0.0;
    ws = none ? w : ws;
    ws /= dot(ws, vec4(1.0));
    vec3 g = ws.x * c00.rgb + ws.y * c10.rgb + ws.z * c01.rgb + ws.w * c11.rgb;
    vec3 lin = g * g;
    // a surface none of the samples shows (thinner than the step: a far leaf, a stalk): its
    // own albedo under the light the samples around it get (their colour / their albedo; no
    // more than open light: water's samples are bright with the sky they mirror)
    uvec4 km = uvec4(ks) >> 4u;
    float a_lum = dot(w, vec4(albedo_mean[km.x], albedo_mean[km.y], albedo_mean[km.z],
                              albedo_mean[km.w]));
    vec3 light = min(vec3(dot(lin, vec3(1.0 / 3.0)) / max(a_lum, 0.01)), open_light);
    vec3 own = albedo[mat] * plant_hue(mat, hue_of(p1)) * light;
    lin = (none && p1 != 0u && a_lum > 0.01) ? min(own, 1.0) : lin;
    // the texture's sub-pixel grain: a fresh draw per pixel and frame, as a camera sampling it
    // sees it (aliased); then the sensor's noise
    vec3 e = lin * (1.0 + grain[mat] * (u.a - 0.5));
    vec3 nz = u.rgb * 8.0 - 4.0;
    e = max(e + nz * sqrt(read_sigma * read_sigma + shot_k * e), 0.0);
    return sqrt(min(e, 1.0));
}
#if STEP == 2
// pixels (2i, 2j) and (2i + 1, 2j) of sample (i, j) as the six bytes they take in an RGB8
// image (16-bit little-endian words), and the same of row 2j + 1: each output reads back as
// its rows of the image, ready to interleave
layout(location = 0) out uvec4 even_row;
layout(location = 1) out uvec4 odd_row;
uvec4 pair(vec3 a, vec3 b) {
    uvec3 p = uvec3(a * 255.0 + 0.5), q = uvec3(b * 255.0 + 0.5);
    return uvec4(p.r | (p.g << 8), p.b | (q.r << 8), q.g | (q.b << 8), 0u);
}
void main() {
    ivec2 i0 = ivec2(gl_FragCoord.xy);
    // the 2×2 samples around (i, j) and the 2×2 pixels of this fragment, a gather each (x:
    // (i, j + 1), y: (i + 1, j + 1), z: (i + 1, j), w: (i, j); clamped to the edge), so
    // 2 texture reads where 8 fetches were
    uvec4 s = textureGather(shaded, (vec2(i0) + 1.0) / vec2(textureSize(shaded, 0)));
    uvec4 p = textureGather(prim_tex, (vec2(2 * i0) + 1.0) / vec2(textureSize(prim_tex, 0)));
    // the 4 pixels' noise: the 512² pool of step 1 in 2×2 blocks (the same draws per pixel at
    // an even shift)
    uvec4 g = texelFetch(gauss_tex, (i0 + (noise_shift >> 1)) & 255, 0);
    vec4 c00 = bytes(s.w), c10 = bytes(s.z), c01 = bytes(s.x), c11 = bytes(s.y);
    vec4 ks = vec4(s.wzxy >> 24);
    vec3 o00 = finish(bytes(g.x), p.w, vec4(1.0, 0.0, 0.0, 0.0), c00, c10, c01, c11, ks);
    vec3 o10 = finish(bytes(g.y), p.z, vec4(0.5, 0.5, 0.0, 0.0), c00, c10, c01, c11, ks);
    vec3 o01 = finish(bytes(g.z), p.x, vec4(0.5, 0.0, 0.5, 0.0), c00, c10, c01, c11, ks);
    vec3 o11 = finish(bytes(g.w), p.y, vec4(0.25), c00, c10, c01, c11, ks);
    even_row = pair(o00, o10);
    odd_row = pair(o01, o11);
}
#else
layout(location = 0) out vec4 colour;
void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    ivec2 i0 = px / STEP;
    ivec2 top = textureSize(shaded, 0) - 1;
    vec2 f = vec2(px - i0 * STEP) * (1.0 / float(STEP));
    vec4 c00 = bytes(texelFetch(shaded, i0, 0).r);
    vec4 c10 = bytes(texelFetch(shaded, min(i0 + ivec2(1, 0), top), 0).r);
    vec4 c01 = bytes(texelFetch(shaded, min(i0 + ivec2(0, 1), top), 0).r);
    vec4 c11 = bytes(texelFetch(shaded, min(i0 + ivec2(1, 1), top), 0).r);
    vec4 w = vec4((1.0 - f.x) * (1.0 - f.y), f.x * (1.0 - f.y), (1.0 - f.x) * f.y, f.x * f.y);
    vec4 ks = floor(vec4(c00.a, c10.a, c01.a, c11.a) * 255.0 + 0.5);
    vec4 u = bytes(texelFetch(gauss_tex, (px + noise_shift) & 511, 0).r);
    colour = vec4(finish(u, texelFetch(prim_tex, px, 0).r, w, c00, c10, c01, c11, ks), 1.0);
}
#endif
"""

# per material (agrihil.sim.world.Material): world texture coordinates and contrast, surface
_TEX_U = {1: (8, 0, 0, 0), 5: (8, 0, 0, 0), 6: (1.5, 0, 0, 0), 3: (40, 0, 40, 0), 4: (40, 0, 40, 0)}
_TEX_V = {1: (0, 8, 0, 0), 5: (0, 8, 0, 0), 6: (0, 5, 0, 0), 3: (0, 40, -40, 0), 4: (0, 40, -40, 0)}
_TEX_AMP = {1: (0.45, 1.1, 0.7, 0.6), 5: (0.45, 1.1, 0.7, 0.6),  # soil: crumbs, clods, damp patches
            6: (0.8, 0.4, 1, 0),  # mulch foil wrinkles
            3: (0.75, 0.5, 1, 0), 4: (0.75, 0.5, 1, 0)}  # leaf veins
# (lit, unlit, sky reflection, glint): water mirrors the sky; foil, paint and glass are glossy
_SURFACE = {0: (0, 0, 0, 0), 2: (0, 0.35, 0.6, 3.0), 6: (1, 0, 0.075, 0.5), 7: (1, 0, 0.045, 0.3),
            8: (1, 0, 0.135, 0.9)}


def _material_table(values: dict[int, tuple[float, ...]], default: tuple[float, ...]) -> bytes:
    t = np.tile(np.asarray(default, np.float32), (16, 1))
    for k, v in values.items():
        t[k] = v
    return t.tobytes()


def _tile_order(vertices: np.ndarray, triangles: np.ndarray, tile_m: float | None,
                casts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Triangle order grouping them by square tile of their centroid (x-major, so the tiles
    of one stretch of field are adjacent), shadow casters first within a tile, and per
    group (first, count, bbox min, bbox max, casts)."""
    v = vertices[triangles]  # (T, 3, 3)
    ground = (~casts).astype(np.int64)
    if tile_m is None:
        key = ground
    else:
        cen = v.mean(1)
        i = np.floor(cen[:, 0] / tile_m).astype(np.int64)
        j = np.floor(cen[:, 1] / tile_m).astype(np.int64)
        key = 2 * ((i - i.min()) * (j.max() - j.min() + 1) + (j - j.min())) + ground
    order = np.argsort(key, kind="stable")
    key = key[order]
    v = v[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    counts = np.diff(np.r_[starts, len(key)])
    lo = np.minimum.reduceat(v.min(1), starts, axis=0)
    hi = np.maximum.reduceat(v.max(1), starts, axis=0)
    return order, np.column_stack([starts, counts, lo, hi, 1 - key[starts] % 2])


def _runs(tiles: np.ndarray) -> list[tuple[int, int]]:
    """(first triangle, count) of the given tile rows, adjacent ones merged."""
    if len(tiles) == 0:
        return []
    first, count = tiles[:, 0].astype(np.int64), tiles[:, 1].astype(np.int64)
    brk = np.flatnonzero(first[1:] != first[:-1] + count[:-1]) + 1
    starts = np.r_[0, brk]
    ends = np.r_[brk, len(tiles)]
    return [(int(first[a]), int(first[b - 1] + count[b - 1] - first[a])) for a, b in zip(starts, ends)]


def _texel_rect(tiles: np.ndarray, model: np.ndarray, vp: np.ndarray,
                size: int) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1) texels of a ``size``² orthographic map (``vp``: clip ← world, affine)
    that hold the bounding boxes of ``tiles`` (posed by ``model``), a texel of margin; None:
    no tiles."""
    if len(tiles) == 0:
        return None
    lo, hi = tiles[:, 2:5], tiles[:, 5:8]
    corners = np.stack([np.where(np.array([i & 1, i & 2, i & 4]) > 0, hi, lo)
                        for i in range(8)], 1).reshape(-1, 3)
    xy = (corners @ model[:3, :3].T + model[:3, 3]) @ vp[:2, :3].T + vp[:2, 3]
    px = (xy * 0.5 + 0.5) * size
    x0, y0 = np.floor(px.min(0)).astype(int) - 1
    x1, y1 = np.ceil(px.max(0)).astype(int) + 1
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, size), min(y1, size)
    return (x0, y0, x1, y1) if x0 < x1 and y0 < y1 else None


def _union(a: tuple[int, int, int, int] | None,
           b: tuple[int, int, int, int] | None) -> tuple[int, int, int, int] | None:
    if a is None or b is None:
        return a if b is None else b
    return min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])


def _split(rects: list[Rect], W: int, H: int) -> tuple[list[Rect], list[Rect]]:
    """The ``W`` × ``H`` pixels inside any of ``rects`` and those outside all of them, each as
    disjoint rectangles: bands between the rectangles' top and bottom edges, the covered
    x-intervals of each band merged, and a band joined to the one above where both have
    the same intervals."""
    ys = sorted({0, H, *(r[1] for r in rects), *(r[3] for r in rects)})
    bands: list[tuple[int, int, list[tuple[int, int]], list[tuple[int, int]]]] = []
    for y0, y1 in zip(ys[:-1], ys[1:]):
        cover: list[tuple[int, int]] = []
        for x0, x1 in sorted((r[0], r[2]) for r in rects if r[1] <= y0 and y1 <= r[3]):
            if cover and x0 <= cover[-1][1]:
                cover[-1] = (cover[-1][0], max(cover[-1][1], x1))
            else:
                cover.append((x0, x1))
        edges = [0, *(x for iv in cover for x in iv), W]
        gaps = [(u, v) for u, v in zip(edges[0::2], edges[1::2]) if u < v]
        if bands and bands[-1][2] == cover and bands[-1][1] == y0:
            bands[-1] = (bands[-1][0], y1, cover, gaps)
        else:
            bands.append((y0, y1, cover, gaps))
    inside = [(u, y0, v, y1) for y0, y1, cover, _ in bands for u, v in cover]
    outside = [(u, y0, v, y1) for y0, y1, _, gaps in bands for u, v in gaps]
    return inside, outside


def _skyline(solid: np.ndarray, strips: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Column strips of an image (``solid``: True where a surface shows) as their x edges
    (``strips`` + 1, whole 8-pixel blocks), and per strip the rows from the top that show
    nothing but sky."""
    H, W = solid.shape
    width = -(-W // (8 * strips)) * 8
    edges = np.r_[np.arange(0, W, width), W]
    cols = np.logical_or.reduceat(solid, edges[:-1], axis=1)  # (H, strips): a surface shows
    tops = np.where(cols.any(0), np.argmax(cols, axis=0), H)
    return edges, tops


def _rect_triangles(rects: list[Rect], W: int, H: int) -> bytes:
    """Pixel rectangles of a ``W`` × ``H`` target as two triangles each, in clip
    coordinates: they cover exactly the pixels whose centres are inside (whole pixels: no
    centre lies on an edge, and the shared diagonal's pixels go to one triangle)."""
    r = np.asarray(rects, np.float64) / (W, H, W, H) * 2 - 1
    x0, y0, x1, y1 = r.T
    tri = np.stack([x0, y0, x1, y0, x0, y1, x1, y0, x1, y1, x0, y1], 1)
    return tri.astype(np.float32).tobytes()


def _below(rects: list[Rect], edges: np.ndarray, tops: np.ndarray,
           bottoms: np.ndarray | None = None) -> list[Rect]:
    """The parts of ``rects`` in each column strip (x ``edges``) from row ``tops`` on (and
    above ``bottoms``), the pieces of a rectangle that start on the same row joined."""
    out: list[Rect] = []
    for x0, y0, x1, y1 in rects:
        last = None
        for k in range(len(tops)):
            u0, u1 = max(x0, int(edges[k])), min(x1, int(edges[k + 1]))
            v0 = max(y0, int(tops[k]))
            v1 = y1 if bottoms is None else min(y1, int(bottoms[k]))
            if u0 >= u1 or v0 >= v1:
                continue
            if last is not None and last[2] == u0 and last[1] == v0 and last[3] == v1:
                last = (last[0], v0, u1, v1)
                out[-1] = last
            else:
                last = (u0, v0, u1, v1)
                out.append(last)
    return out


def _mat4(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = p
    return M


def _set(prog, name: str, value) -> None:  # noqa: ANN001 - a moderngl Program
    """Set a uniform the shader kept (the GLSL compiler drops the ones a variant never reads).
    ``get``, not ``in``: a Program has no ``__contains__``, and iterating its members for
    each of a frame's ~35 uniforms cost 2.8 ms."""
    u = prog.get(name, None)
    if u is not None:
        u.value = value


def _write(prog, name: str, data: bytes) -> None:  # noqa: ANN001
    u = prog.get(name, None)
    if u is not None:
        u.write(data)


_GL_FLUSH: list = []  # glFlush of the process's libGL, once looked up (empty list: not yet)


def _gl_flush() -> None:
    """``glFlush``: llvmpipe starts rasterising the last queued pass only on a flush (or
    when it must wait for it), so without one a frame's final pass waits for the read-back
    and none of the caller's CPU work overlaps it. moderngl wraps only ``glFinish`` (which
    waits), so this calls the entry point of the libGL the context already loaded
    (glcontext's EGL backend: ``libGL.so``; GLVND dispatches to the current context). No
    such library: no flush (the same images, drawn at the read-back)."""
    if not _GL_FLUSH:
        import ctypes

        fn = None
        for name in ("libGL.so.1", "libGL.so"):
            try:
                fn = ctypes.CDLL(name).glFlush
                fn.restype, fn.argtypes = None, []
                break
            except (OSError, AttributeError):
                continue
        _GL_FLUSH.append(fn)
    if _GL_FLUSH[0] is not None:
        _GL_FLUSH[0]()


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
                 noise_rng: np.random.Generator | None = None, shade_step: int = 2) -> None:
        import moderngl

        noise_rng = noise_rng if noise_rng is not None else np.random.default_rng(0)
        self.W, self.H = width, height
        self.K = (fx, fy, cx, cy)
        self.near, self.far = near, far
        self.cull_m = cull_m  # tiles farther than this are not drawn (a far ground hides the gap)
        self.shade_step = int(shade_step)  # colour shaded every shade_step-th pixel, upsampled
        try:
            self.ctx = moderngl.create_standalone_context(backend="egl")
        except Exception as exc:  # no libEGL / no Mesa driver: say what to install
            raise UserError(f"simulated camera: no headless OpenGL context ({exc}); install "
                            "libegl1 libegl-mesa0 libgl1-mesa-dri (scripts/system-deps.sh)") from exc
        ctx = self.ctx
        self.mesh_prog = ctx.program(vertex_shader=_VS_MESH, fragment_shader=_FS_GEOM)
        self.depth_prog = ctx.program(vertex_shader=_VS_DEPTH, fragment_shader=_FS_DEPTH)
        quad = ctx.buffer(np.array([-1, -1, 1, -1, -1, 1, 1, 1], np.float32).tobytes())
        # shadow taps? (True, False; "sky": the rows of sky alone) -> (program, vao, buffer)
        self.shade: dict[bool | str, tuple[object, object, object]] = {}
        for shadows in (False, True, "sky"):
            fs = self._source(_FS_SHADE, shadows is True, sky=shadows == "sky")
            prog = ctx.program(vertex_shader=_VS_QUAD, fragment_shader=fs)
            for name, data in (("albedo", np.asarray(albedo, np.float32)[:16].tobytes()),
                               ("tex_u", _material_table(_TEX_U, (0, 0, 0, 0))),
                               ("tex_v", _material_table(_TEX_V, (0, 0, 0, 0))),
                               ("tex_amp", _material_table(_TEX_AMP, (1, 0, 1, 0))),
                               ("surface", _material_table(_SURFACE, (1, 0, 0, 0)))):
                _write(prog, name, data)
            # the rectangles it shades this frame, as triangles (a buffer per program: one
            # draw each, where a scissored quad per rectangle cost ~0.15 ms of state each)
            rects = ctx.buffer(reserve=64 * 6 * 8, dynamic=True)  # grows as needed
            self.shade[shadows] = (prog, ctx.vertex_array(prog, [(rects, "2f", "xy")]), rects)
        st = self.shade_step
        self.shaded = ctx.texture((-(-width // st), -(-height // st)), 1, dtype="u4")  # RGBA8 as R32UI
        self.shaded.filter = (ctx.NEAREST, ctx.NEAREST)
        self.shaded.repeat_x = self.shaded.repeat_y = False  # pass 4's gathers: clamp to the edge
        self.shaded_fbo = ctx.framebuffer([self.shaded])
        self.finish_prog = ctx.program(vertex_shader=_VS_QUAD,
                                       fragment_shader=self._source(_FS_FINISH, False))
        self.finish_quad = ctx.vertex_array(self.finish_prog, [(quad, "2f", "xy")])
        amp = {k: (v[1] / (v[0] + 0.5 * v[1]),) for k, v in _TEX_AMP.items()}
        _write(self.finish_prog, "grain", _material_table(amp, (0.0,)))
        a16 = np.asarray(albedo, np.float32)[:16]
        _write(self.finish_prog, "albedo", a16.tobytes())
        _write(self.finish_prog, "albedo_mean", a16.mean(1).astype(np.float32).tobytes())
        # RGB8, read back as the image; at step 2 (pass 4 finishes a sample's 2×2 pixels at
        # once) the even and the odd rows, two pixels' bytes per 16-bit RGB texel (RGBA where
        # a driver cannot render to RGB16UI: two bytes of 8 unused)
        if st != 2:
            self.colour = [ctx.texture((width, height), 3)]
            self.finish_fbo = ctx.framebuffer(self.colour)
        else:
            self.colour = [ctx.texture(self.shaded.size, 3, dtype="u2") for _ in range(2)]
            try:
                self.finish_fbo = ctx.framebuffer(self.colour)
            except moderngl.Error:
                for t in self.colour:
                    t.release()
                self.colour = [ctx.texture(self.shaded.size, 4, dtype="u2") for _ in range(2)]
                self.finish_fbo = ctx.framebuffer(self.colour)
        self.prim = ctx.texture((width, height), 1, dtype="u4")
        self.zbuf = ctx.texture((width, height), 1, dtype="f4")
        for t in (self.prim, self.zbuf):
            t.filter = (ctx.NEAREST, ctx.NEAREST)
            t.repeat_x = t.repeat_y = False
        self.depth = ctx.depth_renderbuffer((width, height))
        self.fbo = ctx.framebuffer([self.prim, self.zbuf], self.depth)
        self.shadow_size = shadow_size
        self.shadow = ctx.depth_texture((shadow_size, shadow_size))
        self.shadow_fbo = ctx.framebuffer(depth_attachment=self.shadow)
        self.shadow.compare_func = "<="  # a shadow sampler: linear filtering = 2×2 PCF
        self.shadow.filter = (ctx.LINEAR, ctx.LINEAR)
        self.shadow.repeat_x = self.shadow.repeat_y = False
        self.noise_seed = int(noise_rng.integers(0, 1 << 32))
        for prog, *_ in self.shade.values():  # the shading's uniforms that never change
            for name, value in (("Kinv", self.K), ("normal_tab", 0), ("shadow_map", 1),
                                ("prim_tex", 2), ("z_tex", 3), ("noise_seed", self.noise_seed)):
                _set(prog, name, value)
        gauss = np.zeros((512, 512, 4), np.uint8)
        gauss[..., :3] = np.clip((noise_rng.standard_normal((512, 512, 3)) + 4) / 8 * 255 + 0.5,
                                 0, 255).astype(np.uint8)
        gauss[..., 3] = noise_rng.integers(0, 256, (512, 512), dtype=np.uint8)  # the grain's U(0, 1)
        if st == 2:  # a texel per 2×2 pixels: (x, y) = (0, 0), (1, 0), (0, 1), (1, 1)
            blocks = gauss.reshape(256, 2, 256, 2, 4).transpose(0, 2, 1, 3, 4)
            self.gauss_tex = ctx.texture((256, 256), 4, np.ascontiguousarray(blocks).tobytes(),
                                         dtype="u4")
        else:
            self.gauss_tex = ctx.texture((512, 512), 1, gauss.tobytes(), dtype="u4")
        self.gauss_tex.filter = (ctx.NEAREST, ctx.NEAREST)
        self.parts: list[tuple[object, object, int, int]] = []  # (vao mesh, vao depth, offset, n)
        self.tables: list[np.ndarray] = []  # per part: its triangles' face normals (body frame)
        self.normals = np.zeros((0, 4), np.float16)  # the table as uploaded (world frame)
        self.posed: list[np.ndarray] = []  # per part: the rotation its normals hold
        self.tiles: list[np.ndarray] = []  # per part: (first, count, xyz min, xyz max, casts)
        self.boxes: list[np.ndarray] = []  # per part: its bounding box's 8 corners (body frame)
        self.prim_index: list[np.ndarray] = []
        self.normal_tab = None
        self._frame: tuple | None = None  # what draw_geometry drew, for draw_colour
        # texels of the shadow map the last pass's casters could write ("all": not cleared yet)
        self._shadow_rect: tuple[int, int, int, int] | str | None = "all"
        # the shading pass's column strips and the top rows of each that show sky alone
        # (read_geometry; None: not looked)
        self._skyline: tuple[np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ geometry
    def add_mesh(self, vertices: np.ndarray, triangles: np.ndarray, material: np.ndarray,
                 plant: np.ndarray, tile_m: float | None = None,
                 casts_shadow: np.ndarray | None = None) -> int:
        """Upload a mesh once; returns its part index (draw it with a pose per frame).

        ``tile_m``: sort the triangles into square tiles of that size, so a frame draws only
        the tiles in view (static geometry; the leader is one tile). ``casts_shadow``: per
        triangle, False for surfaces that only receive the sun's shadows (flat ground: most
        of a field's triangles, and of the shadow map's pixels); default all cast.
        ``prim_index`` maps the rasteriser's primitive ids back to the caller's triangle
        order."""
        offset = sum(len(t) for t in self.tables)
        if offset + len(triangles) >= 1 << ID_BITS:
            raise UserError(f"simulated camera: {offset + len(triangles)} triangles in view "
                            f"geometry, the rasteriser's ids hold {(1 << ID_BITS) - 1}; "
                            "use a smaller field or fewer plants")
        if len(triangles) == 0:
            self.parts.append((None, None, offset, 0))
            self.tiles.append(np.zeros((0, 9)))
            self.boxes.append(np.zeros((8, 3)))
            return len(self.parts) - 1
        triangles = np.asarray(triangles)
        casts = np.ones(len(triangles), bool) if casts_shadow is None else np.asarray(casts_shadow, bool)
        order, tiles = _tile_order(np.asarray(vertices, float), triangles, tile_m, casts)
        triangles, material, plant = triangles[order], np.asarray(material)[order], np.asarray(plant)[order]
        self.prim_index.append(order + sum(len(p) for p in self.prim_index))
        self.tiles.append(tiles)
        lo, hi = tiles[:, 2:5].min(0), tiles[:, 5:8].max(0)
        self.boxes.append(np.where(np.array([[k & 1, k & 2, k & 4] for k in range(8)]) > 0, hi, lo))
        # three vertices of its own per triangle (no index buffer), so a flat attribute can
        # carry the triangle's surface into prim's top bits
        corners = np.asarray(vertices, np.float64)[triangles]  # (T, 3, 3)
        h = (np.asarray(plant, np.int64) * 2654435761) >> 8 & 0xFF
        hue = np.where(np.asarray(plant) >= 0, h, 128).astype(np.uint32)
        surf = (np.asarray(material, np.uint32) << 28) | (hue << ID_BITS)
        vbo = self.ctx.buffer(np.ascontiguousarray(corners, np.float32).tobytes())
        sbo = self.ctx.buffer(np.repeat(surf, 3).astype(np.uint32).tobytes())
        vao = self.ctx.vertex_array(self.mesh_prog, [(vbo, "3f", "pos"), (sbo, "1u", "surf")])
        dvao = self.ctx.vertex_array(self.depth_prog, [(vbo, "3f", "pos")])
        n = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        n = np.where(norm > 0, n / np.maximum(norm, 1e-300), [0.0, 0.0, 1.0])  # degenerate: up
        self.tables.append(np.column_stack([n, np.zeros(len(n))]).astype(np.float32))
        self.posed.append(np.eye(3))
        self.parts.append((vao, dvao, offset, len(triangles)))
        self._upload_tables()
        return len(self.parts) - 1

    def caller_index(self) -> np.ndarray:
        """prim (0 = sky, 1 + rasteriser index) → 1 + the caller's triangle index (parts in
        the order they were added, indices continuing across parts)."""
        return np.concatenate([[0], *(p + 1 for p in self.prim_index)]).astype(np.int64)

    def _visible_runs(self, part: int, vp: np.ndarray, model: np.ndarray,
                      max_dist: float | None, eye: np.ndarray | None,
                      casters_only: bool = False) -> list[tuple[int, int]]:
        """(first triangle, count) of the tiles of ``part`` whose bounding sphere meets the
        clip volume of ``vp`` (and lies within ``max_dist`` of ``eye``; only shadow casters
        if ``casters_only``), adjacent ones merged."""
        return _runs(self._visible_tiles(part, vp, model, max_dist, eye, casters_only))

    def _visible_tiles(self, part: int, vp: np.ndarray, model: np.ndarray,
                       max_dist: float | None, eye: np.ndarray | None,
                       casters_only: bool = False) -> np.ndarray:
        """The rows of ``self.tiles[part]`` :meth:`_visible_runs` draws."""
        t = self.tiles[part]
        if casters_only:
            t = t[t[:, 8] > 0]
        if len(t) <= 1:
            return t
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
        return t[keep]

    def _upload_tables(self) -> None:
        t = np.concatenate(self.tables)
        rows = max(1, math.ceil(len(t) / MAT_TEX_W))
        self.normals = np.zeros((rows * MAT_TEX_W, 4), np.float16)  # half: as the old buffer
        self.normals[:len(t)] = t
        self.posed = [np.eye(3) for _ in self.tables]
        if self.normal_tab is not None:
            self.normal_tab.release()
        self.normal_tab = self.ctx.texture((MAT_TEX_W, rows), 4, self.normals.tobytes(), dtype="f2")
        self.normal_tab.filter = (self.ctx.NEAREST, self.ctx.NEAREST)  # type: ignore[attr-defined]

    def _pose_normals(self, drawn: list[int], models: list[np.ndarray]) -> None:
        """Turn the normals of the parts drawn at a new rotation (the leader: a few hundred
        triangles) into the world frame, rewriting only their rows of the table: the shading
        pass then reads every normal as it is, with no per-pixel rotation."""
        assert self.normal_tab is not None
        for i in drawn:
            R = models[i][:3, :3]
            if np.array_equal(R, self.posed[i]):
                continue
            _, _, off, n = self.parts[i]
            self.normals[off:off + n, :3] = self.tables[i][:, :3] @ R.T
            self.posed[i] = R.copy()
            r0, r1 = off // MAT_TEX_W, (off + n - 1) // MAT_TEX_W + 1
            self.normal_tab.write(self.normals[r0 * MAT_TEX_W:r1 * MAT_TEX_W].tobytes(),
                                  viewport=(0, r0, MAT_TEX_W, r1 - r0))

    # ------------------------------------------------------------------ per frame
    def render(self, c_w: np.ndarray, R_wo: np.ndarray, poses: list[np.ndarray | None],
               light: Light, gain_rgb: tuple[float, float, float], read_sigma: float,
               shot_k: float, noise_shift: tuple[int, int],
               shadow_box: tuple[np.ndarray, float] | None = None) -> Buffers:
        """One frame from the optical centre ``c_w`` with rotation ``R_wo`` (world ← optical);
        ``poses[i]`` is the 4×4 world ← body pose of part i (None: skip it; part 0 is
        always drawn); ``noise_shift`` moves this frame's sensor noise over the noise pool.
        The four steps below in order; a caller with CPU work of its own does it between
        them (:class:`agrihil.sim.sensors.CameraSource`), while llvmpipe's threads draw."""
        self.draw_geometry(c_w, R_wo, poses, light, shadow_box)
        z, prim, material = self.read_geometry()
        self.draw_colour(gain_rgb, read_sigma, shot_k, noise_shift)
        return Buffers(self.read_colour(), z, prim, material)

    def draw_geometry(self, c_w: np.ndarray, R_wo: np.ndarray, poses: list[np.ndarray | None],
                      light: Light, shadow_box: tuple[np.ndarray, float] | None = None) -> None:
        """Passes 1 and 2 (shadow map, ids and depth) queued and flushed: they rasterise
        while the caller goes on (arguments as :meth:`render`)."""
        import moderngl

        ctx = self.ctx
        ctx.enable(moderngl.DEPTH_TEST)
        R_ow = R_wo.T
        models = [np.eye(4) if i >= len(poses) or poses[i] is None else poses[i]
                  for i in range(len(self.parts))]
        drawn = [i for i, (_, _, _, n) in enumerate(self.parts)
                 if n and (i == 0 or (i < len(poses) and poses[i] is not None))]
        use_shadow = light.shadows and shadow_box is not None
        tapped: list[Rect] = []
        if use_shadow:
            assert shadow_box is not None
            light_vp, texel = self._light_view(light, *shadow_box)
            self._depth_pass(self.shadow_fbo, light_vp, drawn, models)
            sp = self.shade[True][0]
            r_tex = max(1.0 / self.shadow_size, light.penumbra * 0.3 * texel)
            _write(sp, "light_vp", _gl(light_vp))
            _set(sp, "shadow_r", r_tex)
        self._geometry_pass(c_w, R_ow, drawn, models)
        _gl_flush()
        if use_shadow:  # after the flush: while llvmpipe draws
            tapped = self._tapped_pixels(light_vp, r_tex, drawn, models, c_w, R_ow)
        self._frame = (c_w, R_wo, light, tapped, drawn, models)
        self._skyline = None  # until read_geometry has looked

    def read_geometry(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(z, prim, material) of the frame :meth:`draw_geometry` queued (waits for it)."""
        W, H = self.W, self.H
        prim = np.empty((H, W), np.uint32)  # fresh, writable arrays: frames outlive the call
        z = np.empty((H, W), np.float32)
        for tex, out in ((self.prim, prim), (self.zbuf, z)):
            tex.read_into(out)
        self._skyline = _skyline(prim[::self.shade_step, ::self.shade_step] != 0)
        material = (prim >> np.uint32(28)).astype(np.uint8)  # 4× cheaper than a table lookup
        prim &= np.uint32((1 << ID_BITS) - 1)  # the id alone
        return z, prim, material

    def draw_colour(self, gain_rgb: tuple[float, float, float], read_sigma: float,
                    shot_k: float, noise_shift: tuple[int, int]) -> None:
        """Passes 3 and 4 (shading, finish) of the frame :meth:`draw_geometry` queued, flushed:
        they rasterise while the caller works on the geometry (arguments as :meth:`render`).
        Call :meth:`read_geometry` first: llvmpipe makes a read of a texture that a queued
        pass writes wait for every queued pass."""
        assert self._frame is not None, "draw_geometry first"
        c_w, R_wo, light, tapped, drawn, models = self._frame
        self._shade(c_w, R_wo, light, gain_rgb, tapped, drawn, models)
        self._finish(light, gain_rgb, read_sigma, shot_k, noise_shift)
        _gl_flush()

    def read_colour(self) -> np.ndarray:
        """The (H, W, 3) uint8 image of the frame :meth:`draw_colour` queued (waits for it)."""
        W, H = self.W, self.H
        if len(self.colour) == 1:
            rgb = np.empty((H, W, 3), np.uint8)
            self.colour[0].read_into(rgb)
            return rgb
        w2, h2 = self.colour[0].size  # step 2: even and odd rows, interleaved
        rows = np.empty((h2, 2, 2 * w2, 3), np.uint8)
        part = np.empty((h2, w2, 2 * self.colour[0].components), np.uint8)
        for k, tex in enumerate(self.colour):
            tex.read_into(part)
            rows[:, k] = part[..., :6].reshape(h2, 2 * w2, 3)
        image = rows.reshape(2 * h2, 2 * w2, 3)
        return image if image.shape[:2] == (H, W) else image[:H, :W].copy()

    def _geometry_pass(self, c_w: np.ndarray, R_ow: np.ndarray, drawn: list[int],
                       models: list[np.ndarray]) -> None:
        """Pass 2: primitive id (surface in the top bits) and optical depth of every visible
        triangle."""
        import moderngl

        mp = self.mesh_prog
        self.fbo.use()
        self.ctx.viewport = (0, 0, self.W, self.H)
        self.fbo.clear(depth=1.0)  # prim 0 (sky) where no triangle lands
        fx, fy, cx, cy = self.K
        _write(mp, "R_ow", _gl(R_ow))
        _set(mp, "c_w", tuple(float(v) for v in c_w))
        _set(mp, "K", (2 * fx / self.W, 2 * fy / self.H, 2 * (cx + 0.5) / self.W - 1,
                       2 * (cy + 0.5) / self.H - 1))
        _set(mp, "nf", (self.near, self.far))
        main_vp = perspective(fx, fy, cx, cy, self.W, self.H, self.near, self.far) @ _mat4(R_ow, -R_ow @ c_w)
        for i in drawn:
            vao, _, off, _ = self.parts[i]
            _write(mp, "model", _gl(models[i]))
            for first, count in self._visible_runs(i, main_vp, models[i], self.cull_m, c_w):
                _set(mp, "prim_offset", off + first)
                vao.render(moderngl.TRIANGLES, vertices=3 * count, first=3 * first)

    def _shade(self, c_w: np.ndarray, R_wo: np.ndarray, light: Light,
               gain_rgb: tuple[float, float, float], tapped: list[Rect], drawn: list[int],
               models: list[np.ndarray]) -> None:
        """The colour (gamma 2, before noise) of every ``shade_step``-th pixel from the geometry buffers,
        once per pixel: the heavy shader does not run for hidden fragments nor for the idle
        lanes of the small triangles' partial pixel blocks (llvmpipe shades in blocks), and at
        step 2 on a quarter of the pixels (the colour of a surface varies slowly; its edges
        come back sharp in :meth:`_finish`). Only the pixels in the rectangles ``tapped`` read
        the shadow map, the rest run the shader without it (:meth:`_tapped_pixels`); the top
        of each column strip where :meth:`read_geometry` found sky alone (a leader scene's
        upper ~40 %) run only the sky's colour."""
        import moderngl

        self._pose_normals(drawn, models)
        assert self.normal_tab is not None
        for loc, tex in enumerate((self.normal_tab, self.shadow, self.prim, self.zbuf)):
            tex.use(location=loc)
        self.ctx.disable(moderngl.DEPTH_TEST)
        self.shaded_fbo.use()
        W, H = self.shaded.size
        self.ctx.viewport = (0, 0, W, H)
        edges, tops = self._skyline if self._skyline is not None else (np.array([0, W]), [0])
        inside, outside = _split(tapped, W, H)
        sky = _below([(0, 0, W, H)], edges, np.zeros_like(tops), tops)
        # the sky last: drawn first, it made the next program's draw cost ~1 ms more of
        # llvmpipe's state work on this thread (measured)
        for taps, rects in ((False, _below(outside, edges, tops)),
                            (True, _below(inside, edges, tops)), ("sky", sky)):
            if not rects:
                continue
            self._shade_program(taps, c_w, R_wo, light, gain_rgb)
            _, vao, buf = self.shade[taps]
            data = _rect_triangles(rects, W, H)
            if len(data) > buf.size:  # type: ignore[attr-defined]
                buf.orphan(len(data))  # type: ignore[attr-defined]
            buf.write(data)  # type: ignore[attr-defined]
            vao.render(moderngl.TRIANGLES, vertices=6 * len(rects))

    def _shade_program(self, taps: bool | str, c_w: np.ndarray, R_wo: np.ndarray, light: Light,
                       gain_rgb: tuple[float, float, float]) -> None:
        """This frame's uniforms of the shading program with (``taps``) or without the
        shadow map, or of the sky's (``"sky"``)."""
        sp = self.shade[taps][0]
        for name, value in (("sky_zenith", light.zenith_rgb), ("sky_horizon", light.horizon_rgb),
                            ("sun_dir", light.sun_dir), ("gain_rgb", gain_rgb),
                            ("sun_rgb", light.sun_rgb),
                            ("sky_rgb", light.sky_rgb), ("c_w", tuple(float(v) for v in c_w))):
            _set(sp, name, value)
        _write(sp, "R_wo", _gl(R_wo))

    def _finish(self, light: Light, gain_rgb: tuple[float, float, float], read_sigma: float,
                shot_k: float, noise_shift: tuple[int, int]) -> None:
        """Every pixel's colour from the shaded samples around it of its own surface (pass
        4), with the sensor's noise."""
        import moderngl

        fp = self.finish_prog
        # sun at half its elevation's cosine factor and the sky dome at 0.8 (pass 3's n.z ≈ 0.5)
        sun_z = max(light.sun_dir[2], 0.0)
        open_light = tuple(g * (0.5 * sun_z * s + 0.8 * k)
                           for g, s, k in zip(gain_rgb, light.sun_rgb, light.sky_rgb))
        for name, value in (("shaded", 0), ("prim_tex", 1), ("gauss_tex", 2),
                            ("open_light", open_light),
                            ("read_sigma", read_sigma), ("shot_k", shot_k),
                            ("noise_shift", noise_shift)):
            _set(fp, name, value)
        for loc, tex in enumerate((self.shaded, self.prim, self.gauss_tex)):
            tex.use(location=loc)
        self.finish_fbo.use()
        self.ctx.viewport = (0, 0, *self.colour[0].size)
        self.finish_quad.render(moderngl.TRIANGLE_STRIP)

    def _source(self, fs: str, shadows: bool, sky: bool = False) -> str:
        """A fragment shader with this rasteriser's shading step (a constant: llvmpipe has no
        vector integer division) and the shared GLSL."""
        head = (f"#version 330\n#extension GL_ARB_texture_gather : require\n"
                f"#define STEP {self.shade_step}\n" + ("#define SHADOWS\n" if shadows else "")
                + ("#define SKY_ONLY\n" if sky else ""))
        return fs.replace("#version 330\n", head, 1).replace("KEY_GLSL", _GLSL_KEY)

    def _depth_pass(self, fbo, vp: np.ndarray, drawn: list[int], models: list[np.ndarray]) -> None:
        """Pass 1: the sun's shadow map. Cleared only where the casters can have written,
        last frame or this one (the rest still holds the far plane from before): a full
        clear of the 1024² map was ~3 of the pass's ~4.5 ms CPU at 640×400 leader-straight,
        for a leader a few hundred texels across."""
        import moderngl

        fbo.use()
        w, h = fbo.size
        self.ctx.viewport = (0, 0, w, h)
        tiles = [self._visible_tiles(i, vp, models[i], None, None, casters_only=True)
                 for i in drawn]
        rect = None
        for i, t in zip(drawn, tiles):
            rect = _union(rect, _texel_rect(t, models[i], vp, w))
        if self._shadow_rect == "all":  # never cleared yet
            fbo.clear(depth=1.0)
        else:
            dirty = _union(self._shadow_rect, rect)
            if dirty is not None:
                x0, y0, x1, y1 = dirty
                fbo.clear(depth=1.0, viewport=(x0, y0, x1 - x0, y1 - y0))
        self._shadow_rect = rect
        _write(self.depth_prog, "view_proj", _gl(vp))
        for i, t in zip(drawn, tiles):
            _, dvao, _, _ = self.parts[i]
            _write(self.depth_prog, "model", _gl(models[i]))
            for first, count in _runs(t):
                dvao.render(moderngl.TRIANGLES, vertices=3 * count, first=3 * first)

    def _tapped_pixels(self, vp: np.ndarray, r_tex: float, drawn: list[int],
                       models: list[np.ndarray], c_w: np.ndarray, R_ow: np.ndarray) -> list[Rect]:
        """Rectangles of the shading pass's pixels that hold every pixel whose shadow taps can
        reach this frame's casters. Everywhere else the map holds its cleared far plane,
        every tap gives exactly 1 (lit), and the shader without the taps gives the same
        colour: a leader's shadow covers a part of the image, and the taps were ~40 % of
        pass 3's cost there. (A branch in the shader would not do: llvmpipe runs both sides.)

        The world points whose taps can meet the casters' texels form a prism along the sun
        over their rectangle, widened by the taps' reach. A surface that shows one lies in
        both the prism and a drawn part's bounding box: per part, the image of the prism
        between the box's lowest and highest z, and of the box itself, bound it."""
        rect = self._shadow_rect
        if not isinstance(rect, tuple) or not drawn:
            return []
        size = self.shadow_size
        m = r_tex * size + 2.0  # the taps' spread, their bilinear neighbour, the normal offset
        x0, y0, x1, y1 = (np.array(rect, float) + (-m, -m, m, m)) / size * 2 - 1
        ends = np.array([[x, y, d, 1.0] for x in (x0, x1) for y in (y0, y1) for d in (-1, 1)]
                        ) @ np.linalg.inv(vp)[:3].T
        a, b = ends[0::2], ends[1::2]  # each prism edge as a line along the sun
        boxes = np.stack([self.boxes[i] @ models[i][:3, :3].T + models[i][:3, 3] for i in drawn])
        z = np.stack([boxes[:, :, 2].min(1) - 0.01, boxes[:, :, 2].max(1) + 0.01], 1)
        t = (z[:, :, None] - a[:, 2]) / (b[:, 2] - a[:, 2])  # (part, z, edge)
        prisms = (a + t[..., None] * (b - a)).reshape(len(drawn), 8, 3)
        q = (np.stack([prisms, boxes]) - c_w) @ R_ow.T  # (prism | box, part, corner, xyz)
        W, H = self.shaded.size
        fx, fy, cx, cy = self.K
        st = self.shade_step  # this pass's pixel (i, j) shades image pixel (st·i, st·j)
        zq = np.maximum(q[..., 2], self.near)
        u, v = (fx * q[..., 0] / zq + cx) / st, (fy * q[..., 1] / zq + cy) / st
        behind = (q[..., 2] <= self.near).any(2)  # reaches behind the camera: all of the image
        lo = np.where(behind[..., None], 0, np.floor(np.stack([u.min(2), v.min(2)], -1)) - 1)
        hi = np.where(behind[..., None], (W, H), np.ceil(np.stack([u.max(2), v.max(2)], -1)) + 2)
        # prism ∩ box, out to whole 8×8 blocks (llvmpipe rasterises in blocks; and the
        # rectangles of the parts then share their edges: fewer, larger draws), clipped
        lo = np.maximum(np.floor(lo.max(0) / 8) * 8, 0)
        hi = np.minimum(np.ceil(hi.min(0) / 8) * 8, (W, H))
        return [(int(p[0]), int(p[1]), int(r[0]), int(r[1])) for p, r in zip(lo, hi)
                if p[0] < r[0] and p[1] < r[1]]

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
