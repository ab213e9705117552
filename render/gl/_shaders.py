"""GLSL sources of the GL renderer.

The lighting code is a line-by-line port of ``render/raster/_shading.py`` (same formulas,
same guards, world space, linear color) and the resolve pass ports
``render/raster/framebuffer.py resolve_srgb``, so the two renderers can be compared pixel by
pixel. Keep the two in step: a change of one is a change of the other.
"""

from ._shadow import SHADOW_GLSL
from ._tonemap import TONEMAP_GLSL

MAX_LIGHTS = 16

HEADER = "#version 330 core\n"

# Light and material uniforms plus shade(); same names and order as _shading.py.
LIGHTING = f"""
#define MAX_LIGHTS {MAX_LIGHTS}
#define LIGHT_AMBIENT 0
#define LIGHT_POINT 1
#define LIGHT_DIRECTIONAL 2
#define LIGHT_SPOT 3
uniform int n_lights;
uniform int light_kind[MAX_LIGHTS];
uniform vec3 light_position[MAX_LIGHTS];
uniform vec3 light_direction[MAX_LIGHTS];   // unit, the way the light travels
uniform vec3 light_ambient[MAX_LIGHTS];
uniform vec3 light_diffuse[MAX_LIGHTS];
uniform vec3 light_specular[MAX_LIGHTS];
uniform vec3 light_attenuation[MAX_LIGHTS]; // (a, b, c) of 1 / (a + b d + c d^2)
uniform float light_cos_cutoff[MAX_LIGHTS];
uniform float light_exponent[MAX_LIGHTS];
uniform float light_cos_inner[MAX_LIGHTS];  // smoothstep cone when > cos_cutoff (else cos^a)

uniform vec3 m_ka;
uniform vec3 m_kd;
uniform vec3 m_ks;
uniform float m_shininess;
uniform vec3 m_emission;
uniform float m_alpha;
uniform int m_blinn;  // 1 = Blinn-Phong (n.h)^beta, 0 = Phong (r.v)^beta

vec3 safe_normalize(vec3 a) {{
    // warp's normalize returns 0 for a zero vector; GLSL's would give NaN
    float l = length(a);
    return l > 0.0 ? a / l : vec3(0.0);
}}
{SHADOW_GLSL}
vec3 light_contribution(int k, vec3 p, vec3 n, vec3 v, vec3 kd, vec3 ka) {{
    int kind = light_kind[k];
    vec3 amb = ka * light_ambient[k];
    if (kind == LIGHT_AMBIENT) return amb;
    vec3 l = -light_direction[k];
    float att = 1.0;
    float spot = 1.0;
    if (kind != LIGHT_DIRECTIONAL) {{
        vec3 d_vec = light_position[k] - p;
        float d = length(d_vec);
        l = d_vec / max(d, 1.0e-12);
        vec3 abc = light_attenuation[k];
        att = 1.0 / max(abc.x + abc.y * d + abc.z * d * d, 1.0e-12);
        if (kind == LIGHT_SPOT) {{
            float c = dot(-l, light_direction[k]);
            float ci = light_cos_inner[k], co = light_cos_cutoff[k];
            if (c < co) spot = 0.0;
            else if (ci > co) {{
                float t = clamp((c - co) / (ci - co), 0.0, 1.0);
                spot = t * t * (3.0 - 2.0 * t);
            }} else spot = pow(c, light_exponent[k]);
        }}
    }}
    float ndl = dot(n, l);
    vec3 diff = kd * light_diffuse[k] * max(ndl, 0.0);
    float spec_f = 0.0;
    if (ndl > 0.0) {{
        if (m_blinn != 0) {{
            vec3 h = safe_normalize(l + v);
            spec_f = pow(max(dot(n, h), 0.0), m_shininess);
        }} else {{
            vec3 r = n * (2.0 * ndl) - l;
            spec_f = pow(max(dot(r, v), 0.0), m_shininess);
        }}
    }}
    vec3 spec = m_ks * light_specular[k] * spec_f;
    return amb + (diff + spec) * (att * spot * light_visibility(k, p, n));
}}

vec3 shade_ka(vec3 p, vec3 n, vec3 v, vec3 kd, vec3 ka) {{
    vec3 c = m_emission;
    for (int k = 0; k < n_lights; ++k) c += light_contribution(k, p, n, v, kd, ka);
    return c;
}}

vec3 shade(vec3 p, vec3 n, vec3 v, vec3 kd) {{ return shade_ka(p, n, v, kd, m_ka); }}

uniform vec3 eye;
uniform int ortho;
uniform vec3 view_dir;  // camera forward (world), used for v under orthographic projection

vec3 view_vector(vec3 p) {{
    return ortho != 0 ? -view_dir : normalize(eye - p);
}}
"""

