"""GLSL sources (OpenGL 3.3 core). Everything is shaded in the OpenCV camera frame.

The object shader is specialised per (texture mode, number of directional lights, number of point
lights): on a software rasteriser (llvmpipe) the fragment shader runs once per small triangle on a
whole pixel block, so branch-free, fully unrolled shaders with few varyings are several times faster.
"""

from __future__ import annotations

__all__ = [
    "TEX_NONE",
    "TEX_UV",
    "TEX_TRIPLANAR",
    "SHADE_PIXEL",
    "SHADE_VERTEX",
    "object_vertex_shader",
    "object_fragment_shader",
    "GEOMETRY_VS",
    "GEOMETRY_FS",
    "FULLSCREEN_VS",
    "BACKGROUND_FS",
    "DOWNSAMPLE_FS",
]

TEX_NONE, TEX_UV, TEX_TRIPLANAR = 0, 1, 2


SHADE_PIXEL, SHADE_VERTEX = 0, 1


def _lighting_glsl(n_dir: int, n_point: int) -> str:
    """``light_sum``: Lambert + GGX summed over the ambient term and the lights.

    It returns a diffuse factor ``kd`` (to multiply by the albedo) and a specular colour ``ks``, so
    that the surface colour is ``albedo * kd + ks``. GGX: D = a^2 / (pi q^2), q = (n.h)^2 (a^2 - 1) + 1;
    Smith-Schlick visibility with k = a / 2; Schlick Fresnel; a = roughness^2. Light units: a white
    Lambert surface facing a light reflects its ``colour * intensity`` (the BRDF is scaled by pi).
    """
    return f"""
#define N_DIR {n_dir}
#define N_POINT {n_point}
uniform float u_roughness;
uniform float u_metallic;
uniform vec3 u_ambient;
#if N_DIR > 0
uniform vec3 u_dir_l[N_DIR];     // unit vector towards the light, camera frame
uniform vec3 u_dir_rgb[N_DIR];   // colour * intensity
#endif
#if N_POINT > 0
uniform vec3 u_point_pos[N_POINT];  // camera frame, metres
uniform vec3 u_point_rgb[N_POINT];
#endif

void light_sum(vec3 n, vec3 v, vec3 pos, vec3 f0, out vec3 kd, out vec3 ks) {{
    float a = max(u_roughness * u_roughness, 2e-3);
    float a2 = a * a;
    float k = 0.5 * a;
    float n_v = max(dot(n, v), 1e-4);
    float vis_v = n_v * (1.0 - k) + k;
    float kd_scale = 1.0 - u_metallic;
    kd = u_ambient * kd_scale;
    ks = u_ambient * f0;
#if N_DIR + N_POINT > 0
    for (int i = 0; i < N_DIR + N_POINT; ++i) {{
        vec3 l;
        vec3 e;
#if N_POINT > 0 && N_DIR > 0
        if (i < N_DIR) {{ l = u_dir_l[i]; e = u_dir_rgb[i]; }}
        else {{
            vec3 d = u_point_pos[i - N_DIR] - pos;
            float d2 = max(dot(d, d), 1e-8);
            l = d * inversesqrt(d2);
            e = u_point_rgb[i - N_DIR] / d2;
        }}
#elif N_DIR > 0
        l = u_dir_l[i]; e = u_dir_rgb[i];
#else
        vec3 d = u_point_pos[i] - pos;
        float d2 = max(dot(d, d), 1e-8);
        l = d * inversesqrt(d2);
        e = u_point_rgb[i] / d2;
#endif
        float n_l = max(dot(n, l), 0.0);
        vec3 h = normalize(l + v);
        float n_h = max(dot(n, h), 0.0);
        float x = 1.0 - max(dot(v, h), 0.0);
        float x2 = x * x;
        vec3 F = f0 + (1.0 - f0) * (x2 * x2 * x);
        float q = n_h * n_h * (a2 - 1.0) + 1.0;
        // pi * D * G / (4 n.v n.l) with the n.v and n.l of G cancelled: one division.
        float spec = a2 / (4.0 * q * q * vis_v * (n_l * (1.0 - k) + k));
        vec3 en = e * n_l;
        kd += (1.0 - F) * kd_scale * en;
        ks += F * spec * en;
    }}
#endif
}}
"""


