"""GLSL sources of the GL renderer.

The lighting code is a line-by-line port of ``render/raster/_shading.py`` (same formulas,
same guards, world space, linear color) and the resolve pass ports
``render/raster/framebuffer.py resolve_srgb``, so the two renderers can be compared pixel by
pixel. Keep the two in step: a change of one is a change of the other.
"""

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

vec3 light_contribution(int k, vec3 p, vec3 n, vec3 v, vec3 kd) {{
    int kind = light_kind[k];
    vec3 amb = m_ka * light_ambient[k];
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
            spot = c < light_cos_cutoff[k] ? 0.0 : pow(c, light_exponent[k]);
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
    return amb + (diff + spec) * (att * spot);
}}

vec3 shade(vec3 p, vec3 n, vec3 v, vec3 kd) {{
    vec3 c = m_emission;
    for (int k = 0; k < n_lights; ++k) c += light_contribution(k, p, n, v, kd);
    return c;
}}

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
void main() {
    v_center = in_center; v_radius = in_radius; v_color = in_color; v_opacity = in_opacity;
    vec4 clip = vp * vec4(in_center, 1.0);
    float w = clip.w;
    if (in_alive == 0 || w <= 0.0) { gl_Position = vec4(2.0, 2.0, 2.0, 1.0); return; }
    float cx = (clip.x / w * 0.5 + 0.5) * size.x;
    float cy = (0.5 - clip.y / w * 0.5) * size.y;       // rows top-down, as in software
    float rpx = in_radius * radius_scale;
    if (ortho == 0) rpx = rpx / w;
    rpx = min(rpx * 1.25 + 1.0, max_radius_px);
    float x0 = max(floor(cx - rpx), 0.0), x1 = min(ceil(cx + rpx), size.x - 1.0);
    float y0 = max(floor(cy - rpx), 0.0), y1 = min(ceil(cy + rpx), size.y - 1.0);
    if (x1 < x0 || y1 < y0) { gl_Position = vec4(2.0, 2.0, 2.0, 1.0); return; }
    float x = mix(x0, x1 + 1.0, in_corner.x);
    float y = mix(y0, y1 + 1.0, in_corner.y);
    // The quad sits at the sphere's nearest depth (its centre moved r toward the viewer),
    // a lower bound of every hit's depth: with depth_greater below, the depth test can
    // reject hidden impostor fragments before the ray cast (early z).
    vec3 toward = ortho != 0 ? -view_dir : normalize(eye - in_center);
    vec4 cf = vp * vec4(in_center + toward * in_radius, 1.0);
    float zf = cf.w > 0.0 ? clamp(0.5 * cf.z / cf.w + 0.5, 0.0, 1.0) : 0.0;
    gl_Position = vec4(2.0 * x / size.x - 1.0, 1.0 - 2.0 * y / size.y, 2.0 * zf - 1.0, 1.0);
}
"""

POINTS_FS = HEADER + """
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
uniform int additive;     // 1: additive pass (blend ONE, ONE; no depth write)
uniform int unlit;        // additive unlit sparks: color + emission
uniform int src_factor;   // additive source factor: 0 zero 1 one 2 alpha 3 const color 4 const alpha
uniform vec4 blend_const;
out vec4 f_color;

float ray_sphere(vec3 o, vec3 d, vec3 c, float r) {
    vec3 oc = o - c;
    float b = dot(oc, d);
    float q = dot(oc, oc) - r * r;
    float disc = b * b - q;
    if (disc < 0.0) return -1.0;
    float s = sqrt(disc);
    float t = -b - s;
    if (t < 0.0) t = -b + s;
    if (t < 0.0) return -1.0;
    return t;
}