# Sphere impostors: one instanced quad per particle covering exactly the software splat's
# pixel box; the fragment stage intersects the pixel's ray with the sphere (points.py).
POINTS_VS = HEADER + """
in vec2 in_corner;          // per vertex: (0,0) (1,0) (0,1) (1,1)
in vec3 in_center;          // per instance
in float in_radius;
in vec3 in_color;
in int in_alive;
in float in_opacity;
in vec3 in_velocity;        // [m/s]; motion blur draws the sweep c -+ v half_shutter
uniform float half_shutter; // [s], 0: no motion blur
uniform mat4 vp;
uniform float radius_scale;  // pixels per metre at unit clip w
uniform vec2 size;           // sample-resolution width, height
uniform float max_radius_px;
uniform int ortho;
uniform vec3 eye;
uniform vec3 view_dir;
flat out vec3 v_center;
flat out float v_radius;
flat out vec3 v_color;
flat out float v_opacity;
flat out vec3 v_a;          // the streak's ends (both the centre without motion blur)
flat out vec3 v_b;
vec4 bbox(vec4 clip) {      // the software impostor_bbox (x0, y0, x1, y1)
    float w = clip.w;
    float cx = (clip.x / w * 0.5 + 0.5) * size.x;
    float cy = (0.5 - clip.y / w * 0.5) * size.y;       // rows top-down, as in software
    float rpx = in_radius * radius_scale;
    if (ortho == 0) rpx = rpx / w;
    rpx = min(rpx * 1.25 + 1.0, max_radius_px);
    return vec4(max(floor(cx - rpx), 0.0), max(floor(cy - rpx), 0.0),
                min(ceil(cx + rpx), size.x - 1.0), min(ceil(cy + rpx), size.y - 1.0));
}
void main() {
    v_center = in_center; v_radius = in_radius; v_color = in_color; v_opacity = in_opacity;
    vec3 dv = half_shutter > 0.0 ? in_velocity * half_shutter : vec3(0.0);
    v_a = in_center - dv;
    v_b = in_center + dv;
    vec4 clip = vp * vec4(v_a, 1.0);
    vec4 clip_b = vp * vec4(v_b, 1.0);
    if (in_alive == 0 || clip.w <= 0.0 || clip_b.w <= 0.0) {
        gl_Position = vec4(2.0, 2.0, 2.0, 1.0); return;
    }
    vec4 bb = bbox(clip);
    if (half_shutter > 0.0) {
        vec4 b2 = bbox(clip_b);
        bb = vec4(min(bb.xy, b2.xy), max(bb.zw, b2.zw));
    }
    float x0 = bb.x, y0 = bb.y, x1 = bb.z, y1 = bb.w;
    if (x1 < x0 || y1 < y0) { gl_Position = vec4(2.0, 2.0, 2.0, 1.0); return; }
    float x = mix(x0, x1 + 1.0, in_corner.x);
    float y = mix(y0, y1 + 1.0, in_corner.y);
    // The quad sits at the sphere's nearest depth (its centre moved r toward the viewer),
    // a lower bound of every hit's depth: with depth_greater below, the depth test can
    // reject hidden impostor fragments before the ray cast (early z).
    vec3 toward = ortho != 0 ? -view_dir : normalize(eye - v_a);
    vec4 cf = vp * vec4(v_a + toward * in_radius, 1.0);
    float zf = cf.w > 0.0 ? clamp(0.5 * cf.z / cf.w + 0.5, 0.0, 1.0) : 0.0;
    if (half_shutter > 0.0) {  // the nearer end's bound
        vec3 tb = ortho != 0 ? -view_dir : normalize(eye - v_b);
        vec4 cg = vp * vec4(v_b + tb * in_radius, 1.0);
        zf = min(zf, cg.w > 0.0 ? clamp(0.5 * cg.z / cg.w + 0.5, 0.0, 1.0) : 0.0);
    }
    gl_Position = vec4(2.0 * x / size.x - 1.0, 1.0 - 2.0 * y / size.y, 2.0 * zf - 1.0, 1.0);
}
"""