def object_vertex_shader(shading: int, tex_mode: int, n_dir: int, n_point: int) -> str:
    """Vertex shader; with ``SHADE_VERTEX`` it also evaluates the lighting (Gouraud).

    Varyings are kept to a minimum (a software rasteriser pays for each one per triangle and pixel):
    per-pixel shading passes the camera z and normal and rebuilds the position from the pixel;
    per-vertex shading of an untextured object passes only its colour and z.
    """
    lighting = _lighting_glsl(n_dir, n_point) if shading == SHADE_VERTEX else ""
    return f"""
#version 330
#define SHADING {shading}
#define TEX_MODE {tex_mode}
uniform mat4 u_proj;            // OpenCV camera frame -> clip (projection.projection_matrix)
uniform mat4 u_cam_from_obj;    // rigid, so its rotation block also maps normals
in vec3 in_pos;
in vec3 in_nrm;
out float v_z;
#if TEX_MODE == 1
in vec2 in_uv;
out vec2 v_uv;
#endif
#if SHADING == 0
out vec3 v_nrm_cam;
#else
uniform vec3 u_albedo;
uniform float u_specular;
uniform bool u_two_sided;
#if TEX_MODE == 0
out vec3 v_color;
#else
out vec3 v_kd;
out vec3 v_ks;
#endif
#if TEX_MODE == 2
out vec3 v_pos_obj;
out vec3 v_nrm_obj;
#endif
{lighting}
#endif
void main() {{
    vec4 p = u_cam_from_obj * vec4(in_pos, 1.0);
    vec3 n = mat3(u_cam_from_obj) * in_nrm;
    v_z = p.z;
#if TEX_MODE == 1
    v_uv = in_uv;
#endif
#if SHADING == 0
    v_nrm_cam = n;
#else
    vec3 v = normalize(-p.xyz);
    n = normalize(n);
    // Open meshes are two-sided: light the side that is seen. (Closed meshes are drawn with back
    // faces culled; near their outline a smooth normal may tilt away from the camera, and stays.)
    if (u_two_sided && dot(n, v) < 0.0) n = -n;
    vec3 kd, ks;
    // Metals take F0 from the untextured albedo here (a texture is applied per pixel).
    light_sum(n, v, p.xyz, mix(vec3(0.08 * u_specular), u_albedo, u_metallic), kd, ks);
#if TEX_MODE == 0
    v_color = u_albedo * kd + ks;
#else
    v_kd = kd;
    v_ks = ks;
#endif
#if TEX_MODE == 2
    v_pos_obj = in_pos;
    v_nrm_obj = in_nrm;
#endif
#endif
    gl_Position = u_proj * p;
}}
"""