void main() {
    float px = gl_FragCoord.x;
    float py = size.y - gl_FragCoord.y;  // GL windows are bottom-up
    float nx = 2.0 * px / size.x - 1.0;
    float ny = 1.0 - 2.0 * py / size.y;
    vec4 a = inv_vp * vec4(nx, ny, -1.0, 1.0);
    vec4 b = inv_vp * vec4(nx, ny, 1.0, 1.0);
    vec3 o = a.xyz / a.w;
    vec3 d = normalize(b.xyz / b.w - o);
    float t = ray_sphere(o, d, v_center, v_radius);
    if (t < 0.0) discard;
    vec3 p = o + d * t;
    vec4 clip = vp * vec4(p, 1.0);
    float z = 0.5 * clip.z / clip.w + 0.5;
    if (z < 0.0) discard;
    gl_FragDepth = z;
    vec3 n = normalize(p - v_center);
    vec3 rgb = shade(p, n, view_vector(p), v_color);
    if (additive != 0) {
        if (unlit != 0) rgb = v_color + m_emission;
        vec3 fs = vec3(1.0);
        if (src_factor == 0) discard;
        if (src_factor == 2) fs = vec3(m_alpha * v_opacity);
        if (src_factor == 3) fs = blend_const.rgb;
        if (src_factor == 4) fs = vec3(blend_const.a);
        f_color = vec4(clamp(rgb * fs, 0.0, 64.0), 0.0);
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
in vec4 in_inst0;   // per-instance world matrix columns (identity without instancing)
in vec4 in_inst1;
in vec4 in_inst2;
in vec4 in_inst3;
uniform mat4 model;
uniform mat4 vp;
uniform int shading;
out vec3 g_position;
out vec3 g_normal;
out vec3 g_color;   // base color (Phong, flat) or lit color (Gouraud)
void main() {
    mat4 m = mat4(in_inst0, in_inst1, in_inst2, in_inst3) * model;
    vec4 wpos = m * vec4(in_position, 1.0);
    vec3 p = wpos.xyz / wpos.w;
    vec3 n = normalize(transpose(inverse(mat3(m))) * in_normal);
    g_position = p;
    g_normal = n;
    g_color = in_color;
    if (shading == 1) g_color = shade(p, n, view_vector(p), in_color);
    else if (shading == 3) g_color = in_color + m_emission;
    gl_Position = vp * wpos;
}
"""

# Flat shading: one shade per triangle at its centroid with the geometric face normal.
MESH_GS = HEADER + LIGHTING + """
layout(triangles) in;
layout(triangle_strip, max_vertices = 3) out;
uniform int shading;
in vec3 g_position[];
in vec3 g_normal[];
in vec3 g_color[];
uniform int two_sided;
out vec3 v_position;
out vec3 v_normal;
out vec3 v_color;
flat out vec3 v_flat_back;  // flat shade of the back side (two-sided drawing flips n)
void main() {
    vec3 fc = vec3(0.0), bc = vec3(0.0);
    if (shading == 0) {
        vec3 p = (g_position[0] + g_position[1] + g_position[2]) / 3.0;
        vec3 n = safe_normalize(cross(g_position[1] - g_position[0], g_position[2] - g_position[0]));
        vec3 kd = (g_color[0] + g_color[1] + g_color[2]) / 3.0;
        fc = shade(p, n, view_vector(p), kd);
        if (two_sided != 0) bc = shade(p, -n, view_vector(p), kd);
    }
    for (int i = 0; i < 3; ++i) {
        v_position = g_position[i];
        v_normal = g_normal[i];
        v_flat_back = bc;
        v_color = shading == 0 ? fc : g_color[i];
        gl_Position = gl_in[i].gl_Position;
        EmitVertex();
    }
    EndPrimitive();
}
"""

MESH_FS = HEADER + LIGHTING + """
uniform int shading;
uniform int two_sided;
uniform int blended;
uniform int premultiplied;  // fragments leave as (alpha rgb, alpha)
in vec3 v_position;
in vec3 v_normal;
in vec3 v_color;
flat in vec3 v_flat_back;
out vec4 f_color;
// Hooks for the mapping issue (textures, cube maps, bump maps) go here: sample the maps
// and replace kd / n before shade().
void main() {
    vec3 rgb = v_color;
    if (shading == 2) {
        vec3 n = normalize(v_normal);
        if (two_sided != 0 && !gl_FrontFacing) n = -n;
        rgb = shade(v_position, n, view_vector(v_position), v_color);
    } else if (shading == 0 && two_sided != 0 && !gl_FrontFacing) {
        rgb = v_flat_back;
    }
    if (blended != 0 && premultiplied != 0) rgb *= m_alpha;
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

# SSAA box filter + sRGB encode, integer output: resolve_srgb's arithmetic exactly
# (clamp, piecewise sRGB, * 255 + 0.5 truncated) rather than GL's unorm conversion.
FULLSCREEN_VS = HEADER + """
void main() {
    vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
    gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}
"""

RESOLVE_FS = HEADER + """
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
            acc += texelFetch(color, o + ivec2(i, j), 0);
    acc /= float(samples * samples);
    uvec4 u;
    for (int c = 0; c < 3; ++c) u[c] = uint(int(linear_to_srgb(acc[c]) * 255.0 + 0.5));
    u[3] = uint(int(clamp(acc[3], 0.0, 1.0) * 255.0 + 0.5));
    f_rgba = u;
}
"""