POINTS_FS = HEADER + """#extension GL_ARB_sample_shading : enable

#extension GL_ARB_conservative_depth : enable
#ifdef GL_ARB_conservative_depth
layout(depth_greater) out float gl_FragDepth;
#endif
""" + LIGHTING + """
uniform mat4 vp;
uniform mat4 inv_vp;
uniform vec2 size;
flat in vec3 v_center;
flat in float v_radius;
flat in vec3 v_color;
flat in float v_opacity;
flat in vec3 v_a;
flat in vec3 v_b;
uniform int mode;         // 0 opaque, 1 blended (alpha, by the material's blend state),
                          // 2 additive (blend ONE, ONE; no depth write), 3 weighted
                          // blended OIT (render/gl/_oit.py: accumulation targets)
uniform int unlit;        // unlit particles: color + emission
uniform int premultiplied;  // blended: the fragment leaves as (alpha rgb, alpha)
uniform int src_factor;   // additive Fs: 0 zero, 1 one, 2 alpha, 3 const color, 4 const alpha
uniform vec4 blend_const;
uniform int coverage;     // antialias = "msaa": additive x the 4x pattern's coverage;
                          // opaque, blended, OIT: gl_SampleMask of the samples covered
layout(location = 0) out vec4 f_color;
layout(location = 1) out vec4 f_reveal;  // mode 3 only: -log(1 - a), summed
// GL / Vulkan's standard 4x sample positions from the pixel's top-left corner (y down)
const vec2 MSAA4[4] = vec2[4](vec2(0.375, 0.875), vec2(0.875, 0.625), vec2(0.125, 0.375),
                              vec2(0.625, 0.125));

float oit_weight(float a, float d) {  // McGuire and Bavoil 2013, eq. 9 (as _blend.py)
    return a * clamp(10.0 / (1.0e-5 + pow(d / 5.0, 2.0) + pow(d / 200.0, 6.0)), 1.0e-2, 3.0e3);
}

float ray_sphere(vec3 o, vec3 d, vec3 c, float r) {
    vec3 oc = o - c;
    float b = dot(oc, d);
    vec3 h = oc - d * b;  // closest approach: no cancellation of b^2 against |oc|^2
    float disc = r * r - dot(h, h);
    if (disc < 0.0) return -1.0;
    float s = sqrt(disc);
    float t = -b - s;
    if (t < 0.0) t = -b + s;
    if (t < 0.0) return -1.0;
    return t;
}

float ray_capsule(vec3 o, vec3 d, vec3 a, vec3 b, float r) {  // as points.py
    float t = ray_sphere(o, d, a, r);
    float tb = ray_sphere(o, d, b, r);
    if (tb >= 0.0 && (t < 0.0 || tb < t)) t = tb;
    vec3 ba = b - a;
    float baba = dot(ba, ba);
    if (baba <= 0.0) return t;
    vec3 oa = o - a;
    float bard = dot(ba, d), baoa = dot(ba, oa);
    float qa = baba - bard * bard;
    float qb = baba * dot(d, oa) - baoa * bard;
    float qc = baba * dot(oa, oa) - baoa * baoa - r * r * baba;
    float h = qb * qb - qa * qc;
    if (qa > 0.0 && h >= 0.0) {
        float tc = (-qb - sqrt(h)) / qa;
        float y = baoa + tc * bard;
        if (tc >= 0.0 && y > 0.0 && y < baba && (t < 0.0 || tc < t)) t = tc;
    }
    return t;
}

void pixel_ray(float px, float py, out vec3 o, out vec3 d) {  // as points.py
    float nx = 2.0 * px / size.x - 1.0;
    float ny = 1.0 - 2.0 * py / size.y;
    vec4 a = inv_vp * vec4(nx, ny, -1.0, 1.0);
    vec4 b = inv_vp * vec4(nx, ny, 1.0, 1.0);
    o = a.xyz / a.w;
    d = normalize(b.xyz / b.w - o);
}

float sweep_fraction(vec3 o, vec3 d, vec3 a, vec3 b, float r) {  // as _blend.py
    vec3 q0 = (a - o) - d * dot(a - o, d);
    vec3 u = b - a;
    vec3 q1 = u - d * dot(u, d);
    float qa = dot(q1, q1), qb = dot(q0, q1), qc = dot(q0, q0) - r * r;
    if (qa <= 1.0e-12 * max(r * r, 1.0e-30)) return qc < 0.0 ? 1.0 : 0.0;
    float disc = qb * qb - qa * qc;
    if (disc <= 0.0) return 0.0;
    float h = sqrt(disc);
    return max(min((-qb + h) / qa, 1.0) - max((-qb - h) / qa, 0.0), 0.0);
}

bool in_front(vec3 p) {  // the software sphere_sample_in_front (the depth test is GL's)
    vec4 c = vp * vec4(p, 1.0);
    return 0.5 * c.z / c.w + 0.5 >= 0.0;
}

void main() {
#ifdef GL_ARB_sample_shading
    gl_SampleMask[0] = -1;  // every sample unless the opaque coverage below says otherwise
#endif                      // (a mask written on some paths only is undefined on the rest)
    float px = gl_FragCoord.x;
    float py = size.y - gl_FragCoord.y;  // GL windows are bottom-up
    vec3 o, d;
    pixel_ray(px, py, o, d);
    float t = ray_capsule(o, d, v_a, v_b, v_radius);
    float cover = 1.0;
    // motion blur of blended (1, 3) and additive (2) particles: spread over the sweep
    bool blur = mode != 0 && v_a != v_b;
    if (blur) cover = sweep_fraction(o, d, v_a, v_b, v_radius);
    if (mode == 2 && coverage != 0) {  // the software splat_points_additive's coverage
        if (t >= 0.0 && !in_front(o + d * t)) t = -1.0;
        cover = 0.0;
        for (int s = 0; s < 4; ++s) {
            vec3 os, ds;
            pixel_ray(floor(px) + MSAA4[s].x, floor(py) + MSAA4[s].y, os, ds);
            float ts = ray_capsule(os, ds, v_a, v_b, v_radius);
            if (ts >= 0.0 && in_front(os + ds * ts)) {
                if (t < 0.0) { o = os; d = ds; t = ts; }
                cover += 0.25 * (blur ? sweep_fraction(os, ds, v_a, v_b, v_radius) : 1.0);
            }
        }
        if (cover <= 0.0) discard;
    }
#ifdef GL_ARB_sample_shading
    // opaque (0), blended (1) and OIT (3): the samples the sphere covers (the software
    // splat_points_msaa / composite_points(coverage)); each covered sample is blended
    if (mode != 2 && coverage != 0) {
        if (t >= 0.0 && !in_front(o + d * t)) t = -1.0;
        int mask = 0;
        for (int s = 0; s < 4; ++s) {
            vec3 os, ds;
            pixel_ray(floor(px) + MSAA4[s].x, floor(py) + MSAA4[s].y, os, ds);
            float ts = ray_capsule(os, ds, v_a, v_b, v_radius);
            if (ts >= 0.0 && in_front(os + ds * ts)) {
                if (t < 0.0) { o = os; d = ds; t = ts; }
                mask |= 1 << s;
            }
        }
        if (mask == 0) discard;
        gl_SampleMask[0] = mask;
        if (blur) cover = sweep_fraction(o, d, v_a, v_b, v_radius);  // at the shaded ray
    }
#endif
    if (t < 0.0) discard;
    vec3 p = o + d * t;
    vec4 clip = vp * vec4(p, 1.0);
    float z = 0.5 * clip.z / clip.w + 0.5;
    if (z < 0.0) discard;
    gl_FragDepth = z;
    vec3 ba = v_b - v_a;
    float sax = dot(ba, ba) > 0.0 ? clamp(dot(p - v_a, ba) / dot(ba, ba), 0.0, 1.0) : 0.0;
    vec3 n = normalize(p - (v_a + ba * sax));
    vec3 rgb = shade(p, n, view_vector(p), v_color);
    if (unlit != 0) rgb = v_color + m_emission;
    if (mode == 1) {
        float a = m_alpha * v_opacity * cover;
        if (premultiplied != 0) rgb *= a;
        f_color = vec4(rgb, a);
        return;
    }
    if (mode == 3) {
        float a = m_alpha * v_opacity * cover;
        float w = oit_weight(a, dot(p - eye, view_dir));
        f_color = vec4(rgb * a * w, a * w);
        f_reveal = vec4(-log(max(1.0 - a, 1.0e-30)));
        return;
    }
    if (mode == 2) {
        vec3 fs = vec3(1.0);
        if (src_factor == 0) discard;
        if (src_factor == 2) fs = vec3(m_alpha * v_opacity);
        if (src_factor == 3) fs = blend_const.rgb;
        if (src_factor == 4) fs = vec3(blend_const.a);
        f_color = vec4(clamp(rgb * fs, 0.0, 64.0) * cover, 0.0);
        return;
    }
    f_color = vec4(rgb, 1.0);
}
"""