def object_fragment_shader(shading: int, tex_mode: int, n_dir: int, n_point: int) -> str:
    """Fragment shader: location 0 linear RGB in [0, 1] and (index + 1) / 255 in alpha; location 1
    (camera z in metres, index + 1), of which the one-pass target keeps z alone.

    Two targets, not three: on llvmpipe a third render target costs about 10 % of a small frame.
    """
    lighting = _lighting_glsl(n_dir, n_point) if shading == SHADE_PIXEL else ""
    return f"""
#version 330
#define SHADING {shading}
#define TEX_MODE {tex_mode}
uniform vec3 u_albedo;
uniform float u_instance;
in float v_z;
#if TEX_MODE != 0
uniform sampler2D u_tex;
#endif
#if TEX_MODE == 1
in vec2 v_uv;
#endif
#if TEX_MODE == 2
uniform float u_tex_scale;       // 1 / (metres per texture repeat)
#endif
#if SHADING == 0
uniform float u_specular;
// Camera-frame ray of a fragment: (x / z, y / z) = (a gl_FragCoord.x + b, c gl_FragCoord.y + d).
uniform vec4 u_unproject;
#if TEX_MODE == 2
uniform mat4 u_obj_from_cam;
#endif
in vec3 v_nrm_cam;
{lighting}
#else
#if TEX_MODE == 0
in vec3 v_color;
#else
in vec3 v_kd;
in vec3 v_ks;
#endif
#if TEX_MODE == 2
in vec3 v_pos_obj;
in vec3 v_nrm_obj;
#endif
#endif
layout(location = 0) out vec4 f_color;
layout(location = 1) out vec2 f_depth_id;

vec3 triplanar(vec3 p, vec3 n) {{
#if TEX_MODE == 2
    vec3 w = abs(n);
    w *= w; w *= w;
    w /= max(w.x + w.y + w.z, 1e-6);
    p *= u_tex_scale;
    return w.x * texture(u_tex, p.yz).rgb + w.y * texture(u_tex, p.zx).rgb + w.z * texture(u_tex, p.xy).rgb;
#else
    return vec3(1.0);
#endif
}}

void main() {{
#if SHADING == 0
    vec3 pos = v_z * vec3(u_unproject.x * gl_FragCoord.x + u_unproject.y,
                          u_unproject.z * gl_FragCoord.y + u_unproject.w, 1.0);
    vec3 n = normalize(v_nrm_cam);
    if (!gl_FrontFacing) n = -n;          // two-sided: open meshes stay lit from both sides
    vec3 base = u_albedo;
#if TEX_MODE == 1
    base *= texture(u_tex, vec2(v_uv.x, 1.0 - v_uv.y)).rgb;
#elif TEX_MODE == 2
    base *= triplanar((u_obj_from_cam * vec4(pos, 1.0)).xyz, mat3(u_obj_from_cam) * n);
#endif
    vec3 kd, ks;
    light_sum(n, normalize(-pos), pos, mix(vec3(0.08 * u_specular), base, u_metallic), kd, ks);
    vec3 color = base * kd + ks;
#elif TEX_MODE == 0
    vec3 color = v_color;
#else
#if TEX_MODE == 1
    vec3 base = u_albedo * texture(u_tex, vec2(v_uv.x, 1.0 - v_uv.y)).rgb;
#else
    vec3 base = u_albedo * triplanar(v_pos_obj, v_nrm_obj);
#endif
    vec3 color = base * v_kd + v_ks;
#endif
    // Alpha carries index + 1 for the one-pass target (exact in 8 bits for up to 254 objects).
    f_color = vec4(clamp(color, 0.0, 1.0), u_instance / 255.0);
    f_depth_id = vec2(v_z, u_instance);
}}
"""


# Depth and instance only (the exact pass beside a supersampled colour pass).
GEOMETRY_VS = """
#version 330
uniform mat4 u_proj;
uniform mat4 u_cam_from_obj;
in vec3 in_pos;
out float v_z;
void main() {
    vec4 p = u_cam_from_obj * vec4(in_pos, 1.0);
    v_z = p.z;
    gl_Position = u_proj * p;
}
"""

GEOMETRY_FS = """
#version 330
uniform float u_instance;
in float v_z;
layout(location = 0) out vec2 f_depth_id;
void main() {
    f_depth_id = vec2(v_z, u_instance);
}
"""

FULLSCREEN_VS = """
#version 330
// One triangle that covers the viewport; no vertex buffer needed.
void main() {
    vec2 p = vec2(float((gl_VertexID & 1) << 2) - 1.0, float((gl_VertexID & 2) << 1) - 1.0);
    gl_Position = vec4(p, 0.0, 1.0);
}
"""

# Background image at the output size; at supersampling factor s every high-resolution pixel takes
# its output pixel's value, so the background survives the box filter exactly.
BACKGROUND_FS = """
#version 330
uniform sampler2D u_image;     // rows as given (row 0 = top of the image = window row 0)
uniform int u_scale;
layout(location = 0) out vec4 f_color;
layout(location = 1) out vec2 f_depth_id;
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy) / u_scale;
    f_color = vec4(texelFetch(u_image, p, 0).rgb, 0.0);  // alpha 0: empty
    f_depth_id = vec2(0.0);
}
"""

# Box filter: output pixel (i, j) is the mean of the s x s block of the supersampled image.
DOWNSAMPLE_FS = """
#version 330
uniform sampler2D u_src;
uniform int u_scale;
out vec4 f_color;
void main() {
    ivec2 base = ivec2(gl_FragCoord.xy) * u_scale;
    vec4 acc = vec4(0.0);
    for (int y = 0; y < u_scale; ++y)
        for (int x = 0; x < u_scale; ++x)
            acc += texelFetch(u_src, base + ivec2(x, y), 0);
    f_color = acc / float(u_scale * u_scale);
}
"""