# Meshes. SHADING: 0 flat, 1 Gouraud, 2 Phong, 3 unlit (Frame's Shading enum).
MESH_VS = HEADER + LIGHTING + """
in vec3 in_position;
in vec3 in_normal;
in vec3 in_color;
in vec2 in_uv;
in vec3 in_tangent;
in vec4 in_inst0;   // per-instance world matrix rows, as Warp's row-major mat44 lies in
                    // memory (uploaded device to device; identity without instancing)
in vec4 in_inst1;
in vec4 in_inst2;
in vec4 in_inst3;
in vec3 in_velocity;  // motion blur: per-vertex velocity [m/s] (model space)
in vec4 in_prev0;     // motion blur: the previous frame's instance matrix rows (the
in vec4 in_prev1;     // bottom row is not interpolated, so not fetched)
in vec4 in_prev2;
uniform mat4 model;
uniform mat4 vp;
uniform int shading;
uniform float motion_tau;  // [s] sub-frame time of vertex motion (0: the frame's pose)
uniform float motion_f;    // tau / dt of instance motion (0: the frame's instances)
out vec3 g_position;
out vec3 g_normal;
out vec3 g_color;   // base color (Phong, flat) or lit color (Gouraud)
out vec3 g_base;
out vec2 g_uv;
out vec3 g_mpos;    // model-space position and normal (two-part mapping)
out vec3 g_mnrm;
out vec3 g_wtan;    // world tangent (zero when the mesh has none)
// A column of the instance's 3x3 block at f (render.frame.MeshMotion): its direction by
// spherical linear interpolation from the previous frame's (f = -1) through the frame's
// (f = 0), the angle linear in f; its length linear in f.
vec3 column_slerp(vec3 c, vec3 c_prev, float f) {
    float lc = length(c);
    float lp = length(c_prev);
    float len = lc + f * (lc - lp);
    if (lc == 0.0 || lp == 0.0) return c + f * (c - c_prev);
    vec3 a = c / lc;
    vec3 b = c_prev / lp;
    float omega = acos(clamp(dot(a, b), -1.0, 1.0));
    vec3 d = a + f * (a - b);
    if (omega > 1.0e-4) d = (sin((1.0 + f) * omega) * a - sin(f * omega) * b) / sin(omega);
    return normalize(d) * len;
}
mat4 posed_instance() {
    mat4 m = transpose(mat4(in_inst0, in_inst1, in_inst2, in_inst3));  // column-major now
    if (motion_f == 0.0) return m;
    mat4 p = transpose(mat4(in_prev0, in_prev1, in_prev2, vec4(0.0, 0.0, 0.0, 1.0)));
    for (int j = 0; j < 3; ++j)
        m[j].xyz = column_slerp(m[j].xyz, p[j].xyz, motion_f);
    m[3].xyz = m[3].xyz + motion_f * (m[3].xyz - p[3].xyz);
    return m;
}
void main() {
    mat4 m = posed_instance() * model;
    vec3 position = in_position;
    if (motion_tau != 0.0) position += motion_tau * in_velocity;
    vec4 wpos = m * vec4(position, 1.0);
    vec3 p = wpos.xyz / wpos.w;
    vec3 n = normalize(transpose(inverse(mat3(m))) * in_normal);
    g_position = p;
    g_normal = n;
    g_color = in_color;
    g_base = in_color;
    if (shading == 1) g_color = shade(p, n, view_vector(p), in_color);
    else if (shading == 3) g_color = in_color + m_emission;
    g_uv = in_uv;
    g_mpos = position;
    g_mnrm = in_normal;
    g_wtan = mat3(m) * in_tangent;
    gl_Position = vp * wpos;
}
"""

# Flat shading: one shade per triangle at its centroid with the geometric face normal.
MESH_GS = HEADER + LIGHTING + """
layout(triangles) in;
layout(triangle_strip, max_vertices = 3) out;
uniform int shading;
uniform int two_sided;
in vec3 g_position[];
in vec3 g_normal[];
in vec3 g_color[];
in vec3 g_base[];
in vec2 g_uv[];
in vec3 g_mpos[];
in vec3 g_mnrm[];
in vec3 g_wtan[];
out vec3 v_position;
out vec3 v_normal;
out vec3 v_color;
out vec3 v_base;
out vec2 v_uv;
out vec3 v_mpos;
out vec3 v_mnrm;
out vec3 v_wtan;
flat out vec3 v_flat_back;  // flat shade of the back side (two-sided drawing flips n)
flat out vec3 v_centroid;   // flat: where the polygon is lit, its face normal, mean base
flat out vec3 v_face_n;
flat out vec3 v_flat_base;
void main() {
    vec3 fc = vec3(0.0), bc = vec3(0.0);
    vec3 p = (g_position[0] + g_position[1] + g_position[2]) / 3.0;
    vec3 n = safe_normalize(cross(g_position[1] - g_position[0], g_position[2] - g_position[0]));
    vec3 kd = (g_color[0] + g_color[1] + g_color[2]) / 3.0;
    if (shading == 0) {
        fc = shade(p, n, view_vector(p), kd);
        if (two_sided != 0) bc = shade(p, -n, view_vector(p), kd);
    }
    for (int i = 0; i < 3; ++i) {
        v_position = g_position[i];
        v_normal = g_normal[i];
        v_flat_back = bc;
        v_color = shading == 0 ? fc : g_color[i];
        v_base = g_base[i];
        v_uv = g_uv[i];
        v_mpos = g_mpos[i];
        v_mnrm = g_mnrm[i];
        v_wtan = g_wtan[i];
        v_centroid = p;
        v_face_n = n;
        v_flat_base = kd;
        gl_Position = gl_in[i].gl_Position;
        EmitVertex();
    }
    EndPrimitive();
}
"""

# Texture sampling, two-part mapping, environment and bump mapping: a port of
# render/raster/_texture.py (same packed texels, same wrap / filter arithmetic). The
# packed texel array lives in an RGBA32F texture TEX_ROW texels wide; per-texture and
# per-level tables in an integer texture.
TEXTURING = """
#define TEX_ROW 4096
uniform sampler2D texels;      // packed texels: index k at (k % TEX_ROW, k / TEX_ROW)
uniform isampler2D tex_meta;   // row 0: (first_level, level_count, wrap_s, wrap_t) per texture
                               // row 1: (filter, 0, 0, 0) per texture
                               // row 2: (offset, width, height, 0) per level
uniform sampler2D tex_border;  // row 0: border color per texture
uniform int textured;
uniform int tex_diffuse;
uniform int tex_height;
uniform int tex_normal;
uniform int tex_env;
uniform float reflectivity;
uniform float bump_scale;
uniform int mapping;           // 0 uv, 1 planar, 2 cylindrical, 3 spherical, 4 box
uniform vec3 mapping_center;
uniform float mapping_scale;
uniform float anisotropy;      // most probes of the anisotropic filter (1: trilinear)
uniform vec4 uv_transform;     // (scale u, scale v, offset u, offset v)
const float TWO_PI = 6.283185307179586;
const float PI = 3.141592653589793;

ivec4 meta(int row, int i) { return texelFetch(tex_meta, ivec2(i, row), 0); }

int floordiv(int i, int n) { return int(floor(float(i) / float(n))); }

int wrap_index(int i, int n, int mode) {
    if (mode == 0) return i - n * floordiv(i, n);
    if (mode == 1) {
        int p = 2 * n;
        int r = i - p * floordiv(i, p);
        if (r >= n) r = p - 1 - r;
        return r;
    }
    if (mode == 2) return clamp(i, 0, n - 1);
    if (i < 0 || i >= n) return -1;
    return i;
}

vec4 fetch(int tid, int level, int i, int j) {
    ivec4 lv = meta(2, level);
    ivec4 t = meta(0, tid);
    int ii = wrap_index(i, lv.y, t.z);
    int jj = wrap_index(j, lv.z, t.w);
    if (ii < 0 || jj < 0) return texelFetch(tex_border, ivec2(tid, 0), 0);
    int k = lv.x + jj * lv.y + ii;
    return texelFetch(texels, ivec2(k % TEX_ROW, k / TEX_ROW), 0);
}

vec4 sample_level(int tid, int level, float u, float v, int linear) {
    int lv = meta(0, tid).x + level;
    ivec4 L = meta(2, lv);
    float w = float(L.y), h = float(L.z);
    if (linear == 0) return fetch(tid, lv, int(floor(u * w)), int(floor(v * h)));
    float x = u * w - 0.5, y = v * h - 0.5;
    float x0 = floor(x), y0 = floor(y);
    float a = x - x0, b = y - y0;
    int i = int(x0), j = int(y0);
    vec4 c00 = fetch(tid, lv, i, j), c10 = fetch(tid, lv, i + 1, j);
    vec4 c01 = fetch(tid, lv, i, j + 1), c11 = fetch(tid, lv, i + 1, j + 1);
    return (c00 * (1.0 - a) + c10 * a) * (1.0 - b) + (c01 * (1.0 - a) + c11 * a) * b;
}

float level_of_detail(int tid, vec2 duvdx, vec2 duvdy) {
    ivec4 L = meta(2, meta(0, tid).x);
    float w = float(L.y), h = float(L.z);
    float ax = duvdx.x * w, ay = duvdx.y * h, bx = duvdy.x * w, by = duvdy.y * h;
    float rho2 = max(ax * ax + ay * ay, bx * bx + by * by);
    if (rho2 <= 1.0) return 0.0;
    return 0.5 * log2(rho2);
}

vec4 trilinear(int tid, float lam, vec2 uv) {
    float top = float(meta(0, tid).y - 1);
    if (lam <= 0.0 || top <= 0.0) return sample_level(tid, 0, uv.x, uv.y, 1);
    lam = min(lam, top);
    float d0 = floor(lam);
    float fr = lam - d0;
    int k0 = int(d0);
    int k1 = min(k0 + 1, int(top));
    vec4 c0 = sample_level(tid, k0, uv.x, uv.y, 1);
    if (fr <= 0.0) return c0;
    return c0 * (1.0 - fr) + sample_level(tid, k1, uv.x, uv.y, 1) * fr;
}

// trilinear; anisotropy > 1: N = min(ceil(major / minor), floor(anisotropy)) trilinear
// probes along the footprint's major axis at the level of major / N (multi-probe)
vec4 sample_tex(int tid, vec2 uv, vec2 duvdx, vec2 duvdy) {
    int f = meta(1, tid).x;
    if (f == 0) return sample_level(tid, 0, uv.x, uv.y, 0);
    if (f == 1) return sample_level(tid, 0, uv.x, uv.y, 1);
    if (anisotropy <= 1.0) return trilinear(tid, level_of_detail(tid, duvdx, duvdy), uv);
    ivec4 L = meta(2, meta(0, tid).x);
    vec2 wh = vec2(float(L.y), float(L.z));
    float lx = length(duvdx * wh), ly = length(duvdy * wh);
    float major = max(lx, ly), minor = min(lx, ly);
    vec2 axis = ly > lx ? duvdy : duvdx;
    int n = int(floor(anisotropy));
    if (major < float(n) * minor) n = int(ceil(major / minor - 1.0e-4));
    n = max(n, 1);
    if (major <= 1.0) n = 1;
    float lam = major > float(n) ? log2(major / float(n)) : 0.0;
    vec4 acc = vec4(0.0);
    for (int i = 0; i < n; ++i) {
        float t = (float(i) + 0.5) / float(n) - 0.5;
        acc += trilinear(tid, lam, uv + axis * t);
    }
    return acc / float(n);
}

vec3 cube_face_st(vec3 r) {  // (face, s, t), faces +X -X +Y -Y +Z -Z
    float ax = abs(r.x), ay = abs(r.y), az = abs(r.z);
    float face = 0.0, sc = 0.0, tc = 0.0, ma = 1.0;
    if (ax >= ay && ax >= az) {
        ma = ax;
        if (r.x >= 0.0) { face = 0.0; sc = -r.z; tc = -r.y; }
        else { face = 1.0; sc = r.z; tc = -r.y; }
    } else if (ay >= az) {
        ma = ay;
        if (r.y >= 0.0) { face = 2.0; sc = r.x; tc = r.z; }
        else { face = 3.0; sc = r.x; tc = -r.z; }
    } else {
        ma = az;
        if (r.z >= 0.0) { face = 4.0; sc = r.x; tc = -r.y; }
        else { face = 5.0; sc = -r.x; tc = -r.y; }
    }
    ma = max(ma, 1.0e-20);
    return vec3(face, 0.5 * (sc / ma + 1.0), 0.5 * (tc / ma + 1.0));
}

vec4 sample_cube(int face0, vec3 r) {
    vec3 f = cube_face_st(r);
    return sample_level(face0 + int(f.x), 0, f.y, f.z, 1);
}

vec2 map_uv(int mode, vec3 q, vec3 nrm, float scale) {
    if (mode == 1) return vec2(0.5 + q.x * scale, 0.5 - q.z * scale);
    if (mode == 2 || mode == 3) {
        float u = atan(-q.z, q.x) / TWO_PI;
        if (u < 0.0) u += 1.0;
        if (mode == 2) return vec2(u, 0.5 - q.y * scale);
        float r = max(length(q), 1.0e-20);
        return vec2(u, acos(clamp(q.y / r, -1.0, 1.0)) / PI);
    }
    int a = 0;
    if (abs(nrm.y) > abs(nrm.x) && abs(nrm.y) >= abs(nrm.z)) a = 1;
    else if (abs(nrm.z) > abs(nrm.x) && abs(nrm.z) > abs(nrm.y)) a = 2;
    return vec2(0.5 + q[(a + 1) % 3] * scale, 0.5 - q[(a + 2) % 3] * scale);
}

vec2 fragment_uv(vec2 uv_in, vec3 mpos, vec3 face_n) {
    vec2 uv = mapping == 0 ? uv_in : map_uv(mapping, mpos - mapping_center, face_n, mapping_scale);
    return vec2(uv.x * uv_transform.x + uv_transform.z, uv.y * uv_transform.y + uv_transform.w);
}

float round_away(float x) { return sign(x) * floor(abs(x) + 0.5); }

vec2 uv_delta(vec2 d) {  // u modulo 1 for the wrapping mappings (no mip spike at the seam)
    if (mapping == 2 || mapping == 3) {
        float su = uv_transform.x;
        d.x = d.x - su * round_away(d.x / max(abs(su), 1.0e-20));
    }
    return d;
}

// (t, b) with ok in .w of t; see tangent_frame in _texture.py
bool tangent_frame(vec3 n, vec3 dpdx, vec3 dpdy, vec2 duvdx, vec2 duvdy, vec3 mesh_t,
                   out vec3 t, out vec3 b) {
    t = vec3(0.0); b = vec3(0.0);
    float det = duvdx.x * duvdy.y - duvdy.x * duvdx.y;
    if (abs(det) < 1.0e-20) return false;
    vec3 pu = (dpdx * duvdy.y - dpdy * duvdx.y) / det;
    vec3 pv = (dpdy * duvdx.x - dpdx * duvdy.x) / det;
    vec3 tt = pu;
    if (dot(mesh_t, mesh_t) > 1.0e-16) tt = mesh_t;
    tt = tt - n * dot(n, tt);
    float lt = length(tt);
    if (lt < 1.0e-20) return false;
    t = tt / lt;
    b = cross(n, t);
    if (dot(b, pv) < 0.0) b = -b;
    return true;
}

vec3 perturb_normal(vec2 uv, vec3 n, vec3 t, vec3 b) {
    vec3 nt = vec3(0.0, 0.0, 1.0);
    float k = bump_scale;
    if (tex_height >= 0) {
        ivec4 L = meta(2, meta(0, tex_height).x);
        float du = 1.0 / float(L.y), dv = 1.0 / float(L.z);
        float hu = (sample_level(tex_height, 0, uv.x + du, uv.y, 1).x
                    - sample_level(tex_height, 0, uv.x - du, uv.y, 1).x) / (2.0 * du);
        float hv = (sample_level(tex_height, 0, uv.x, uv.y + dv, 1).x
                    - sample_level(tex_height, 0, uv.x, uv.y - dv, 1).x) / (2.0 * dv);
        nt = vec3(-k * hu, -k * hv, 1.0);
    } else if (tex_normal >= 0) {
        vec4 c = sample_level(tex_normal, 0, uv.x, uv.y, 1);
        nt = vec3((2.0 * c.x - 1.0) * k, (2.0 * c.y - 1.0) * k, 2.0 * c.z - 1.0);
    }
    return safe_normalize(t * nt.x + b * nt.y + n * nt.z);
}
"""

MESH_FS = HEADER + """
#extension GL_ARB_derivative_control : enable
#ifdef GL_ARB_derivative_control
#define DFDX dFdxFine
#define DFDY dFdyFine
#else
#define DFDX dFdx
#define DFDY dFdy
#endif
""" + LIGHTING + TEXTURING + """
uniform int shading;
uniform int two_sided;
uniform int blended;
uniform int premultiplied;  // fragments leave as (alpha rgb, alpha)
in vec3 v_position;
in vec3 v_normal;
in vec3 v_color;
in vec3 v_base;
in vec2 v_uv;
in vec3 v_mpos;
in vec3 v_mnrm;
in vec3 v_wtan;
flat in vec3 v_flat_back;
flat in vec3 v_centroid;
flat in vec3 v_face_n;
flat in vec3 v_flat_base;
out vec4 f_color;

vec4 shade_textured() {
    // p, n, v as the software pipeline computes them (flat: centroid and face normal)
    bool flat_ = shading == 0;
    vec3 p = flat_ ? v_centroid : v_position;
    vec3 n = flat_ ? v_face_n : normalize(v_normal);
    if (two_sided != 0 && !gl_FrontFacing) n = -n;
    vec3 v = view_vector(p);
    vec3 base = flat_ ? v_flat_base : v_base;
    vec3 face_n = mapping == 4 ? v_mnrm : vec3(0.0, 1.0, 0.0);
    vec2 uv = fragment_uv(v_uv, v_mpos, face_n);
    // the software takes forward differences to the next sample right and below; fine
    // derivatives are those on even pixels (backward on odd ones), and GL's y runs up
    vec2 duvdx = uv_delta(DFDX(uv));
    vec2 duvdy = uv_delta(-DFDY(uv));
    vec3 dpdx = DFDX(v_position);
    vec3 dpdy = -DFDY(v_position);
    float alpha = m_alpha;
    vec3 tint = vec3(1.0);
    vec3 ka = m_ka;
    if (tex_diffuse >= 0) {
        vec4 c = sample_tex(tex_diffuse, uv, duvdx, duvdy);  // premultiplied
        tint = c.a > 1.0e-6 ? c.rgb / c.a : vec3(0.0);
        alpha = alpha * c.a;
        base = base * tint;
        ka = m_ka * tint;
    }
    vec3 ns = n;
    if (tex_height >= 0 || tex_normal >= 0) {
        vec3 t, b;
        if (tangent_frame(n, dpdx, dpdy, duvdx, duvdy, v_wtan, t, b))
            ns = perturb_normal(uv, n, t, b);
    }
    vec3 rgb;
    if (shading == 1) rgb = v_color * tint;
    else if (shading == 3) rgb = base + m_emission;
    else rgb = shade_ka(p, ns, v, base, ka);
    if (tex_env >= 0) {
        vec4 e = sample_cube(tex_env, ns * (2.0 * dot(ns, v)) - v);
        rgb = rgb * (1.0 - reflectivity) + e.rgb * reflectivity;
    }
    if (premultiplied != 0) rgb = rgb * alpha;
    return vec4(rgb, alpha);
}

void main() {
    if (textured != 0 || premultiplied != 0) {
        vec4 c = shade_textured();
        f_color = vec4(c.rgb, blended != 0 ? c.a : 1.0);
        return;
    }
    vec3 rgb = v_color;
    if (shading == 2) {
        vec3 n = normalize(v_normal);
        if (two_sided != 0 && !gl_FrontFacing) n = -n;
        rgb = shade(v_position, n, view_vector(v_position), v_color);
    } else if (shading == 0 && two_sided != 0 && !gl_FrontFacing) {
        rgb = v_flat_back;
    }
    f_color = vec4(rgb, blended != 0 ? m_alpha : 1.0);  // opaque surfaces store alpha 1
}
"""

LINES_VS = HEADER + """
in vec3 in_position;
in vec3 in_color;
uniform mat4 model;
uniform mat4 vp;
noperspective out vec3 v_color;  // the software line stage interpolates in screen space
void main() {
    v_color = in_color;
    gl_Position = vp * model * vec4(in_position, 1.0);
}
"""

LINES_FS = HEADER + """
noperspective in vec3 v_color;
out vec4 f_color;
void main() { f_color = vec4(v_color, 1.0); }
"""

# Lines wider than one pixel: antialiased capsules (render/raster/lines.py, wide lines).
# The geometry stage clips each segment to -w <= z <= w (keeping its parameter t for the
# colors), maps it to the software's window coordinates (y down) and covers its capsule
# with a quad; the fragment stage computes the same coverage and depth as software.
WIDE_LINES_VS = HEADER + """
in vec3 in_position;
in vec3 in_color;
uniform mat4 model;
uniform mat4 vp;
out vec3 v_color;
void main() {
    v_color = in_color;
    gl_Position = vp * model * vec4(in_position, 1.0);
}
"""

WIDE_LINES_GS = HEADER + """
layout(lines) in;
layout(triangle_strip, max_vertices = 4) out;
in vec3 v_color[];
uniform vec2 size;
uniform float half_width;
flat out vec4 g_a;  // window x, y (down), depth, t on the original segment
flat out vec4 g_b;
flat out vec3 g_ca;
flat out vec3 g_cb;
bool clip_param(float p, float q, inout float t0, inout float t1) {
    if (p == 0.0) return q >= 0.0;
    float t = q / p;
    if (p < 0.0) { if (t > t1) return false; if (t > t0) t0 = t; }
    else { if (t < t0) return false; if (t < t1) t1 = t; }
    return true;
}
vec3 window(vec4 c) {
    vec3 n = c.xyz / c.w;
    return vec3((n.x * 0.5 + 0.5) * size.x, (0.5 - n.y * 0.5) * size.y, n.z * 0.5 + 0.5);
}
void main() {
    vec4 ca = gl_in[0].gl_Position, cb = gl_in[1].gl_Position, d = cb - ca;
    float t0 = 0.0, t1 = 1.0;
    if (!clip_param(-(d.z + d.w), ca.z + ca.w, t0, t1)) return;  // z >= -w
    if (!clip_param(d.z - d.w, ca.w - ca.z, t0, t1)) return;     // z <= w
    vec4 c0 = ca + d * t0, c1 = ca + d * t1;
    if (c0.w <= 0.0 || c1.w <= 0.0) return;
    vec3 a = window(c0), b = window(c1);
    g_a = vec4(a, t0);
    g_b = vec4(b, t1);
    g_ca = v_color[0];
    g_cb = v_color[1];
    float r = half_width + 1.0;
    vec2 u = b.xy - a.xy;
    u = dot(u, u) > 0.0 ? normalize(u) : vec2(1.0, 0.0);
    vec2 nrm = vec2(-u.y, u.x);
    vec2 q[4] = vec2[4](a.xy - u * r - nrm * r, a.xy - u * r + nrm * r,
                        b.xy + u * r - nrm * r, b.xy + u * r + nrm * r);
    for (int k = 0; k < 4; ++k) {
        gl_Position = vec4(q[k].x / size.x * 2.0 - 1.0, 1.0 - 2.0 * q[k].y / size.y, 0.0, 1.0);
        EmitVertex();
    }
    EndPrimitive();
}
"""

WIDE_LINES_FS = HEADER + """
uniform vec2 size;
uniform float half_width;
uniform int pass_;  // 0 coverage (blend MAX into cov_max), 1 color, 2 depth (coverage >= 1/2)
uniform sampler2D cov_max;  // pass 1: the largest coverage of any segment of the set here
uniform sampler2DMS cov_max_ms;
uniform int ms;  // samples of the target (0: single-sample)
flat in vec4 g_a;
flat in vec4 g_b;
flat in vec3 g_ca;
flat in vec3 g_cb;
out vec4 f_color;
void main() {
    vec2 p = vec2(gl_FragCoord.x, size.y - gl_FragCoord.y);
    vec2 d = g_b.xy - g_a.xy;
    float dd = dot(d, d);
    vec2 q = p - g_a.xy;
    float s = dd > 0.0 ? clamp(dot(q, d) / dd, 0.0, 1.0) : 0.0;
    float cov = clamp(half_width + 0.5 - length(q - d * s), 0.0, 1.0);
    if (cov <= 0.0 || (pass_ == 2 && cov < 0.5)) discard;
    float z = g_a.z + (g_b.z - g_a.z) * s;
    if (z < 0.0) discard;
    gl_FragDepth = z;
    if (pass_ == 0) { f_color = vec4(cov); return; }
    if (pass_ == 1) {  // only the segment covering this pixel most (the software's winner)
        ivec2 ip = ivec2(gl_FragCoord.xy);
        float top = ms > 0 ? texelFetch(cov_max_ms, ip, 0).r : texelFetch(cov_max, ip, 0).r;
        if (cov < top - 1.0e-6) discard;
    }
    float t = g_a.w + (g_b.w - g_a.w) * s;
    f_color = vec4(g_ca + (g_cb - g_ca) * t, cov);
}
"""

# SSAA box filter + sRGB encode, integer output: resolve_srgb's arithmetic exactly
# (clamp, piecewise sRGB, * 255 + 0.5 truncated) rather than GL's unorm conversion.
FULLSCREEN_VS = HEADER + """
void main() {
    vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
    gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}
"""

RESOLVE_FS = HEADER + TONEMAP_GLSL + """
uniform sampler2D color;
uniform int samples;
out uvec4 f_rgba;
float linear_to_srgb(float c) {
    c = clamp(c, 0.0, 1.0);
    if (c <= 0.0031308) return 12.92 * c;
    return 1.055 * pow(c, 1.0 / 2.4) - 0.055;
}
void main() {
    ivec2 o = ivec2(gl_FragCoord.xy) * samples;
    vec4 acc = vec4(0.0);
    for (int j = 0; j < samples; ++j)
        for (int i = 0; i < samples; ++i)
            acc += expose(texelFetch(color, o + ivec2(i, j), 0));
    acc /= float(samples * samples);
    uvec4 u;
    for (int c = 0; c < 3; ++c) u[c] = uint(int(linear_to_srgb(acc[c]) * 255.0 + 0.5));
    u[3] = uint(int(clamp(acc[3], 0.0, 1.0) * 255.0 + 0.5));
    f_rgba = u;
}
"""
